# The Kundur two-area co-simulation as containers: the eclipse/zenoh router and one service per node.
#   docker compose up                      # run it (100 s in lockstep; the recording lands in ./recordings)
#   HIL_CONTROLLER=pi docker compose up    # another built-in controller: str | pi | none
#   docker compose -f docker-compose.yml -f docker-compose.external-controller.yml up
#                                          # no controller service: bring your own (nodes/controller_template.py)
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
#                                          # authentication and access control (docs/security.md)
# Every node service runs `hil node NAME --config CONFIG`, connected to the router through HIL_ZENOH_CONNECT.
# The router is `hil router` from the same image: the same zenoh version as the nodes. Its port is published on the
# host's loopback only: HIL_ROUTER_BIND=0.0.0.0 opens it to other hosts (then turn authentication on).
x-hil: &hil
  build: .
  image: hil-cosim:latest
  environment:
    HIL_ZENOH_CONNECT: tcp/router:7447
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
    build: .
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
