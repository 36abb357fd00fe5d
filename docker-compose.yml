# Production-shaped deployment: Postgres, Redis, the API, N participant workers, a house worker
# (baseline computations and rescores, so they never take a participant's slot) and one beat
# (reaper). Every long-running service restarts when it dies.
#   docker compose up --build --scale worker=3
#   docker compose run --rm api featbench benchmark add /data/human    # register a benchmark
# Storage is MinIO (s3://featbench/prod); one root credential here: for ground-truth isolation
# give the api its own MinIO user under the bucket policy in docs/service.md.
x-featbench: &featbench
  build: .
  image: featbench:latest
  restart: unless-stopped
  environment:
    FEATBENCH_HOME: /var/featbench
    FEATBENCH_DATABASE_URL: postgresql+psycopg://featbench:featbench@postgres:5432/featbench
    FEATBENCH_BROKER_URL: redis://redis:6379/0
    FEATBENCH_STORAGE_URL: s3://featbench/prod
    FEATBENCH_STORAGE_ENDPOINT: http://minio:9000
    FEATBENCH_STORAGE_REGION: us-east-1
    FEATBENCH_S3_ACCESS_KEY_ID: featbench
    FEATBENCH_S3_SECRET_ACCESS_KEY: featbench-secret
    FEATBENCH_EMBEDDED_WORKER: "0"
    FEATBENCH_BUILD_DEFAULT_BENCHMARK: "0"
  volumes:
    - ./data:/data:ro
  depends_on:
    postgres: {condition: service_healthy}
    redis: {condition: service_healthy}
    minio-bucket: {condition: service_completed_successfully}

services:
  postgres:
    image: postgres:16
    restart: unless-stopped
    environment: {POSTGRES_USER: featbench, POSTGRES_PASSWORD: featbench, POSTGRES_DB: featbench}
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck: {test: ["CMD", "pg_isready", "-U", "featbench"], interval: 5s, retries: 10}
  redis:
    image: redis:7
    restart: unless-stopped
    command: ["redis-server", "--appendonly", "yes"]
    healthcheck: {test: ["CMD", "redis-cli", "ping"], interval: 5s, retries: 10}
  minio:
    image: minio/minio
    restart: unless-stopped
    command: ["server", "/data"]
    environment: {MINIO_ROOT_USER: featbench, MINIO_ROOT_PASSWORD: featbench-secret}
    volumes: [objects:/data]
    healthcheck: {test: ["CMD", "mc", "ready", "local"], interval: 5s, retries: 10}
  minio-bucket:  # one-shot: the bucket, private, with stale multipart uploads expired
    image: minio/mc
    restart: on-failure
    depends_on: {minio: {condition: service_healthy}}
    entrypoint: ["/bin/sh", "-c", "mc alias set m http://minio:9000 featbench featbench-secret && mc mb --ignore-existing m/featbench && mc anonymous set none m/featbench"]
  api:
    <<: *featbench
    command: ["featbench", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
    ports: ["8000:8000"]
  worker:  # participants' submissions only
    <<: *featbench
    command: ["featbench", "worker", "--queues", "score"]
    deploy: {replicas: 2}
  house:  # baseline computations, baseline and rescore scoring, at a lower CPU priority
    <<: *featbench
    command: ["featbench", "worker", "--queues", "rescore,baselines", "--nice", "10",
              "--concurrency", "1"]
  beat:
    <<: *featbench
    # one process runs the reaper schedule and consumes the maintenance queue
    command: ["featbench", "worker", "--beat", "--queues", "maintenance", "--concurrency", "1"]

volumes:
  pgdata:
  objects:
