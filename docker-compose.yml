# `docker compose up`: the eclipse/zenoh router (REST plugin on port 8000, so curl can query
# the memory store) and the six CODA services, each its own container from one image.
# Where the eclipse/zenoh image cannot be pulled, add docker-compose.local.yml (the router is
# `coda router` from the project's own image); CODA_BASE and CODA_WHEELHOUSE build the image
# without a registry (README, "Docker"). Every port is published on 127.0.0.1 only.
x-service: &service
  build:
    context: .
    dockerfile: Dockerfile
    args:
      BASE: ${CODA_BASE:-python:3.11-slim}
      WHEELHOUSE: ${CODA_WHEELHOUSE:-}
  image: coda-grasp:latest
  restart: unless-stopped
  environment:
    CODA_CONNECT: tcp/zenoh:7447
    CODA_PREFIX: coda
  depends_on:
    zenoh:
      condition: service_healthy
  healthcheck:
    test: ["CMD", "python", "-m", "coda.health", "--service", "any"]
    interval: 10s
    timeout: 5s
    retries: 5
    start_period: 20s

services:
  zenoh:
    image: eclipse/zenoh:1.10.0
    # the message limit every CODA session sets (shared.bus.MAX_RX_BYTES: the codec's 8 MiB
    # and framing), so that the router drops an oversized message instead of buffering it
    command: ["--rest-http-port", "8000", "-l", "tcp/0.0.0.0:7447",
              "--cfg", "transport/link/rx/max_message_size:9437184"]
    ports:
      - "127.0.0.1:${CODA_PORT:-7447}:7447"
      - "127.0.0.1:${CODA_REST_PORT:-8000}:8000"
    restart: unless-stopped
    healthcheck:
      test: ["CMD-SHELL", "wget -qO- http://127.0.0.1:8000/@/local/router >/dev/null 2>&1 || exit 1"]
      interval: 10s
      timeout: 3s
      retries: 5

  memory:
    <<: *service
    command: ["python", "-m", "services.memory", "--id", "memory", "--data-dir", "/data"]
    volumes:
      - coda-memory:/data
    healthcheck:
      test: ["CMD", "python", "-m", "coda.health", "--service", "memory"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  hand:
    <<: *service
    command: ["python", "-m", "services.hand", "--id", "hand-1"]
    healthcheck:
      test: ["CMD", "python", "-m", "coda.health", "--service", "hand"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  cloner:
    <<: *service
    command: ["python", "-m", "services.cloner", "--id", "cloner"]
    healthcheck:
      test: ["CMD", "python", "-m", "coda.health", "--service", "cloner"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  evaluator:
    <<: *service
    command: ["python", "-m", "services.evaluator", "--id", "evaluator-1"]
    healthcheck:
      test: ["CMD", "python", "-m", "coda.health", "--service", "evaluator"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  trainer:
    <<: *service
    command: ["python", "-m", "services.trainer", "--id", "trainer"]
    healthcheck:
      test: ["CMD", "python", "-m", "coda.health", "--service", "trainer"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  glove:
    <<: *service
    command: ["python", "-m", "services.glove", "--id", "glove"]
    healthcheck:
      test: ["CMD", "python", "-m", "coda.health", "--service", "glove"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

volumes:
  coda-memory:
