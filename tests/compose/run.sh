#!/usr/bin/env bash
# The compose deployment for real (issue 28): a Docker engine (Debian's docker.io and docker-compose, installed with
# apt when missing; dockerd started here and stopped by its PID when this script started it), the stand-in base image
# (tests/compose/base-image.sh, kept between runs), the project image, a HIL_DURATION (default 15) s Kundur scenario
# with `docker-compose up --exit-code-from emt` (variant: VARIANT=default|pi|secure), the recording checked with
# `hil metrics`, then `docker-compose down`. Fails loudly (non-zero, saying what) when any step cannot be done.
set -euo pipefail
cd "$(dirname "$0")/../.."
DURATION="${HIL_DURATION:-15}"
VARIANT="${VARIANT:-default}"
BASE="${HIL_BASE_IMAGE:-hil-base:bookworm}"
say() { echo "compose-test: $*" >&2; }
t0=$(date +%s)
if ! command -v docker-compose >/dev/null || ! command -v dockerd >/dev/null || ! command -v debootstrap >/dev/null; then
  say "installing docker.io, docker-compose, debootstrap from Debian (apt)"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q docker.io docker-compose debootstrap >/dev/null \
    || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q docker.io docker-compose debootstrap >/dev/null; } \
    || { say "FAILED: apt could not install the Docker engine"; exit 1; }
fi
DOCKERD_PID=""
if ! docker info >/dev/null 2>&1; then
  say "starting dockerd"
  dockerd > /tmp/hil-dockerd.log 2>&1 &
  DOCKERD_PID=$!
  for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
  docker info >/dev/null 2>&1 || { say "FAILED: dockerd did not start (/tmp/hil-dockerd.log):"; tail -5 /tmp/hil-dockerd.log >&2; exit 1; }
fi
PROJECT="hiltest$$"
FILES=(-f docker-compose.yml)
ENVS=(HIL_DURATION="$DURATION" HIL_BASE_IMAGE="$BASE")
case "$VARIANT" in
  default) ;;
  pi) ENVS+=(HIL_CONTROLLER=pi) ;;
  secure) FILES+=(-f docker-compose.secure.yml)
          hil secrets configs/kundur_two_area.toml secrets --record recordings/kundur.mcap --view web >/dev/null ;;
  *) say "FAILED: VARIANT=$VARIANT (allowed: default, pi, secure)"; exit 2 ;;
esac
cleanup() {
  env "${ENVS[@]}" docker-compose -p "$PROJECT" "${FILES[@]}" down -v --remove-orphans >/dev/null 2>&1 || true
  [[ "$VARIANT" == secure ]] && rm -rf secrets
  if [[ -n "$DOCKERD_PID" ]]; then kill "$DOCKERD_PID" 2>/dev/null || true; wait "$DOCKERD_PID" 2>/dev/null || true; fi
}
trap cleanup EXIT
tests/compose/base-image.sh "$BASE"
say "building the project image on $BASE ($(( $(date +%s) - t0 )) s so far)"
docker build -q --build-arg BASE_IMAGE="$BASE" -t hil-cosim:latest . >/dev/null
rm -f recordings/kundur.mcap
say "docker-compose up ($VARIANT, $DURATION s simulated)"
set +e
env "${ENVS[@]}" docker-compose -p "$PROJECT" "${FILES[@]}" up --no-build --exit-code-from emt --abort-on-container-exit \
  > /tmp/hil-compose-up.log 2>&1
rc=$?
set -e
if [[ $rc -ne 0 ]]; then
  say "FAILED: docker-compose up exited $rc; its last lines (/tmp/hil-compose-up.log):"; tail -30 /tmp/hil-compose-up.log >&2
  exit 1
fi
hil metrics recordings/kundur.mcap > /tmp/hil-compose-metrics.txt 2>&1 || {
  say "FAILED: hil metrics refused the recording:"; cat /tmp/hil-compose-metrics.txt >&2; exit 1; }
say "ok: $VARIANT, a complete recording ($(( $(date +%s) - t0 )) s in all)"
