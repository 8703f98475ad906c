# One image for every hil node; the compose file runs `hil node NAME --config ...` in it.
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY hil ./hil
COPY nodes ./nodes
COPY configs ./configs
RUN pip install -e . && mkdir -p /app/recordings
# numba compiles the EMT kernel on first use; the cache lives in the image layer of the running container
ENV NUMBA_CACHE_DIR=/app/recordings/numba-cache
