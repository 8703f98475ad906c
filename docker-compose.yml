# Placeholder (the deployment issue completes it): the zenoh router and one service per node, each running
# `hil node NAME --config ...` with HIL_ZENOH_CONNECT pointing at the router.
services:
  router:
    image: eclipse/zenoh:latest
    ports: ["7447:7447"]
