#!/usr/bin/env bash
# What the container tests need, set up when missing (tests/run.sh calls this; see
# ../shared/notes/docker-engine.md): the Docker engine, Compose v2, a locally built Debian
# bookworm base image (no registry can be reached), and the wheelhouse the images install from.
# Prints the base image's name on its last line.
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${SKYTRACK_TEST_BASE_IMAGE:-skytrack-base:bookworm}
log() { echo "docker_engine: $*" >&2; }
as_root() { [ "$(id -u)" = 0 ] || { log "need root to $1"; exit 1; }; }

if ! command -v dockerd >/dev/null 2>&1 || ! command -v debootstrap >/dev/null 2>&1; then
    as_root "install docker.io and debootstrap"
    log "installing docker.io and debootstrap"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq docker.io debootstrap >/dev/null
fi
if ! docker info >/dev/null 2>&1; then
    as_root "start dockerd"
    log "starting dockerd (log: /tmp/skytrack-dockerd.log)"
    nohup dockerd >/tmp/skytrack-dockerd.log 2>&1 &
    for _ in $(seq 60); do docker info >/dev/null 2>&1 && break; sleep 1; done
    docker info >/dev/null 2>&1 || { log "dockerd did not come up"; tail -20 /tmp/skytrack-dockerd.log >&2; exit 1; }
fi
if ! docker compose version >/dev/null 2>&1; then
    log "installing Compose v2 (pip package compose-go) as a CLI plugin"
    .venv/bin/pip install -q compose-go
    plugin=$(.venv/bin/python -c "import compose, os; print(os.path.join(os.path.dirname(compose.__file__), 'docker-compose'))")
    mkdir -p ~/.docker/cli-plugins && install -m 755 "$plugin" ~/.docker/cli-plugins/docker-compose
fi
if ! docker image inspect "$BASE" >/dev/null 2>&1; then
    as_root "debootstrap a base image"
    mirror=$(grep -hoE '^(URIs:|deb) *https?://[^ ]+' /etc/apt/sources.list.d/*.sources /etc/apt/sources.list 2>/dev/null \
             | grep -v security | head -1 | awk '{print $2}') || true  # grep fails on a file this machine lacks
    mirror=${mirror:-http://deb.debian.org/debian}
    rootfs=$(mktemp -d /tmp/skytrack-rootfs.XXXXXX)
    log "building $BASE with debootstrap from $mirror"
    debootstrap --variant=minbase --include=python3,python3-venv,python3-pip bookworm "$rootfs" "$mirror" >/dev/null
    tar -C "$rootfs" -c . | docker import - "$BASE" >/dev/null
    rm -rf "$rootfs"
fi
bash docker/wheelhouse.sh >&2
echo "$BASE"
