# The Kundur two-area co-simulation as containers: the eclipse/zenoh router and one service per node.
#   docker compose up                      # run it (100 s in lockstep; the recording lands in ./recordings)
#   HIL_CONTROLLER=pi docker compose up    # another built-in controller: str | pi | none
#   docker compose -f docker-compose.yml -f docker-compose.external-controller.yml up
#                                          # no controller service: bring your own (nodes/controller_template.py)
# Every node service runs `hil node NAME --config CONFIG`, connected to the router through HIL_ZENOH_CONNECT.
x-hil: &hil
  build: .
  image: hil-cosim:latest
  environment:
    HIL_ZENOH_CONNECT: tcp/router:7447
    HIL_CONTROLLER: ${HIL_CONTROLLER:-str}   # every service resolves the same config (the recording embeds it)
  volumes:
    - ./recordings:/app/recordings
  depends_on:
    router:
      condition: service_started

services:
  router:
    image: eclipse/zenoh:1.1.0
    ports:
      - "7447:7447"

  recorder:
    <<: *hil
    command: ["hil", "node", "recorder", "--config", "configs/kundur_two_area.toml", "--record", "recordings/kundur.mcap",
              "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "recorder"]
      interval: 5s
      retries: 12

  tsa:
    <<: *hil
    command: ["hil", "node", "tsa", "--config", "configs/kundur_two_area.toml", "--record", "recordings/kundur.mcap",
              "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "tsa"]
      interval: 5s
      retries: 24

  fdne:
    <<: *hil
    command: ["hil", "node", "fdne", "--config", "configs/kundur_two_area.toml", "--record", "recordings/kundur.mcap",
              "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "fdne"]
      interval: 5s
      retries: 24

  controller:
    <<: *hil
    command: ["hil", "node", "controller", "--config", "configs/kundur_two_area.toml", "--record",
              "recordings/kundur.mcap", "--duration", "${HIL_DURATION:-100}"]
    healthcheck:
      test: ["CMD", "hil", "status", "--run", "kundur", "--node", "controller"]
      interval: 5s
      retries: 12

  viewer:
    <<: *hil
    command: ["hil", "view", "--live", "--config", "configs/kundur_two_area.toml", "--web"]
    ports:
      - "9090:9090"   # rerun web viewer
      - "9876:9876"   # its data stream (gRPC)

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
