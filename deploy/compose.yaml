# Three torquelab nodes sharing one PostgreSQL queue, on one machine:
#
#   docker compose -f deploy/compose.yaml up --build
#
# - api-1  (http://localhost:8080): the API and the dashboard; also runs job runs.
# - api-2  (http://localhost:8081): the API only (--api-only); every node answers the same.
# - worker: `torquelab worker`, runs job runs; serves only health and metrics.
#   More workers: `docker compose -f deploy/compose.yaml up --scale worker=3`.
#
# - objects: MinIO, the S3-compatible store of studies' Parquet tables (bucket
#   `studies`, made by objects-bucket); sweeps of more than 20,000 runs are studies.
#
# Jobs submitted to either API node are claimed by api-1 and the workers; kill
# any of them and its runs (or a study's shards) are claimed again when their
# leases (30 s) run out. See docs/deploy.md and docs/scale.md.

x-torquelab: &torquelab
  build:
    context: ..
    dockerfile: Dockerfile
  image: torquelab:local
  restart: unless-stopped
  depends_on:
    postgres:
      condition: service_healthy
    objects-bucket:
      condition: service_completed_successfully
  stop_grace_period: 40s
  environment:
    TORQUELAB_DATABASE_URL: postgres://torquelab:torquelab@postgres:5432/torquelab
    TORQUELAB_RESULTS_URL: s3://studies/torquelab
    AWS_ENDPOINT_URL: http://objects:9000
    AWS_ALLOW_HTTP: "true"
    AWS_REGION: us-east-1
    AWS_ACCESS_KEY_ID: torquelab
    AWS_SECRET_ACCESS_KEY: torquelab-objects
    TORQUELAB_RESULT_TTL_S: "604800"
    TORQUELAB_LOG: info

services:
  postgres:
    image: postgres:15-bookworm
    environment:
      POSTGRES_USER: torquelab
      POSTGRES_PASSWORD: torquelab
      POSTGRES_DB: torquelab
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U torquelab -d torquelab"]
      interval: 2s
      timeout: 3s
      retries: 30

  objects:
    image: minio/minio:latest
    command: ["server", "/data"]
    environment:
      MINIO_ROOT_USER: torquelab
      MINIO_ROOT_PASSWORD: torquelab-objects
    volumes:
      - objects:/data
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 2s
      timeout: 3s
      retries: 30

  objects-bucket:
    image: minio/mc:latest
    depends_on:
      objects:
        condition: service_healthy
    entrypoint:
      - sh
      - -c
      - mc alias set store http://objects:9000 torquelab torquelab-objects && mc mb --ignore-existing store/studies

  api-1:
    <<: *torquelab
    command: ["serve"]
    ports:
      - "8080:8080"

  api-2:
    <<: *torquelab
    command: ["serve", "--api-only"]
    ports:
      - "8081:8080"

  worker:
    <<: *torquelab
    # The image sets TORQUELAB_LISTEN, so a worker serves /healthz, /readyz and
    # /metrics on 8080 (inside its container only) and the image's health check applies.
    command: ["worker"]

volumes:
  pgdata: {}
  objects: {}
