# Real deployment: PostgreSQL plus the RGame app. (No Docker engine on the dev machines; the
# test suite runs the same code against SQLite and a loopback PostgreSQL instead, and
# tests/test_scaleout.py runs the "scale" profile's nginx config in front of two replicas.)
#
#   docker compose up                   one app process on :8000
#   docker compose --profile scale up   + replicas app2, app3 and nginx on :8080, which
#                                       routes each session to its replica (docs/scaling.md)
#   docker compose --profile sharded up + the one-machine sharded layout on :8080: session
#                                       shards shard1, shard2 (RGAME_ROLE=sessions), the
#                                       API-only process api (RGAME_ROLE=api) and nginx
#                                       (what `python -m backend.cluster` runs without Docker)
# Use one of the two profiles at a time (both proxies listen on :8080).
#
# Every app process is a replica with its own RGAME_REPLICA_ID (session ids start with it;
# deploy/nginx.conf routes by it). To add one: copy app3 (or shard2) with a new id and
# service name and add it to COMPOSE_REPLICAS (COMPOSE_SHARDS) in backend/proxy.py, then
# `python -m backend.proxy > deploy/nginx-replicas.conf`
# (`python -m backend.proxy --sharded > deploy/nginx-sharded.conf`).

x-app: &app
  build: .
  environment: &app-env
    DATABASE_URL: postgresql+psycopg://rgame:${POSTGRES_PASSWORD:-rgame}@db:5432/rgame
    SECRET_KEY: ${SECRET_KEY:?set SECRET_KEY}
    HOST: 0.0.0.0
    PORT: "8000"
  # Migrate, make sure the samples partitions of the coming months exist, serve. `exec`:
  # the server must be PID 1 to get docker stop's SIGTERM (the shell would not pass it on).
  command: >-
    sh -c "alembic upgrade head && python -m backend.storage.partitions --months-ahead 3
    && exec python -m backend"
  # SIGTERM drains within RGAME_SHUTDOWN_DRAIN_SECONDS (8 s), then the final flush
  stop_grace_period: 20s
  healthcheck:
    test: ["CMD", "python", "-c",
           "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/api/health', timeout=3)"]
    interval: 5s
    timeout: 4s
    retries: 30
  restart: unless-stopped

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: rgame
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-rgame}
      POSTGRES_DB: rgame
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U rgame -d rgame"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  app:
    <<: *app
    depends_on:
      db:
        condition: service_healthy
    environment:
      <<: *app-env
      RGAME_REPLICA_ID: r1
    ports:
      - "8000:8000"

  # -- profile "scale": more replicas behind nginx -------------------------------------
  # They start once app has migrated the database (no two migrations at once).
  app2:
    <<: *app
    profiles: [scale]
    depends_on:
      app:
        condition: service_healthy
    environment:
      <<: *app-env
      RGAME_REPLICA_ID: r2

  app3:
    <<: *app
    profiles: [scale]
    depends_on:
      app:
        condition: service_healthy
    environment:
      <<: *app-env
      RGAME_REPLICA_ID: r3

  proxy:
    image: nginx:1.27
    profiles: [scale]
    # deploy/nginx.conf unchanged; its two includes are the compose ones (same directory).
    command: ["nginx", "-p", "/etc/nginx/", "-c", "/etc/nginx/rgame/nginx.conf",
              "-g", "daemon off;"]
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/rgame/nginx.conf:ro
      - ./deploy/nginx-replicas.conf:/etc/nginx/rgame/nginx-replicas.conf:ro
      - ./deploy/nginx-listen.conf:/etc/nginx/rgame/nginx-listen.conf:ro
    depends_on:
      app:
        condition: service_healthy
      app2:
        condition: service_healthy
      app3:
        condition: service_healthy
    ports:
      - "8080:8080"
    restart: unless-stopped

  # -- profile "sharded": one machine, a session process per core, the API apart -------
  # The tick path (the shards and the proxy relaying their websockets) gets the most CPU
  # weight between containers, the API the least (backend/cluster.py does the same with
  # niceness and SCHED_IDLE inside one cgroup).
  shard1:
    <<: *app
    profiles: [sharded]
    cpu_shares: 4096
    depends_on:
      app:
        condition: service_healthy
    environment:
      <<: *app-env
      RGAME_REPLICA_ID: s1
      RGAME_ROLE: sessions

  shard2:
    <<: *app
    profiles: [sharded]
    cpu_shares: 4096
    depends_on:
      app:
        condition: service_healthy
    environment:
      <<: *app-env
      RGAME_REPLICA_ID: s2
      RGAME_ROLE: sessions

  # Dashboard, exports, studies, crowd, accounts: never in a process with ticking sessions;
  # the lowest CPU priority (backend/cluster.py likewise): SCHED_IDLE inside the container,
  # and the least CPU weight between containers (each container is a cgroup, and a policy
  # only orders the tasks within one), so a shard waking for a tick always comes first.
  api:
    <<: *app
    profiles: [sharded]
    cpu_shares: 2
    depends_on:
      app:
        condition: service_healthy
    environment:
      <<: *app-env
      RGAME_REPLICA_ID: api
      RGAME_ROLE: api
    command: >-
      sh -c "exec chrt --idle 0 python -m backend"

  proxy-sharded:
    image: nginx:1.27
    profiles: [sharded]
    cpu_shares: 4096
    command: ["nginx", "-p", "/etc/nginx/", "-c", "/etc/nginx/rgame/nginx.conf",
              "-g", "daemon off;"]
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/rgame/nginx.conf:ro
      - ./deploy/nginx-sharded.conf:/etc/nginx/rgame/nginx-replicas.conf:ro
      - ./deploy/nginx-listen.conf:/etc/nginx/rgame/nginx-listen.conf:ro
    depends_on:
      shard1:
        condition: service_healthy
      shard2:
        condition: service_healthy
      api:
        condition: service_healthy
    ports:
      - "8080:8080"
    restart: unless-stopped

volumes:
  pgdata:
