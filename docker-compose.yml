# nerfslam-bench at scale: PostgreSQL, Redis, a one-shot migration, the API and N workers.
#   NERFSLAM_TOKEN_SECRET=$(openssl rand -hex 32) docker compose up -d --scale worker=4
#   docker compose exec api nerfslam tokens create --name me
#   docker compose exec api nerfslam datasets register replica /datasets/Replica
# GPU workers (NVIDIA container toolkit): docker compose --profile gpu up -d --scale worker-gpu=2
x-service-env: &service-env
  NERFSLAM_DATABASE_URL: postgresql://nerfslam:${POSTGRES_PASSWORD:-nerfslam}@postgres:5432/nerfslam
  NERFSLAM_BROKER_URL: redis://redis:6379/0
  NERFSLAM_DATA_DIR: /data
  NERFSLAM_ARTIFACT_DIR: /artifacts
  NERFSLAM_TOKEN_SECRET: ${NERFSLAM_TOKEN_SECRET:?set NERFSLAM_TOKEN_SECRET (e.g. openssl rand -hex 32)}
  NERFSLAM_PUBLIC_URL: ${NERFSLAM_PUBLIC_URL:-http://127.0.0.1:8000}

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
    environment: *service-env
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

  worker: &worker
    build: {context: ., target: worker}
    environment: *service-env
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

  worker-gpu:
    <<: *worker
    profiles: ["gpu"]
    build:
      context: .
      target: worker
      args: {TORCH_BUILD: cuda}
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

volumes:
  pgdata:
  redisdata:
  data:
  artifacts:
