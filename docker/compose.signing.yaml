# MAVLink 2 signing for the compose stack: the SITL and the agent get the same key file as a secret.
#
#   skytrack signing-key mavlink.key
#   SKYTRACK_SIGNING_KEY_FILE=$PWD/mavlink.key \
#     docker compose -f docker/compose.yaml -f docker/compose.signing.yaml up
#
# Clients on the host then sign with the same file: the MAVSDK scripts with --signing-key, pymavlink with
# setup_signing, MAVProxy with `signing setup <hex>`.
services:
  sitl:
    environment:
      SKYTRACK_MAVLINK__SIGNING_KEY: /run/secrets/mavlink_key
    secrets: [mavlink_key]
  agent:
    environment:
      SKYTRACK_AGENT_SIGNING_KEY: /run/secrets/mavlink_key
    secrets: [mavlink_key]

secrets:
  mavlink_key:
    file: ${SKYTRACK_SIGNING_KEY_FILE:?set SKYTRACK_SIGNING_KEY_FILE to the key file (skytrack signing-key FILE)}
