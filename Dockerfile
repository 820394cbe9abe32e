# One image for all six services; docker-compose.yml picks the entry point per service.
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
COPY pyproject.toml README.md requirements.lock ./
COPY shared ./shared
COPY services ./services
COPY coda ./coda
COPY data ./data
# Exactly what the tests ran against: the lock, hashes checked, then the project alone.
RUN pip install --quiet --require-hashes -r requirements.lock \
 && pip install --quiet --no-deps --no-build-isolation .
# Services connect to the router by name; the memory store keeps its file on a volume.
ENV CODA_CONNECT=tcp/zenoh:7447 CODA_PREFIX=coda CODA_DATA_DIR=/data
VOLUME ["/data"]
CMD ["python", "-m", "services.memory"]
