# Linux only: every service on the host's network stack instead of the project network, so the
# SITL's UDP links send straight to 127.0.0.1 (14540, 14550) exactly like PX4 SITL on the host.
#   docker compose -f docker/compose.yaml -f docker/compose.host.yaml up
services:
  sitl:
    network_mode: host
    ports: !reset []
    extra_hosts: !reset []
    environment:
      SKYTRACK_MAVLINK__TARGET_HOST: 127.0.0.1
      SKYTRACK_ZENOH__LISTEN: '["tcp/127.0.0.1:7447"]'
  agent:
    network_mode: host
    environment:
      SKYTRACK_AGENT_MAVLINK: udpin:0.0.0.0:14030
      SKYTRACK_ZENOH_CONNECT: tcp/127.0.0.1:7447
  viewer:
    network_mode: host
    ports: !reset []
    command: ["--port", "8080", "--zenoh-connect", "tcp/127.0.0.1:7447"]
