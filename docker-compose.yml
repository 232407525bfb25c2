# nerfslam-bench at scale: PostgreSQL, Redis, a one-shot migration, the API and N workers (docs/deploy.md).
#   NERFSLAM_TOKEN_SECRET=$(openssl rand -hex 32) docker compose up -d --scale worker=4
#   docker compose exec api nerfslam users create me --admin
#   docker compose exec api nerfslam tokens create --user me --scope submit --scope admin
#   docker compose exec api nerfslam datasets register replica /datasets/Replica
# CPU workers consume evaluation.cpu.<dataset>, GPU workers evaluation.cuda.<dataset>, for each dataset they can
# read; a run goes to the kind its submission asks for, else NERFSLAM_DEFAULT_HARDWARE (cpu unless set), one
# message per sequence. One GPU worker per device, each pinned by device_ids:
#   NERFSLAM_DEFAULT_HARDWARE=cuda COMPOSE_PROFILES=gpu0,gpu1 docker compose up -d --scale worker=0
x-service-env: &service-env
  NERFSLAM_DATABASE_URL: postgresql://nerfslam:${POSTGRES_PASSWORD:-nerfslam}@postgres:5432/nerfslam
  NERFSLAM_BROKER_URL: redis://redis:6379/0
  NERFSLAM_DATA_DIR: /data
  NERFSLAM_ARTIFACT_DIR: /artifacts
  # an fsspec URL (s3://bucket/prefix) keeps the artifacts there, /artifacts staging them (docs/deploy.md)
  NERFSLAM_ARTIFACT_STORE: ${NERFSLAM_ARTIFACT_STORE:-}
  NERFSLAM_TOKEN_SECRET: ${NERFSLAM_TOKEN_SECRET:?set NERFSLAM_TOKEN_SECRET (e.g. openssl rand -hex 32)}
  NERFSLAM_PUBLIC_URL: ${NERFSLAM_PUBLIC_URL:-http://127.0.0.1:8000}

# what every worker shares; the services below add their kind, threads and devices
x-worker: &worker
  build: {context: ., target: worker}
  volumes:
    - data:/data
    - artifacts:/artifacts
    - ${NERFSLAM_DATASETS:-./datasets}:/datasets:ro
  depends_on:
    postgres: {condition: service_healthy}
    redis: {condition: service_healthy}
    migrate: {condition: service_completed_successfully}
  healthcheck:
    test: ["CMD-SHELL", "celery -A worker.celery_app inspect ping -d celery@$$HOSTNAME"]
    interval: 30s
    timeout: 10s
    retries: 3
    start_period: 60s
  # the sweeper requeues a run whose worker is killed; give a running frame time to finish first
  stop_grace_period: 60s
  restart: unless-stopped

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: nerfslam
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-nerfslam}
      POSTGRES_DB: nerfslam
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U nerfslam -d nerfslam"]
      interval: 5s
      timeout: 3s
      retries: 20
      start_period: 10s
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  migrate:
    build: {context: ., target: api}
    command: ["nerfslam", "db", "upgrade"]
    environment: *service-env
    depends_on:
      postgres: {condition: service_healthy}
    restart: "no"

  api:
    build: {context: ., target: api}
    environment:
      <<: *service-env
      # the kind of runs whose submission and scenario ask for none: cpu or cuda
      NERFSLAM_DEFAULT_HARDWARE: ${NERFSLAM_DEFAULT_HARDWARE:-cpu}
    ports:
      - "${NERFSLAM_PORT:-8000}:8000"
    volumes:
      - data:/data
      - artifacts:/artifacts
      - ${NERFSLAM_DATASETS:-./datasets}:/datasets:ro
    depends_on:
      postgres: {condition: service_healthy}
      redis: {condition: service_healthy}
      migrate: {condition: service_completed_successfully}
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/api/v1/health"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 30s
    restart: unless-stopped

  # CPU workers: `--scale worker=N`; each takes sequences from evaluation.cpu.<dataset>
  worker:
    <<: *worker
    environment:
      <<: *service-env
      NERFSLAM_WORKER_KIND: cpu
      # torch threads = the cores the container is given (compose `cpus` is a quota the affinity does not show)
      NERFSLAM_WORKER_THREADS: ${NERFSLAM_WORKER_CPUS:-2}
    cpus: ${NERFSLAM_WORKER_CPUS:-2}

  # One service per GPU, each pinned to its device: `--scale` copies a service's definition unchanged, so every
  # replica of one service would get the same device_ids (and `count: 1` gives each the first GPU). Enable as
  # many as the host has with profiles gpu0..gpu7 (`--profile gpu` = gpu0 alone).
  worker-gpu0: &worker-gpu
    <<: *worker
    profiles: ["gpu", "gpu0"]
    build:
      context: .
      target: worker
      args: {TORCH_BUILD: cuda}
    environment:
      <<: *service-env
      NERFSLAM_WORKER_KIND: cuda
      NERFSLAM_WORKER_THREADS: ${NERFSLAM_GPU_WORKER_THREADS:-4}
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["0"], capabilities: [gpu]}

  worker-gpu1:
    <<: *worker-gpu
    profiles: ["gpu1"]
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["1"], capabilities: [gpu]}

  worker-gpu2:
    <<: *worker-gpu
    profiles: ["gpu2"]
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["2"], capabilities: [gpu]}

  worker-gpu3:
    <<: *worker-gpu
    profiles: ["gpu3"]
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["3"], capabilities: [gpu]}

  worker-gpu4:
    <<: *worker-gpu
    profiles: ["gpu4"]
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["4"], capabilities: [gpu]}

  worker-gpu5:
    <<: *worker-gpu
    profiles: ["gpu5"]
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["5"], capabilities: [gpu]}

  worker-gpu6:
    <<: *worker-gpu
    profiles: ["gpu6"]
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["6"], capabilities: [gpu]}

  worker-gpu7:
    <<: *worker-gpu
    profiles: ["gpu7"]
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, device_ids: ["7"], capabilities: [gpu]}

volumes:
  pgdata:
  redisdata:
  data:
  artifacts:
