# One image for all six services; docker-compose.yml picks the entry point per service.
# BASE: python:3.11-slim for users; any Debian bookworm image with python3 and python3-venv
# works too (the compose test builds one with debootstrap where Docker Hub is unreachable).
ARG BASE=python:3.11-slim
FROM ${BASE}
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/coda PATH=/opt/coda/bin:$PATH
WORKDIR /app
# Exactly what the tests ran against: the runtime part of the lock, every hash checked, from
# the index (users) or from a wheelhouse made on the host from the same lock
# (`make wheelhouse`; WHEELHOUSE=wheelhouse), then the project alone.
ARG WHEELHOUSE=
COPY requirements.runtime.lock ./
COPY ${WHEELHOUSE:-requirements.runtime.lock} /wheels/
RUN python3 -m venv /opt/coda \
 && if [ -n "$(ls /wheels/*.whl 2>/dev/null)" ]; then FROM_WHEELS="--no-index --find-links /wheels"; fi \
 && pip install --quiet $FROM_WHEELS --require-hashes -r requirements.runtime.lock \
 && rm -rf /wheels
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
COPY coda ./coda
COPY data ./data
RUN pip install --quiet --no-index --no-deps --no-build-isolation . \
 && pip freeze --all --exclude coda-grasp --exclude pip > /app/installed.txt
# Services connect to the router by name; the memory store keeps its file on a volume.
ENV CODA_CONNECT=tcp/zenoh:7447 CODA_PREFIX=coda CODA_DATA_DIR=/data MPLBACKEND=Agg
# Not root: every container runs as `coda` (uid and gid 10001, home /home/coda), which can
# write only its home, /tmp and /data (made its own here, before VOLUME, so a new volume
# starts owned by it). The code and the venv stay root's, read-only to it.
RUN groupadd --system --gid 10001 coda \
 && useradd --system --uid 10001 --gid 10001 --home-dir /home/coda --create-home \
      --shell /usr/sbin/nologin coda \
 && mkdir -p /data && chown 10001:10001 /data && chmod 0700 /data
VOLUME ["/data"]
USER 10001:10001
CMD ["python", "-m", "services.memory"]
