# syntax=docker/dockerfile:1
#
# hapgs: the ground-station service (and, with another command, the SITL aircraft).
#
# Build from the repository root (compose.yaml does this):
#     docker build -f docker/Dockerfile -t hapgs:0.1.0 .
#
# The package is installed exactly as the README installs it: `python3 dev.py setup` creates
# /app/.venv and runs `pip install -e .[test]` in it. Nothing else is installed.

# Pinned by exact tag: Python 3.11 (the project's minimum), Debian 12 like the CI machine.
FROM python:3.11.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MAVLINK20=1

# A fixed, unprivileged user. It is in `dialout` so a serial autopilot passed in with
# `devices:` can be opened without root (see docker/README.md).
RUN groupadd --system --gid 10001 hapgs \
 && useradd --system --uid 10001 --gid hapgs --groups dialout \
        --home-dir /home/hapgs --create-home --shell /usr/sbin/nologin hapgs

WORKDIR /app
COPY . /app

# The README's install command (see dev.py): .venv with `pip install -e .[test]`.
RUN python3 dev.py setup
ENV PATH=/app/.venv/bin:$PATH

# State (SQLite) and recordings (MCAP) live in /data; compose mounts a named volume here.
# A fresh named volume takes this directory's owner, so the service can write to it.
RUN mkdir -p /data && chown hapgs:hapgs /data

USER hapgs:hapgs

# Only the API (and the console at /) is exposed. MAVLink stays inside the compose network.
EXPOSE 8000

HEALTHCHECK --interval=10s --timeout=4s --start-period=40s --retries=3 \
    CMD ["python", "/app/docker/healthcheck.py", "api", "http://127.0.0.1:8000/api/v1/health"]

# Inside the container the service listens on all interfaces; compose publishes it to
# 127.0.0.1 on the host only. It waits for the autopilot (SITL or real) on UDP 14550.
CMD ["hapgs", "serve", "--mavlink", "udpin:0.0.0.0:14550", "--data", "/data", "--host", "0.0.0.0", "--port", "8000"]
