# Production-shaped deployment: Postgres, Redis, the API and N workers plus one beat (reaper).
#   docker compose up --build --scale worker=3
#   docker compose run --rm api featbench benchmark add /data/human    # register a benchmark
# Storage is a shared volume (FEATBENCH_STORAGE_URL); S3 is not implemented yet (docs/service.md).
x-featbench: &featbench
  build: .
  image: featbench:latest
  environment:
    FEATBENCH_HOME: /var/featbench
    FEATBENCH_DATABASE_URL: postgresql+psycopg://featbench:featbench@postgres:5432/featbench
    FEATBENCH_BROKER_URL: redis://redis:6379/0
    FEATBENCH_STORAGE_URL: /srv/storage
    FEATBENCH_EMBEDDED_WORKER: "0"
    FEATBENCH_BUILD_DEFAULT_BENCHMARK: "0"
  volumes:
    - storage:/srv/storage
    - ./data:/data:ro
  depends_on:
    postgres: {condition: service_healthy}
    redis: {condition: service_healthy}

services:
  postgres:
    image: postgres:16
    environment: {POSTGRES_USER: featbench, POSTGRES_PASSWORD: featbench, POSTGRES_DB: featbench}
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck: {test: ["CMD", "pg_isready", "-U", "featbench"], interval: 5s, retries: 10}
  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    healthcheck: {test: ["CMD", "redis-cli", "ping"], interval: 5s, retries: 10}
  api:
    <<: *featbench
    command: ["featbench", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
    ports: ["8000:8000"]
  worker:
    <<: *featbench
    command: ["featbench", "worker", "--queues", "score,rescore"]
    deploy: {replicas: 2}
  beat:
    <<: *featbench
    # one process runs the reaper schedule and consumes the maintenance queue
    command: ["featbench", "worker", "--beat", "--queues", "maintenance", "--concurrency", "1"]

volumes:
  pgdata:
  storage:
