#!/usr/bin/env bash
# A stand-in for python:3.11-slim where Docker Hub is not reachable: Debian bookworm (minbase, from the Debian archive
# the machine's apt uses) with python3, venv and pip in /opt/venv (first on PATH, so `python` and `pip` are the
# image's as in python:3.11-slim), trusting the host's certificate authorities (pip inside the image then reaches
# the index the host reaches). Usage: tests/compose/base-image.sh [IMAGE] (default hil-base:bookworm); then
#   docker build --build-arg BASE_IMAGE=hil-base:bookworm -t hil-cosim:latest .
# Kept between runs: an image that exists is not rebuilt (HIL_BASE_REBUILD=1 forces it). ~7 min + ~1 min here.
set -euo pipefail
IMAGE="${1:-hil-base:bookworm}"
if [[ -z "${HIL_BASE_REBUILD:-}" ]] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
  echo "base-image: $IMAGE exists (HIL_BASE_REBUILD=1 rebuilds it)"; exit 0
fi
MIRROR="${HIL_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
ROOT="$(mktemp -d /tmp/hil-base.XXXXXX)"
trap 'rm -rf "$ROOT"' EXIT
echo "base-image: debootstrap bookworm from $MIRROR into $ROOT"
debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates bookworm "$ROOT" "$MIRROR" \
  > "$ROOT.log" 2>&1 || { tail -20 "$ROOT.log"; echo "base-image: debootstrap failed ($ROOT.log)"; exit 1; }
CA="${HIL_CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}"
[[ -f "$CA" ]] && cp "$CA" "$ROOT/etc/ssl/certs/ca-certificates.crt"
chroot "$ROOT" /usr/bin/python3 -m venv /opt/venv
rm -rf "$ROOT"/var/cache/apt/archives/*.deb "$ROOT"/var/lib/apt/lists/*
echo "base-image: docker import as $IMAGE"
tar -C "$ROOT" -c . | docker import \
  --change 'ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'ENV SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
  --change 'CMD ["python3"]' - "$IMAGE" > /dev/null
docker run --rm "$IMAGE" python -c 'import sys, venv; print("base-image: python", sys.version.split()[0])'
