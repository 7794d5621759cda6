# syntax=docker/dockerfile:1
# The GPU worker image: `doppel worker` with torch's CUDA build. Build from the
# repository root:
#   docker build -f docker/worker-cuda.Dockerfile -t doppel/worker-cuda .
# Run it with the NVIDIA container toolkit (`docker run --gpus all`, or a pod asking for
# nvidia.com/gpu). torch 2.13.0 from PyPI is built for CUDA 13.0 and brings its own CUDA
# libraries as wheels, so the small `base` flavour of nvidia/cuda is enough (the `runtime`
# flavour would ship the same libraries twice); the host driver must support CUDA 13.0.
ARG CUDA_IMAGE=nvidia/cuda:13.0.0-base-ubuntu24.04
FROM ${CUDA_IMAGE}

# Ubuntu 24.04 ships Python 3.12; the project is built and tested on 3.11, which uv
# installs (a standalone CPython build) into a venv every user can read.
COPY --from=ghcr.io/astral-sh/uv:0.8.14 /uv /usr/local/bin/uv
ENV UV_PYTHON_INSTALL_DIR=/opt/python \
    PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    ANNY_CACHE_DIR=/opt/anny-cache \
    DOPPEL_STORAGE_DIR=/var/lib/doppel/store \
    DOPPEL_SPOOL_DIR=/var/lib/doppel/spool \
    DOPPEL_WORK_DIR=/var/lib/doppel/work
RUN uv venv --python 3.11 --seed /opt/venv \
    && chmod -R a+rX /opt/python /opt/venv

RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/doppel doppel \
    && install -d -o doppel -g doppel /var/lib/doppel

# No TORCH_INDEX_URL: PyPI's torch wheel for Linux is the CUDA build.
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

ENV DOPPEL_DEVICE=cuda
USER doppel
WORKDIR /var/lib/doppel
ENTRYPOINT ["doppel"]
CMD ["worker"]
