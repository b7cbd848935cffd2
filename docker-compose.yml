# lasernav: a simulated robot in one command (see docs/deploy.md).
#
#   docker compose up -d                  router + sim + slam + planner
#   lasernav tui --mode client --connect tcp/localhost:7447     drive it from the host
#   docker compose run --rm tui           ... or the TUI in a container
#   LASERNAV_MAP=maze LASERNAV_START=1.5,1.5,0 docker compose up -d     another bundled map
#   LASERNAV_KINEMATICS=diff docker compose up -d                     a differential base (sim + planner)
#   docker compose --profile lidar up -d --scale sim=0          the real A1M8 instead of the sim
#
# Every service is the same image; the command is the `lasernav` subcommand. Services reach
# the router at tcp/router:7447 through LASERNAV_* variables; the router's port 7447 is
# published so host tools (the TUI, `lasernav status`, the `zenoh` CLI) can join.
# (No top-level `name:`, so the older docker-compose 1.29 of Debian/Ubuntu reads it too.)

x-bus: &bus
  LASERNAV_MODE: client
  LASERNAV_CONNECT: tcp/router:7447
  LASERNAV_NAMESPACE: ${LASERNAV_NAMESPACE:-robot}
  LASERNAV_NO_MULTICAST_SCOUTING: "1"
  LASERNAV_CONNECT_WAIT_S: "0"
  LASERNAV_LOG_LEVEL: ${LASERNAV_LOG_LEVEL:-INFO}

x-service: &service
  image: lasernav:latest
  restart: unless-stopped
  init: true
  depends_on:
    router:
      condition: service_healthy

x-health: &health
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 30s

services:
  router:
    image: lasernav:latest
    build: .
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      LASERNAV_NAMESPACE: ${LASERNAV_NAMESPACE:-robot}
      LASERNAV_NO_MULTICAST_SCOUTING: "1"
      LASERNAV_LOG_LEVEL: ${LASERNAV_LOG_LEVEL:-INFO}
    ports:
      - "${LASERNAV_ROUTER_PORT:-7447}:7447/tcp"
    restart: unless-stopped
    init: true
    healthcheck:
      <<: *health
      interval: 5s  # the others wait for this one to be healthy
      test: ["CMD", "lasernav", "status", "--check", "router", "--mode", "client",
             "--connect", "tcp/127.0.0.1:7447", "--connect-wait-s", "3"]

  sim:
    <<: *service
    command: ["sim"]
    environment:
      <<: *bus
      LASERNAV_MAP: ${LASERNAV_MAP:-generic}
      # start pose X,Y,THETA in the map frame [m, m, rad]; SLAM starts from the same pose so its
      # map, the true map and goals share one frame (generic: 2,2,0; maze and complex: 1.5,1.5,0)
      LASERNAV_START: ${LASERNAV_START:-2.0,2.0,0.0}
      LASERNAV_KINEMATICS: ${LASERNAV_KINEMATICS:-omni}  # omni | diff; the planner gets the same
    volumes:
      - ./maps:/opt/lasernav/maps:ro
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "sim", "--connect-wait-s", "3"]

  slam:
    <<: *service
    command: ["slam"]
    environment:
      <<: *bus
      LASERNAV_INITIAL_POSE: ${LASERNAV_START:-2.0,2.0,0.0}
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "slam", "--connect-wait-s", "3"]

  planner:
    <<: *service
    command: ["planner"]
    environment:
      <<: *bus
      LASERNAV_KINEMATICS: ${LASERNAV_KINEMATICS:-omni}  # must match the sim's (or the real base's)
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "planner", "--connect-wait-s", "3"]

  # `docker compose run --rm tui` (a terminal UI needs a TTY: run, not up).
  tui:
    <<: *service
    profiles: ["tui"]
    restart: "no"
    command: ["tui"]
    stdin_open: true
    tty: true
    environment:
      <<: *bus
      TERM: xterm-256color
      COLORTERM: truecolor

  # The real lidar: `docker compose --profile lidar up -d --scale sim=0`.
  # LASERNAV_LIDAR_DEVICE is the host's serial device (the udev rule in deploy/ makes /dev/rplidar).
  a1m8:
    <<: *service
    profiles: ["lidar"]
    command: ["a1m8", "--port", "/dev/rplidar", "--wait-for-port"]
    environment:
      <<: *bus
    devices:
      - "${LASERNAV_LIDAR_DEVICE:-/dev/rplidar}:/dev/rplidar"
    group_add:
      - dialout
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "a1m8", "--connect-wait-s", "3"]
