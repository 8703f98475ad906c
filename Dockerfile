# One image for every hil node; the compose file runs `hil node NAME --config ...` in it.
# BASE_IMAGE: any image with Python >= 3.11 as `python` and `pip` on PATH; where Docker Hub is not reachable, a local
# stand-in (tests/compose/base-image.sh builds one from Debian's archive):
#   docker build --build-arg BASE_IMAGE=hil-base:bookworm -t hil-cosim:latest .
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY hil ./hil
COPY nodes ./nodes
COPY configs ./configs
RUN pip install -e . && mkdir -p /app/recordings
# numba compiles the kernels on first use into NUMBA_CACHE_DIR: the compose file mounts a named volume there, so a
# restarted container reuses them (without the volume the cache lives and dies with the container)
ENV NUMBA_CACHE_DIR=/app/numba-cache
