# One image for every Magellan service (deploy/compose.yaml runs one container per service from it).
#   docker build -f deploy/Dockerfile -t magellan:latest .
FROM python:3.12-slim
COPY --from=ghcr.io/astral-sh/uv:0.13.8 /uv /usr/local/bin/uv
WORKDIR /app
ENV UV_PROJECT_ENVIRONMENT=/app/.venv UV_LINK_MODE=copy UV_COMPILE_BYTECODE=1 PATH=/app/.venv/bin:$PATH \
    PYTHONUNBUFFERED=1
# the locked dependencies first (a layer that survives code changes), then the code
COPY pyproject.toml uv.lock README.md ./
RUN uv sync --frozen --no-dev --no-install-project
COPY schemas schemas
COPY services services
COPY fsm fsm
COPY deploy deploy
RUN uv sync --frozen --no-dev \
    && useradd --system --home-dir /var/lib/magellan --create-home magellan
USER magellan
EXPOSE 7447
CMD ["magellan", "--help"]
