# ddev-hil on vcan0 in containers: plant, ECU and a candump logger share one network
# namespace that holds vcan0.
#
# Host prerequisites (Linux): Docker Engine with compose v2, and the vcan module loaded in
# the host kernel -- containers cannot load modules:
#     sudo modprobe vcan
# Then, from the repository root:
#     docker compose -f docker/compose.yaml up --build
# The candump log, the plant's truth.csv and plant.json end up in the volume `logs`
# (docker compose -f docker/compose.yaml cp candump:/logs ./logs).
#
# Variables (environment or an .env file): DDEV_SCENARIO (default dlc), DDEV_TIME_SCALE
# (default 1; K > 1 stretches every period and timeout K times, for slow hosts).
name: ddev-hil

x-image: &image
  image: ddev-hil:latest
  init: true  # forward SIGTERM so plant and ECU shut down cleanly on `docker compose down`

# Plant and ECU ask for SCHED_FIFO and mlockall (best effort, dbc/runtime/realtime.py: each
# reports what it got and runs without). These make both possible; a Docker daemon on
# cgroup v2 may still refuse SCHED_FIFO without --cpu-rt-runtime, which is harmless.
x-realtime: &realtime
  cap_add: [SYS_NICE]
  ulimits:
    memlock: -1
  # SIGINT is their Ctrl-C: the ECU prints its JSON summary, the plant writes its truth and
  # summary so far. (SIGTERM would end them without either.)
  stop_signal: SIGINT

services:
  # Owns the network namespace: creates vcan0 in it (NET_ADMIN, root) and keeps it alive.
  vcan:
    <<: *image
    build:
      context: ..
      dockerfile: docker/Dockerfile
    user: root
    cap_add: [NET_ADMIN]
    command: ["sh", "-c", "ddev-hil vcan up && exec sleep infinity"]
    healthcheck:
      test: ["CMD", "ddev-hil", "vcan", "status"]
      interval: 2s
      timeout: 5s
      retries: 15

  # Started once the ECU is on the bus, as `ddev-hil run` does: scenario time 0 is the
  # plant's first step, so the scenario never runs without a controller. Exits when the
  # scenario is done.
  plant:
    <<: [*image, *realtime]
    network_mode: service:vcan
    depends_on:
      ecu:
        condition: service_healthy
    restart: "no"
    command: ["ddev-hil", "plant", "--bus", "socketcan:vcan0",
              "--scenario", "${DDEV_SCENARIO:-dlc}", "--time-scale", "${DDEV_TIME_SCALE:-1}",
              "--truth", "/logs/truth.csv", "--summary", "/logs/plant.json"]
    volumes:
      - logs:/logs

  # Healthy once its ECU_TorqueCmd (ID 0x100) is on vcan0, seen by a one-shot candump.
  ecu:
    <<: [*image, *realtime]
    network_mode: service:vcan
    depends_on:
      vcan:
        condition: service_healthy
      candump:
        condition: service_started
    command: ["ddev-hil", "ecu", "--bus", "socketcan:vcan0",
              "--time-scale", "${DDEV_TIME_SCALE:-1}"]
    healthcheck:
      test: ["CMD-SHELL", "candump -n 1 -T 3000 vcan0,100:7FF | grep -q ' 100 '"]
      interval: 3s
      timeout: 10s
      retries: 20
      start_period: 10s

  # Stock candump in log format (-l writes candump-<date>_<time>.log in the working dir);
  # plant and ECU wait for it, so the log has their first frames.
  candump:
    <<: *image
    network_mode: service:vcan
    depends_on:
      vcan:
        condition: service_healthy
    working_dir: /logs
    command: ["candump", "-l", "vcan0"]
    volumes:
      - logs:/logs

volumes:
  logs:
