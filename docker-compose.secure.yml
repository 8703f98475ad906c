# Override: authentication and access control (docs/security.md). Write the identities first, on the host:
#   hil secrets configs/kundur_two_area.toml secrets --record recordings/kundur.mcap --view web
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
# The router gets the users file and the ACL generated from the config; each service gets only its own
# credentials file (HIL_ZENOH_CREDENTIALS), mounted by compose at /run/secrets/<name>.
x-auth: &auth
  HIL_ZENOH_CONNECT: tcp/router:7447
  HIL_CONTROLLER: ${HIL_CONTROLLER:-str}

services:
  router:
    command: ["hil", "router", "--listen", "tcp/0.0.0.0:7447", "--users", "/run/secrets/users", "--acl",
              "/run/secrets/acl"]
    secrets: [users, acl]
  recorder:
    environment: {<<: *auth, HIL_ZENOH_CREDENTIALS: /run/secrets/recorder}
    secrets: [recorder]
  tsa:
    environment: {<<: *auth, HIL_ZENOH_CREDENTIALS: /run/secrets/tsa}
    secrets: [tsa]
  fdne:
    environment: {<<: *auth, HIL_ZENOH_CREDENTIALS: /run/secrets/fdne}
    secrets: [fdne]
  controller:
    environment: {<<: *auth, HIL_ZENOH_CREDENTIALS: /run/secrets/controller}
    secrets: [controller]
  viewer:
    environment: {<<: *auth, HIL_ZENOH_CREDENTIALS: /run/secrets/viewer}
    secrets: [viewer]
  emt:
    environment: {<<: *auth, HIL_ZENOH_CREDENTIALS: /run/secrets/emt}
    secrets: [emt]

secrets:
  users: {file: ./secrets/users.txt}
  acl: {file: ./secrets/acl.json5}
  recorder: {file: ./secrets/recorder.cred}
  tsa: {file: ./secrets/tsa.cred}
  fdne: {file: ./secrets/fdne.cred}
  controller: {file: ./secrets/controller.cred}
  viewer: {file: ./secrets/viewer.cred}
  emt: {file: ./secrets/emt.cred}
