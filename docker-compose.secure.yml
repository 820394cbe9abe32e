# The secure profile (docs/architecture.md, "Trust model"; deploy/secure/): every service logs
# in as its own user and the router enforces who may say what. Make the credentials first
# (owner-only files; passwords kept on a re-run), then add this file:
#   .venv/bin/python -m coda.secure compose .coda/compose-secure
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up -d
# Without Docker Hub, add docker-compose.local.yml after this file. The CLI on the host logs
# in with --zenoh-config .coda/compose-secure/client.json5.
x-secure: &secure
  - "${CODA_SECURE_DIR:-./.coda/compose-secure}:/secure:ro"

services:
  zenoh:
    command: ["-c", "/secure/router.json5", "--rest-http-port", "8000", "-l", "tcp/0.0.0.0:7447"]
    environment:
      CODA_ZENOH_CONFIG: /secure/router.json5
    volumes: *secure
  memory:
    environment:
      CODA_ZENOH_CONFIG: /secure/memory.json5
    volumes: *secure
  hand:
    environment:
      CODA_ZENOH_CONFIG: /secure/hand-1.json5
    volumes: *secure
  cloner:
    environment:
      CODA_ZENOH_CONFIG: /secure/cloner.json5
    volumes: *secure
  evaluator:
    environment:
      CODA_ZENOH_CONFIG: /secure/evaluator-1.json5
    volumes: *secure
  trainer:
    environment:
      CODA_ZENOH_CONFIG: /secure/trainer.json5
    volumes: *secure
  glove:
    environment:
      CODA_ZENOH_CONFIG: /secure/glove.json5
    volumes: *secure
