# Real deployment: PostgreSQL plus the RGame app. (No Docker engine on the dev machines; the
# test suite runs the same code against SQLite and a loopback PostgreSQL instead.)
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
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      DATABASE_URL: postgresql+psycopg://rgame:${POSTGRES_PASSWORD:-rgame}@db:5432/rgame
      SECRET_KEY: ${SECRET_KEY:?set SECRET_KEY}
      HOST: 0.0.0.0
      PORT: "8000"
    ports:
      - "8000:8000"
    restart: unless-stopped

volumes:
  pgdata:
