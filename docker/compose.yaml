# skytrack in containers:  docker/wheelhouse.sh && docker compose -f docker/compose.yaml up
#
#   sitl    the simulated F450 + PX4-compatible autopilot; camera frames on Zenoh
#   agent   the companion computer: tracks what a ground station selects, flies OFFBOARD
#   viewer  the live camera with the agent's box: http://localhost:8080/
#
# From the host, as with PX4 SITL: an unmodified MAVSDK example listens on udpin://0.0.0.0:14540,
# QGroundControl on 14550 (the SITL sends to both through host-gateway), or connect in with
# udpout://localhost:14580 or tcpout://localhost:5760.  Flight logs (.tlog), parameters, the
# agent's status and recordings land on the `runs` volume.  Every setting of `skytrack sitl`
# is an environment variable SKYTRACK_<FIELD> (nested with __); the agent's are SKYTRACK_AGENT_*.
# Linux, host networking instead of the project network: docker/compose.host.yaml.
name: skytrack

x-build: &build
  context: ..
  dockerfile: docker/Dockerfile
  args:
    BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}

services:
  sitl:
    build:
      <<: *build
      target: sitl
    image: skytrack-sitl:${SKYTRACK_TAG:-latest}
    environment:
      SKYTRACK_SCENARIO: ${SKYTRACK_SCENARIO:-car-follow}
      SKYTRACK_SEED: ${SKYTRACK_SEED:-0}
      SKYTRACK_MAVLINK__TARGET_HOST: ${SKYTRACK_MAVLINK__TARGET_HOST:-host.docker.internal}
      SKYTRACK_MAVLINK__GCS_PORT: ${SKYTRACK_MAVLINK__GCS_PORT:-14550}  # the host's ports the SITL sends to
      SKYTRACK_MAVLINK__API_PORT: ${SKYTRACK_MAVLINK__API_PORT:-14540}
    extra_hosts:
      - host.docker.internal:host-gateway
    ports:
      # host ports: PX4 SITL's by default; SKYTRACK_HOST_* move them (two stacks on one host)
      - "${SKYTRACK_HOST_API_PORT:-14580}:14580/udp"
      - "${SKYTRACK_HOST_GCS_PORT:-18570}:18570/udp"
      - "${SKYTRACK_HOST_TCP_PORT:-5760}:5760/tcp"
      - "${SKYTRACK_HOST_ZENOH_PORT:-7447}:7447/tcp"
    volumes:
      - runs:/runs
    restart: unless-stopped
    stop_grace_period: 20s  # the flight log is flushed on SIGTERM

  agent:
    build:
      <<: *build
      target: agent
    image: skytrack-agent:${SKYTRACK_TAG:-latest}
    environment:
      SKYTRACK_AGENT_MAVLINK: ${SKYTRACK_AGENT_MAVLINK:-udpout:sitl:14280}
      SKYTRACK_ZENOH_CONNECT: ${SKYTRACK_ZENOH_CONNECT:-tcp/sitl:7447}
      SKYTRACK_AGENT_TRACKER: ${SKYTRACK_AGENT_TRACKER:-dqn}
      SKYTRACK_AGENT_POLICY: ${SKYTRACK_AGENT_POLICY:-pid}
      SKYTRACK_AGENT_ALTITUDE: ${SKYTRACK_AGENT_ALTITUDE:-20}
    volumes:
      - runs:/runs
    depends_on:
      sitl:
        condition: service_healthy
    restart: unless-stopped

  viewer:
    image: skytrack-sitl:${SKYTRACK_TAG:-latest}
    entrypoint: ["skytrack", "view"]
    command: ["--port", "8080", "--zenoh-connect", "tcp/sitl:7447"]
    environment:
      - SKYTRACK_VIEWER_RECORD  # e.g. /runs/flight.mp4: the annotated video on the runs volume (unset: no recording)
    ports:
      - "${SKYTRACK_VIEWER_PORT:-8080}:8080/tcp"
    volumes:
      - runs:/runs
    depends_on:
      sitl:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/', timeout=3)"]
      interval: 5s
      timeout: 5s
      start_period: 30s
    restart: unless-stopped

volumes:
  runs:
