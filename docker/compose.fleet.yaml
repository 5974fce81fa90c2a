# Three vehicles, three companion computers, each tracking its own target (issue: several vehicles as PX4):
#
#   docker/wheelhouse.sh && docker compose -f docker/compose.fleet.yaml up -d --wait
#   .venv/bin/python -m skytrack.scripts.fleet --vehicles 3 --altitude 20 --track 60
#
# sitl0..2 are PX4 SITL's instances 0..2 (`skytrack sitl -i N`): system id N+1, the offboard API sending to
# the host's 14540+N (one MAVSDK script flies all of them), QGroundControl on 14550 hearing all three,
# vehicle name vehicle<N+1> on Zenoh, each spawned 5 m further east in a world (and a car) of its own.
# agent0..2 fly them: each picks the car nearest its image centre once its vehicle hovers
# (SKYTRACK_AGENT_AUTO_ACQUIRE), takes OFFBOARD and follows it. Each instance's logs and parameters are in
# /runs/<N> on the `runs` volume. The images are docker/compose.yaml's.
name: skytrack-fleet

x-build: &build
  context: ..
  dockerfile: docker/Dockerfile
  args:
    BASE_IMAGE: ${BASE_IMAGE:-python:3.11-slim-bookworm}

x-sitl: &sitl
  image: skytrack-sitl:${SKYTRACK_TAG:-latest}
  extra_hosts:
    - host.docker.internal:host-gateway
  volumes:
    - runs:/runs
  restart: unless-stopped
  stop_grace_period: 20s

x-sitl-env: &sitl-env
  SKYTRACK_SCENARIO: ${SKYTRACK_SCENARIO:-car-follow}
  SKYTRACK_SPEED: ${SKYTRACK_SPEED:-1}
  SKYTRACK_MAVLINK__TARGET_HOST: host.docker.internal
  SKYTRACK_MAVLINK__GCS_PORT: ${SKYTRACK_MAVLINK__GCS_PORT:-14550}  # QGroundControl hears all three

x-agent: &agent
  image: skytrack-agent:${SKYTRACK_TAG:-latest}
  volumes:
    - runs:/runs
  restart: unless-stopped

x-agent-env: &agent-env
  SKYTRACK_AGENT_TRACKER: ${SKYTRACK_AGENT_TRACKER:-dqn-ground}
  SKYTRACK_AGENT_POLICY: ${SKYTRACK_AGENT_POLICY:-pid}
  SKYTRACK_AGENT_AUTO_ACQUIRE: car

services:
  sitl0:
    <<: *sitl
    build:
      <<: *build
      target: sitl
    environment:
      <<: *sitl-env
      SKYTRACK_INSTANCE: 0
      SKYTRACK_SEED: 0
      SKYTRACK_MAVLINK__API_PORT: ${SKYTRACK_FLEET_API_PORT_0:-14540}  # the host's, where MAVSDK listens
      SKYTRACK_PARAMS_FILE: /runs/0/params.json
    healthcheck: {test: ["CMD", "skytrack", "health", "sitl", "--url", "tcp:127.0.0.1:5760"], interval: 2s, timeout: 6s, start_period: 120s}
  sitl1:
    <<: *sitl
    environment:
      <<: *sitl-env
      SKYTRACK_INSTANCE: 1
      SKYTRACK_SEED: 1
      SKYTRACK_MAVLINK__API_PORT: ${SKYTRACK_FLEET_API_PORT_1:-14541}  # the host's, where MAVSDK listens
      SKYTRACK_PARAMS_FILE: /runs/1/params.json
    healthcheck: {test: ["CMD", "skytrack", "health", "sitl", "--url", "tcp:127.0.0.1:5761"], interval: 2s, timeout: 6s, start_period: 120s}
    depends_on: {sitl0: {condition: service_started}}  # the first builds the image
  sitl2:
    <<: *sitl
    environment:
      <<: *sitl-env
      SKYTRACK_INSTANCE: 2
      SKYTRACK_SEED: 2
      SKYTRACK_MAVLINK__API_PORT: ${SKYTRACK_FLEET_API_PORT_2:-14542}  # the host's, where MAVSDK listens
      SKYTRACK_PARAMS_FILE: /runs/2/params.json
    healthcheck: {test: ["CMD", "skytrack", "health", "sitl", "--url", "tcp:127.0.0.1:5762"], interval: 2s, timeout: 6s, start_period: 120s}
    depends_on: {sitl0: {condition: service_started}}

  agent0:
    <<: *agent
    build:
      <<: *build
      target: agent
    environment:
      <<: *agent-env
      SKYTRACK_AGENT_MAVLINK: udpout:sitl0:14280
      SKYTRACK_ZENOH_CONNECT: tcp/sitl0:7447
      SKYTRACK_AGENT_VEHICLE: vehicle1
      SKYTRACK_AGENT_STATUS_FILE: /runs/0/agent-status.json
    depends_on: {sitl0: {condition: service_healthy}}
  agent1:
    <<: *agent
    environment:
      <<: *agent-env
      SKYTRACK_AGENT_MAVLINK: udpout:sitl1:14281
      SKYTRACK_ZENOH_CONNECT: tcp/sitl1:7447
      SKYTRACK_AGENT_VEHICLE: vehicle2
      SKYTRACK_AGENT_STATUS_FILE: /runs/1/agent-status.json
    depends_on: {sitl1: {condition: service_healthy}, agent0: {condition: service_started}}
  agent2:
    <<: *agent
    environment:
      <<: *agent-env
      SKYTRACK_AGENT_MAVLINK: udpout:sitl2:14282
      SKYTRACK_ZENOH_CONNECT: tcp/sitl2:7447
      SKYTRACK_AGENT_VEHICLE: vehicle3
      SKYTRACK_AGENT_STATUS_FILE: /runs/2/agent-status.json
    depends_on: {sitl2: {condition: service_healthy}, agent0: {condition: service_started}}

volumes:
  runs:
