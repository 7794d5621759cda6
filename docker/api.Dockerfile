# syntax=docker/dockerfile:1
# The API image: `doppel serve` without an embedded worker (the workers run from
# docker/worker.Dockerfile). Build from the repository root:
#   docker build -f docker/api.Dockerfile -t doppel/api .
FROM python:3.11-slim-bookworm

ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    ANNY_CACHE_DIR=/opt/anny-cache \
    DOPPEL_STORAGE_DIR=/var/lib/doppel/store \
    DOPPEL_SPOOL_DIR=/var/lib/doppel/spool \
    DOPPEL_WORK_DIR=/var/lib/doppel/work

RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/doppel doppel \
    && install -d -o doppel -g doppel /var/lib/doppel

WORKDIR /opt/doppel
COPY docker/install.sh /usr/local/bin/doppel-install
COPY pyproject.toml ./
RUN sh /usr/local/bin/doppel-install deps
RUN sh /usr/local/bin/doppel-install anny-cache

COPY api_schemas ./api_schemas
COPY cli ./cli
COPY doppel ./doppel
COPY service ./service
RUN sh /usr/local/bin/doppel-install project

USER doppel
WORKDIR /var/lib/doppel
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4)"]
ENTRYPOINT ["doppel"]
CMD ["serve", "--host", "0.0.0.0", "--port", "8000", "--no-embedded-worker"]
