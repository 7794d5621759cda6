# syntax=docker/dockerfile:1
# The CPU worker image: `doppel worker` takes jobs from Redis. The same install as
# docker/api.Dockerfile (docker/install.sh); every step up to the last few is the same
# instruction for instruction, so the two builds share their cached layers.
# Build from the repository root:
#   docker build -f docker/worker.Dockerfile -t doppel/worker .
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
COPY worker ./worker
RUN sh /usr/local/bin/doppel-install project
# Blender, run headless, converts the avatar to FBX (job option formats: ["fbx"]);
# python3-numpy for Blender's own Python
RUN apt-get update -qq \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
       blender python3-numpy \
    && rm -rf /var/lib/apt/lists/*

ENV DOPPEL_DEVICE=cpu
USER doppel
WORKDIR /var/lib/doppel
ENTRYPOINT ["doppel"]
CMD ["worker"]
