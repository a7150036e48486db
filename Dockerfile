FROM python:3.11-slim
WORKDIR /app
RUN apt-get update && apt-get install -y --no-install-recommends build-essential libpq5 && rm -rf /var/lib/apt/lists/*
COPY pyproject.toml README.md alembic.ini ./
COPY service service
COPY workers workers
COPY migrations migrations
RUN pip install --no-cache-dir -e .
ENV BENTHIC_DATA_DIR=/data
EXPOSE 8000
CMD ["benthic", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
