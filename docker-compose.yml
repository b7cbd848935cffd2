# lasernav: a simulated robot in one command (see docs/deploy.md).
#
#   docker compose up -d                  router + sim + safety + slam + planner
#   lasernav tui --mode client --connect tcp/localhost:7447     drive it from the host
#   docker compose run --rm tui           ... or the TUI in a container
#   LASERNAV_MAP=maze LASERNAV_START=1.5,1.5,0 docker compose up -d     another bundled map
#   LASERNAV_KINEMATICS=diff docker compose up -d                     a differential base (sim + planner)
#   docker compose --profile lidar up -d --scale sim=0          the real A1M8 instead of the sim
#   docker compose --profile secure run --rm secure-init        once: credentials + ACL in ./secure
#   LASERNAV_SECURE=/secure docker compose up -d                the same stack, authenticated (docs/security.md)
#   LASERNAV_LOCALIZE=mine docker compose up -d      localize on a map saved with slam/save {"name": "mine"}
#   docker compose --profile explore up -d          + autonomous mapping: press E in the TUI, or
#   docker compose exec explore lasernav explore start --name lab      (docs/explore.md)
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
  # the secure profile: /secure holds `lasernav secure init` output; each service uses its role's config
  LASERNAV_SECURE: ${LASERNAV_SECURE:-}

x-secure-volume: &secure-volume "${LASERNAV_SECURE_DIR:-./secure}:/secure:ro"

x-service: &service
  image: lasernav:latest
  restart: unless-stopped
  init: true
  volumes:
    - *secure-volume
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
      LASERNAV_SECURE: ${LASERNAV_SECURE:-}
    volumes:
      - *secure-volume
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
      # the lidar profile replaces the simulator (`--scale sim=0` is not needed): no sim scans or
      # truth while an a1m8 is alive
      LASERNAV_YIELD_TO: a1m8
      LASERNAV_MAP: ${LASERNAV_MAP:-generic}
      # start pose X,Y,THETA in the map frame [m, m, rad]; SLAM starts from the same pose so its
      # map, the true map and goals share one frame (generic: 2,2,0; maze and complex: 1.5,1.5,0)
      LASERNAV_START: ${LASERNAV_START:-2.0,2.0,0.0}
      LASERNAV_KINEMATICS: ${LASERNAV_KINEMATICS:-omni}  # omni | diff; the planner gets the same
    volumes:
      - ./maps:/opt/lasernav/maps:ro
      - *secure-volume
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "sim", "--connect-wait-s", "3"]

  # the only publisher of cmd_vel: command sources publish cmd_vel/{teleop,planner,explore}
  safety:
    <<: *service
    command: ["safety"]
    environment:
      <<: *bus
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "safety", "--connect-wait-s", "3"]

  slam:
    <<: *service
    command: ["slam"]
    environment:
      <<: *bus
      LASERNAV_INITIAL_POSE: ${LASERNAV_START:-2.0,2.0,0.0}
      # slam/save {"name": "mine"} writes /var/lib/lasernav/maps/mine.*; a restarted container resumes
      # from its autosave; LASERNAV_LOCALIZE=mine: localization only on that saved map (or a .yaml path)
      LASERNAV_MAPS_DIR: /var/lib/lasernav/maps
      LASERNAV_STATE_DIR: /var/lib/lasernav/state
      LASERNAV_LOCALIZE: ${LASERNAV_LOCALIZE:-}
      LASERNAV_LOAD: ${LASERNAV_LOAD:-}
    volumes:
      - slam-data:/var/lib/lasernav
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

  # Autonomous mapping (docs/explore.md): `docker compose --profile explore up -d` adds the frontier
  # explorer, idle until started (TUI key E, `docker compose exec explore lasernav explore start
  # --name lab`, or {ns}/explore/start on the bus); SLAM saves the finished map in its volume
  # (/var/lib/lasernav/maps/lab.*). LASERNAV_EXPLORE_AUTOSTART=1 starts at once, saving as
  # LASERNAV_EXPLORE_NAME; LASERNAV_EXPLORE_RETURN=1 drives back to the start when done. Goals go
  # through the planner, so it works with either base and with the lidar profile.
  explore:
    <<: *service
    profiles: ["explore"]
    command: ["explore"]
    environment:
      <<: *bus
      LASERNAV_AUTOSTART: ${LASERNAV_EXPLORE_AUTOSTART:-}
      LASERNAV_NAME: ${LASERNAV_EXPLORE_NAME:-}
      LASERNAV_RETURN_TO_START: ${LASERNAV_EXPLORE_RETURN:-}
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "explore", "--connect-wait-s", "3"]

  # The real lidar: `docker compose --profile lidar up -d` (the sim then goes quiet, see above).
  # LASERNAV_LIDAR_DEVICE is the host's serial device (the udev rule in deploy/ makes /dev/rplidar).
  # The host's /dev is bind-mounted (not `devices:`, which fails container creation while the lidar
  # is unplugged) and only USB serial devices are allowed (ttyUSB major 188, ttyACM 166), so the
  # driver starts without the lidar and --wait-for-port picks it up when it is plugged in.
  a1m8:
    <<: *service
    profiles: ["lidar"]
    command: ["a1m8", "--port", "${LASERNAV_LIDAR_DEVICE:-/dev/rplidar}", "--wait-for-port"]
    environment:
      <<: *bus
    volumes:
      - /dev:/dev
    device_cgroup_rules:
      - "c 188:* rmw"
      - "c 166:* rmw"
    group_add:
      - dialout
    healthcheck:
      <<: *health
      test: ["CMD", "lasernav", "status", "--check", "a1m8", "--connect-wait-s", "3"]

  # The secure profile: `docker compose --profile secure run --rm secure-init` writes usrpwd
  # credentials per role and the router's ACL to ./secure (LASERNAV_SECURE_DIR); then
  # `LASERNAV_SECURE=/secure docker compose up -d` runs every service with its role's config.
  secure-init:
    image: lasernav:latest
    profiles: ["secure"]
    restart: "no"
    command: ["secure", "init", "/secure", "--connect", "tcp/router:7447", "--host", "router"]
    volumes:
      - "${LASERNAV_SECURE_DIR:-./secure}:/secure"

volumes:
  slam-data:
