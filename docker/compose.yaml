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
      SKYTRACK_SPEED: ${SKYTRACK_SPEED:-1}  # the real-time factor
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
      SKYTRACK_AGENT_TRACKER: ${SKYTRACK_AGENT_TRACKER:-dqn-ground}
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
    command: ["--host", "0.0.0.0", "--port", "8080", "--zenoh-connect", "tcp/sitl:7447"]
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

  # --- training: `docker compose --profile train up` (a Ray head, a worker, the learner, TensorBoard) ---
  # The Ray ports stay on the project network (nothing is published but TensorBoard), so Ray's token
  # authentication is off inside it; a cluster across machines should keep it on (docs/flight-agent.md).
  ray-head:
    profiles: [train]
    build:
      <<: *build
      target: train
    image: skytrack-train:${SKYTRACK_TAG:-latest}
    command: ["ray", "start", "--head", "--block", "--port=6379", "--num-cpus=${SKYTRACK_RAY_HEAD_CPUS:-1}",
              "--include-dashboard=false", "--disable-usage-stats"]
    environment: &ray-env
      RAY_AUTH_MODE: disabled
    shm_size: 512m  # Ray's object store
    healthcheck:
      test: ["CMD", "ray", "status", "--address=ray-head:6379"]
      interval: 5s
      timeout: 20s
      start_period: 60s
      retries: 12

  ray-worker:
    profiles: [train]
    image: skytrack-train:${SKYTRACK_TAG:-latest}
    command: ["ray", "start", "--address=ray-head:6379", "--block", "--num-cpus=${SKYTRACK_RAY_WORKER_CPUS:-1}",
              "--disable-usage-stats"]
    environment: *ray-env
    shm_size: 512m
    depends_on:
      ray-head:
        condition: service_healthy
    deploy:
      replicas: ${SKYTRACK_RAY_WORKERS:-1}

  trainer:
    profiles: [train]
    image: skytrack-train:${SKYTRACK_TAG:-latest}
    # any `skytrack train` flag goes in SKYTRACK_TRAIN_ARGS, e.g. "--total-timesteps 200000 --tracker cf-dqn"
    # a Ray node of its own (no CPUs for actors) so that the learner, Ray's driver, runs on the cluster
    entrypoint: ["sh", "-c", "ray start --address=ray-head:6379 --num-cpus=0 --disable-usage-stats && exec skytrack train --address ray-head:6379 --run-dir /runs/train --num-envs ${SKYTRACK_TRAIN_ENVS:-2} --no-progress $${SKYTRACK_TRAIN_ARGS}"]
    environment:
      <<: *ray-env
      SKYTRACK_TRAIN_ARGS: ${SKYTRACK_TRAIN_ARGS:-}
    shm_size: 512m
    volumes:
      - runs:/runs
    depends_on:
      ray-worker:
        condition: service_started

  tensorboard:
    profiles: [train]
    image: skytrack-train:${SKYTRACK_TAG:-latest}
    entrypoint: ["tensorboard", "--logdir", "/runs/train/tensorboard", "--host", "0.0.0.0", "--port", "6006"]
    ports:
      - "${SKYTRACK_TENSORBOARD_PORT:-6006}:6006/tcp"
    volumes:
      - runs:/runs

volumes:
  runs:
