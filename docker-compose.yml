# The Kundur two-area co-simulation as containers: the eclipse/zenoh router and one service per node.
#   docker-compose up --exit-code-from emt     # run it (100 s in lockstep; the recording lands in ./recordings;
#                                              # HIL_DURATION=15 for a short one); `docker compose` with compose v2
#   HIL_CONTROLLER=pi docker-compose up --exit-code-from emt     # another built-in controller: str | pi | none
#   docker-compose -f docker-compose.yml -f docker-compose.external-controller.yml up --exit-code-from emt
#                                              # no controller service: bring your own (nodes/controller_template.py)
#   docker-compose -f docker-compose.yml -f docker-compose.secure.yml up --exit-code-from emt
#                                              # authentication and access control (docs/security.md)
#   HIL_BASE_IMAGE=hil-base:bookworm docker-compose build        # no Docker Hub: tests/compose/base-image.sh first
# Tested in containers by tests/compose/run.sh. Every node service runs `hil node NAME --config CONFIG`, a client
# (HIL_ZENOH_MODE) of the router (HIL_ZENOH_CONNECT).
# The router is `hil router` from the same image: the same zenoh version as the nodes. Its port is published on the
# host's loopback only: HIL_ROUTER_BIND=0.0.0.0 opens it to other hosts (then turn authentication on).
x-build: &build
  context: .
  args:
    BASE_IMAGE: ${HIL_BASE_IMAGE:-python:3.11-slim}   # no Docker Hub: HIL_BASE_IMAGE=hil-base:bookworm (README)

x-hil: &hil
  build: *build
  image: hil-cosim:latest
  environment:
    HIL_ZENOH_CONNECT: tcp/router:7447
    HIL_ZENOH_MODE: client                   # every message through the router: a peer in a container advertises
                                             # only its loopback address, which the other containers cannot reach
    HIL_CONTROLLER: ${HIL_CONTROLLER:-str}   # every service resolves the same config (the recording embeds it)
  volumes:
    - ./recordings:/app/recordings
    - numba-cache:/app/numba-cache          # compiled kernels survive container restarts (NUMBA_CACHE_DIR)
  depends_on:
    router:
      condition: service_started

volumes:
  numba-cache:

services:
  router:
    build: *build
    image: hil-cosim:latest
    command: ["hil", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports:
      - "${HIL_ROUTER_BIND:-127.0.0.1}:7447:7447"

  recorder:
    <<: *hil
    command: ["hil", "node", "recorder", "--config", "configs/kundur_two_area.toml", "--record", "recordings/kundur.mcap",
              "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "recorder"]
      interval: 5s
      start_period: 300s   # first start: numba compiles, the equivalents are built
      retries: 12

  tsa:
    <<: *hil
    command: ["hil", "node", "tsa", "--config", "configs/kundur_two_area.toml", "--record", "recordings/kundur.mcap",
              "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "tsa"]
      interval: 5s
      start_period: 300s   # first start: numba compiles, the equivalents are built
      retries: 24

  fdne:
    <<: *hil
    command: ["hil", "node", "fdne", "--config", "configs/kundur_two_area.toml", "--record", "recordings/kundur.mcap",
              "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "fdne"]
      interval: 5s
      start_period: 300s   # first start: numba compiles, the equivalents are built
      retries: 24

  controller:
    <<: *hil
    command: ["hil", "node", "controller", "--config", "configs/kundur_two_area.toml", "--record",
              "recordings/kundur.mcap", "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "controller"]
      interval: 5s
      start_period: 300s   # first start: numba compiles, the equivalents are built
      retries: 12

  viewer:
    <<: *hil
    command: ["hil", "view", "--live", "--config", "configs/kundur_two_area.toml", "--web"]
    ports:
      - "127.0.0.1:9090:9090"   # rerun web viewer
      - "127.0.0.1:9876:9876"   # its data stream (gRPC)

  emt:
    <<: *hil
    command: ["hil", "node", "emt", "--config", "configs/kundur_two_area.toml", "--record", "recordings/kundur.mcap",
              "--duration", "${HIL_DURATION:-100}"]
    depends_on:
      router:
        condition: service_started
      recorder:
        condition: service_healthy
      tsa:
        condition: service_healthy
      fdne:
        condition: service_healthy
