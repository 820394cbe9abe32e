# The secure profile (docs/architecture.md, "Trust model"; deploy/secure/): every service logs
# in as its own user and the router enforces who may say what. Make the credentials first
# (a 0700 directory; passwords kept on a re-run), then add this file:
#   .venv/bin/python -m coda.secure compose .coda/compose-secure
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up -d
# Without Docker Hub, add docker-compose.local.yml after this file. The CLI on the host logs
# in with --zenoh-config .coda/compose-secure/client.json5.
#
# - No REST plugin here (`--rest-http-port none`, port 8000 not published): its requests start
#   inside the router, where Zenoh checks no login and no ingress rule, so anyone reaching it
#   could put outcomes, antigens or hand commands. The router's healthcheck is a TCP check.
# - Each container mounts only its own file (read-only, one file, never the directory): a
#   service its `<instance>.json5`, the router its router.json5 and users.txt. The services run
#   as the image's user (uid 10001, not root), which reads them because `coda.secure compose`
#   makes these files 0644 inside the 0700 directory. A missing file is an error at `up`
#   (create_host_path: false), not an empty directory made in its place.
services:
  zenoh:
    command: ["-c", "/secure/router.json5", "--rest-http-port", "none", "-l", "tcp/0.0.0.0:7447"]
    environment:
      CODA_ZENOH_CONFIG: /secure/router.json5
    ports: !override
      - "127.0.0.1:${CODA_PORT:-7447}:7447"
    healthcheck:
      # the router listens on 7447 (busybox nc in the eclipse/zenoh image; /proc/net/tcp,
      # 0x1D17 in state 0A = LISTEN, where nc cannot -z); no HTTP, no credentials needed
      test:
        - CMD-SHELL
        - >-
          nc -z 127.0.0.1 7447 2>/dev/null
          || grep -qE '^ *[0-9]+: [0-9A-F]+:1D17 [0-9A-F]+:[0-9A-F]+ 0A' /proc/net/tcp
          || exit 1
    volumes:
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/router.json5
        target: /secure/router.json5
        read_only: true
        bind: {create_host_path: false}
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/users.txt
        target: /secure/users.txt
        read_only: true
        bind: {create_host_path: false}
  memory:
    environment:
      CODA_ZENOH_CONFIG: /secure/memory.json5
    volumes:
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/memory.json5
        target: /secure/memory.json5
        read_only: true
        bind: {create_host_path: false}
  hand:
    # mesh: and urdf: files only from pybullet_data and /objects (mount your own there), as
    # `coda up --secure` does: a trial request must not make the hand open any other file
    command: ["python", "-m", "services.hand", "--id", "hand-1", "--objects-dir", "/objects"]
    environment:
      CODA_ZENOH_CONFIG: /secure/hand-1.json5
    volumes:
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/hand-1.json5
        target: /secure/hand-1.json5
        read_only: true
        bind: {create_host_path: false}
  cloner:
    environment:
      CODA_ZENOH_CONFIG: /secure/cloner.json5
    volumes:
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/cloner.json5
        target: /secure/cloner.json5
        read_only: true
        bind: {create_host_path: false}
  evaluator:
    environment:
      CODA_ZENOH_CONFIG: /secure/evaluator-1.json5
    volumes:
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/evaluator-1.json5
        target: /secure/evaluator-1.json5
        read_only: true
        bind: {create_host_path: false}
  trainer:
    environment:
      CODA_ZENOH_CONFIG: /secure/trainer.json5
    volumes:
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/trainer.json5
        target: /secure/trainer.json5
        read_only: true
        bind: {create_host_path: false}
  glove:
    environment:
      CODA_ZENOH_CONFIG: /secure/glove.json5
    volumes:
      - type: bind
        source: ${CODA_SECURE_DIR:-./.coda/compose-secure}/glove.json5
        target: /secure/glove.json5
        read_only: true
        bind: {create_host_path: false}
