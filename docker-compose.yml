# Two l2rsi replicas behind HAProxy: maps, descriptors and keys in PostgreSQL, session state on
# Redis (AOF, fsync every second), and a one-shot map import.
# Untested by CI (no container engine on the project's machines): CI validates this file
# against the Compose specification (deploy/schema/compose-spec.json) and deploy/haproxy.cfg
# with `haproxy -c` (scripts/check_deploy.sh).
#   docker compose up -d postgres && docker compose run --rm import && docker compose up -d
name: l2rsi

x-l2rsi: &l2rsi
  image: l2rsi:latest
  build:
    context: .
    dockerfile: docker/Dockerfile
  environment:
    L2RSI_DATABASE__URL: postgres://l2rsi:l2rsi@postgres:5432/l2rsi
    L2RSI_SESSIONS__STORE: redis://redis:6379
    L2RSI_INDEX__CACHE_DIR: /var/lib/l2rsi/index
  volumes:
    - l2rsi-data:/var/lib/l2rsi
  depends_on:
    postgres:
      condition: service_healthy
    redis:
      condition: service_healthy

services:
  postgres:
    image: docker.io/library/postgres:15
    environment:
      POSTGRES_USER: l2rsi
      POSTGRES_PASSWORD: l2rsi
      POSTGRES_DB: l2rsi
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "l2rsi", "-d", "l2rsi"]
      interval: 5s
      timeout: 3s
      retries: 20

  # Session state. A vehicle's session is its last ~50 queries: AOF with fsync every second
  # loses at most the last second of updates on a crash, which the vehicle sees as a 409
  # sequence_conflict naming the number to resend from (never as a wrong answer).
  redis:
    image: docker.io/library/redis:7
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", ""]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

  # One-shot: imports the map raster mounted at ./var/map (satellite.tif of `l2rsi sim world`).
  import:
    <<: *l2rsi
    command: ["map", "import", "/map/satellite.tif", "--name", "map", "--replace"]
    volumes:
      - l2rsi-data:/var/lib/l2rsi
      - ./var/map:/map:ro
    restart: "no"
    profiles: ["import"]

  replica1:
    <<: *l2rsi
    restart: unless-stopped

  replica2:
    <<: *l2rsi
    restart: unless-stopped

  haproxy:
    image: docker.io/library/haproxy:2.8
    environment:
      L2RSI_REPLICA_1: replica1:8080
      L2RSI_REPLICA_2: replica2:8080
    volumes:
      - ./deploy/haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    ports:
      - "8080:8080"
    depends_on:
      - replica1
      - replica2
    restart: unless-stopped

volumes:
  postgres-data:
  redis-data:
  l2rsi-data:
