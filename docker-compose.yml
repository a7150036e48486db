# PostGIS + API + worker. `docker compose up` serves the API on http://127.0.0.1:8000.
# Tests can use the database alone: `docker compose up -d db` and
# BENTHIC_TEST_DATABASE_URL=postgresql://postgres:postgres@127.0.0.1:5433/benthic make test
services:
  db:
    image: postgis/postgis:15-3.4
    environment:
      POSTGRES_USER: postgres
      POSTGRES_PASSWORD: postgres
      POSTGRES_DB: benthic
    ports:
      - "5433:5432"
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U postgres -d benthic"]
      interval: 2s
      timeout: 3s
      retries: 30

  api:
    build: .
    command: ["sh", "-c", "benthic migrate && benthic serve --host 0.0.0.0 --port 8000 --no-worker"]
    environment:
      BENTHIC_DATABASE_URL: postgresql+psycopg://postgres:postgres@db:5432/benthic
      BENTHIC_DATA_DIR: /data
    ports:
      - "8000:8000"
    volumes:
      - benthic-data:/data
    depends_on:
      db:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import httpx; httpx.get('http://127.0.0.1:8000/healthz').raise_for_status()"]
      interval: 3s
      timeout: 3s
      retries: 40
    restart: unless-stopped

  worker:
    build: .
    command: ["benthic", "worker"]
    environment:
      BENTHIC_DATABASE_URL: postgresql+psycopg://postgres:postgres@db:5432/benthic
      BENTHIC_DATA_DIR: /data
    volumes:
      - benthic-data:/data
    depends_on:
      db:
        condition: service_healthy
      api:
        condition: service_healthy  # the api applied the migrations
    restart: unless-stopped

volumes:
  pgdata:
  benthic-data:
