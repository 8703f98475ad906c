# One image for every hil node; the compose file runs `hil node NAME --config ...` in it.
FROM python:3.11-slim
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
