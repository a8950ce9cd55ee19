# One machine: Redis, the API, a validator of uploads and one worker per GPU, sharing a
# data volume.
# docker compose -f docker/compose.yaml up --build
name: soac

# Redis takes a password (SOAC_REDIS_PASSWORD, required): whoever reaches the queue could
# otherwise enqueue code for the workers to run.
x-soac-env: &soac-env
  SOAC_REDIS_URL: redis://:${SOAC_REDIS_PASSWORD:?set SOAC_REDIS_PASSWORD}@redis:6379/0
  SOAC_DATA_DIR: /data

services:
  redis:
    image: redis:7.2-alpine
    # Jobs must survive a restart (AOF) and must never be evicted under memory pressure.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "always",
              "--maxmemory-policy", "noeviction", "--save", "",
              "--requirepass", "${SOAC_REDIS_PASSWORD:?set SOAC_REDIS_PASSWORD}"]
    environment:
      SOAC_REDIS_PASSWORD: ${SOAC_REDIS_PASSWORD:?set SOAC_REDIS_PASSWORD}
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "REDISCLI_AUTH=$$SOAC_REDIS_PASSWORD redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build:
      context: ..
      dockerfile: docker/api.Dockerfile
    environment:
      <<: *soac-env
      SOAC_MAX_UPLOAD_BYTES: "8589934592"
      # Uploads are validated by the validator service, not beside the API.
      SOAC_VALIDATION_WORKERS: "0"
    ports:
      - "8000:8000"
    volumes:
      - soac-data:/data
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  # Unpacks and validates uploads (CPU only: the API's image); add replicas for more.
  validator:
    build:
      context: ..
      dockerfile: docker/api.Dockerfile
    command: ["soac", "worker", "--validation"]
    environment:
      <<: *soac-env
    volumes:
      - soac-data:/data
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  worker-gpu0:
    build:
      context: ..
      dockerfile: docker/worker.Dockerfile
    environment:
      <<: *soac-env
      SOAC_JOB_TIMEOUT_S: "21600"
    volumes:
      - soac-data:/data
    depends_on:
      redis:
        condition: service_healthy
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["0"]
              capabilities: [gpu]
    restart: unless-stopped

  worker-gpu1:
    build:
      context: ..
      dockerfile: docker/worker.Dockerfile
    environment:
      <<: *soac-env
      SOAC_JOB_TIMEOUT_S: "21600"
    volumes:
      - soac-data:/data
    depends_on:
      redis:
        condition: service_healthy
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              device_ids: ["1"]
              capabilities: [gpu]
    restart: unless-stopped

volumes:
  redis-data:
  soac-data:
