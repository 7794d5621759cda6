# Doppel on one host: Redis, SeaweedFS (S3), the API and two CPU workers.
#   docker compose -f deploy/compose.yaml up --build
# See deploy/README.md. Every DOPPEL_* variable is a field of doppel.settings.Settings.
# The S3 credentials below must match deploy/seaweedfs-s3.json: change both together.
name: doppel

x-doppel-env: &doppel-env
  DOPPEL_REDIS_URL: redis://redis:6379/0
  DOPPEL_STORAGE_BACKEND: s3
  DOPPEL_S3_ENDPOINT_URL: http://s3:8333
  # presigned download URLs name the port published on the host
  DOPPEL_S3_PUBLIC_ENDPOINT_URL: ${DOPPEL_S3_PUBLIC_ENDPOINT_URL:-http://127.0.0.1:8333}
  DOPPEL_S3_BUCKET: doppel
  DOPPEL_S3_REGION: us-east-1
  DOPPEL_S3_ACCESS_KEY: ${DOPPEL_S3_ACCESS_KEY:-doppel-dev-access-key}
  DOPPEL_S3_SECRET_KEY: ${DOPPEL_S3_SECRET_KEY:-doppel-dev-secret-key-change-me}

x-worker: &worker
  build:
    context: ..
    dockerfile: docker/worker.Dockerfile
  image: doppel/worker:latest
  restart: unless-stopped
  # `doppel worker` finishes its running job on SIGTERM; give it a moment before SIGKILL.
  stop_grace_period: 2m
  depends_on:
    redis:
      condition: service_healthy
    s3:
      condition: service_healthy
  volumes:
    - work:/var/lib/doppel

services:
  redis:
    image: redis:7
    # Job records live in Redis: keep them across restarts.
    command: ["redis-server", "--appendonly", "yes", "--save", ""]
    restart: unless-stopped
    volumes:
      - redis:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  s3:
    image: chrislusf/seaweedfs:4.48
    # One process: master, volume, filer and the S3 gateway (which checks signatures
    # against the identities in s3.json). The image's entrypoint adds -dir=/data.
    command:
      - server
      - -s3
      - -s3.config=/etc/seaweedfs/s3.json
      - -ip=s3
      - -ip.bind=0.0.0.0
    restart: unless-stopped
    ports:
      - "127.0.0.1:8333:8333"
    volumes:
      - ./seaweedfs-s3.json:/etc/seaweedfs/s3.json:ro
      - s3:/data
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8333/healthz"]
      interval: 5s
      timeout: 3s
      retries: 20

  api:
    build:
      context: ..
      dockerfile: docker/api.Dockerfile
    image: doppel/api:latest
    command: ["serve", "--host", "0.0.0.0", "--port", "8000", "--no-embedded-worker"]
    restart: unless-stopped
    environment:
      <<: *doppel-env
      # SHA-256 hex digests of the accepted keys, as a JSON list: `doppel keys hash TOKEN`.
      # `doppel serve` refuses 0.0.0.0 without any key (here or made by `doppel keys
      # create`): the API restarts until there is one. See deploy/README.md.
      DOPPEL_API_KEY_HASHES: ${DOPPEL_API_KEY_HASHES:-[]}
      DOPPEL_PUBLIC_URL: ${DOPPEL_PUBLIC_URL:-http://localhost:8000}
    ports:
      - "8000:8000"
    depends_on:
      redis:
        condition: service_healthy
      s3:
        condition: service_healthy
    volumes:
      - spool:/var/lib/doppel

  worker:
    <<: *worker
    command: ["worker"]
    environment:
      <<: *doppel-env
      DOPPEL_DEVICE: cpu
      # Two workers share the host's cores; torch on all of them each is much slower.
      DOPPEL_TORCH_THREADS: ${DOPPEL_TORCH_THREADS:-2}
    deploy:
      replicas: 2

  # A GPU worker, only with `--profile gpu` (needs the NVIDIA container toolkit).
  worker-gpu:
    <<: *worker
    profiles: ["gpu"]
    build:
      context: ..
      dockerfile: docker/worker-cuda.Dockerfile
    image: doppel/worker-cuda:latest
    command: ["worker"]
    environment:
      <<: *doppel-env
      DOPPEL_DEVICE: cuda
    deploy:
      replicas: 1
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

volumes:
  redis:
  s3:
  spool:
  work:
