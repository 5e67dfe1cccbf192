# syntax=docker/dockerfile:1
# ddev-hil: plant, ECU and can-utils in one image. Build from the repository root:
#   docker build -f docker/Dockerfile -t ddev-hil .
# The containers talk over SocketCAN, so the *host* kernel needs CAN: `sudo modprobe vcan`
# before `docker compose -f docker/compose.yaml up` (see docs/vcan.md).
FROM python:3.11-slim

# can-utils: candump/canbusload/cansend for watching the bus; iproute2: `ip link` for
# `ddev-hil vcan up`. Versions come from the base image's Debian release; pinning them
# would break the build at every Debian point release.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends can-utils iproute2 \
    && rm -rf /var/lib/apt/lists/*

# Unbuffered: `docker compose logs` shows progress as it happens; no bytecode in the image.
ENV PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /opt/ddev-hil
# The source stays in the image too: docs and commands refer to dbc/ddev.dbc by path.
COPY . .
RUN pip install --no-cache-dir . \
    && useradd --system --uid 10001 --home-dir /opt/ddev-hil hil \
    && mkdir -p /logs && chown hil /logs

# Plant, ECU and logger need no privileges: raw CAN sockets are open to every user. Only
# the vcan service in compose.yaml runs as root with NET_ADMIN, to create vcan0.
USER 10001
ENTRYPOINT []
CMD ["ddev-hil", "--help"]
