# syntax=docker/dockerfile:1
# One image for every service; the service is the command, e.g.
#   docker run IMAGE python -m services.physics
# Built from uv.lock so the image has exactly the tested versions.

FROM python:3.11-slim-bookworm AS build
COPY --from=ghcr.io/astral-sh/uv:0.13.14 /uv /usr/local/bin/uv
ENV UV_COMPILE_BYTECODE=1 \
    UV_LINK_MODE=copy \
    UV_PYTHON_DOWNLOADS=never \
    UV_PROJECT_ENVIRONMENT=/opt/venv
WORKDIR /src
# Dependencies first (cached layer), then the project itself.
COPY pyproject.toml uv.lock README.md ./
RUN uv sync --locked --no-dev --no-install-project
COPY shared ./shared
COPY services ./services
# The vendored demonstrations (the door task learns from them): /app/data for imports from
# /app, and inside the wheel (pyproject.toml) for the installed package.
COPY data/dapg-door ./data/dapg-door
RUN uv sync --locked --no-dev --no-editable

FROM python:3.11-slim-bookworm AS runtime
# EGL/OSMesa for headless MuJoCo rendering (figures, movies).
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libosmesa6 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 10001 mm
COPY --from=build /opt/venv /opt/venv
COPY --from=build /src /app
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    MUJOCO_GL=egl \
    MM_BUS_CONNECT=tcp/router:7447
WORKDIR /app
USER 10001
CMD ["manifolds", "--help"]
