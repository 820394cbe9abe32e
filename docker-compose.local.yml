# Where the eclipse/zenoh image cannot be pulled (no Docker Hub): the router is `coda router`
# from the project's own image, on the same name and port, so the services are unchanged.
#   docker compose -f docker-compose.yml -f docker-compose.local.yml up -d
services:
  zenoh:
    image: coda-grasp:latest
    pull_policy: never  # built by the services from this repo, never on a registry
    command: ["python", "-m", "coda.cli", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: !override
      - "127.0.0.1:${CODA_PORT:-7447}:7447"
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 1)"]
      interval: 5s
      timeout: 3s
      retries: 10
