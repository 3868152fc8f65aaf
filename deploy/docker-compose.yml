# PSFA on one Docker host with the external services: API, a CPU worker (animate, render,
# webhooks), a training worker (enroll), Redis, PostgreSQL and MinIO (S3-compatible artifacts).
#   cp deploy/env.example deploy/.env   # set PSFA_SECRET_KEY
#   docker compose -f deploy/docker-compose.yml up --build
#   docker compose -f deploy/docker-compose.yml run --rm api python -m service create-key --tenant acme
name: psfa

x-psfa: &psfa
  image: psfa:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  env_file: [.env]
  environment:
    PSFA_DATABASE_URL: postgresql://psfa:psfa@postgres:5432/psfa
    PSFA_BROKER_URL: redis://redis:6379/0
    PSFA_STORAGE_URL: s3://psfa-artifacts/compose
    AWS_ENDPOINT_URL: http://minio:9000
  volumes:
    - psfa-work:/var/lib/psfa
  restart: unless-stopped
  depends_on:
    postgres: {condition: service_healthy}
    redis: {condition: service_healthy}
    minio-init: {condition: service_completed_successfully}

services:
  api:
    <<: *psfa
    command: ["sh", "-c", "python -m service migrate && exec uvicorn --factory service.app:create_app --host 0.0.0.0 --port 8000 --workers 2"]
    ports: ["8000:8000"]

  worker-cpu:
    <<: *psfa
    command: ["python", "-m", "worker", "--queues", "cpu", "--concurrency", "2", "--name", "cpu@%h"]
    stop_grace_period: 60s

  worker-train:
    <<: *psfa
    command: ["python", "-m", "worker", "--queues", "train", "--concurrency", "1", "--name", "train@%h"]
    stop_grace_period: 120s

  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]
    volumes: [redis-data:/data]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  postgres:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: psfa
      POSTGRES_PASSWORD: psfa
      POSTGRES_DB: psfa
    volumes: [postgres-data:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U psfa"]
      interval: 5s
      retries: 10

  minio:
    image: minio/minio:latest
    command: ["server", "/data", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: psfa
      MINIO_ROOT_PASSWORD: psfa-minio-secret
    volumes: [minio-data:/data]
    ports: ["9001:9001"]
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      retries: 10

  minio-init:
    image: minio/mc:latest
    depends_on:
      minio: {condition: service_healthy}
    entrypoint: ["sh", "-c", "mc alias set local http://minio:9000 psfa psfa-minio-secret && mc mb --ignore-existing local/psfa-artifacts"]
    restart: "no"

volumes:
  psfa-work:
  redis-data:
  postgres-data:
  minio-data:
