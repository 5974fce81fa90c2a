#!/usr/bin/env bash
# Install what the tests need and run them: the README's test command, and what CI runs.
# System packages (Debian's chromium for the viewer test) are installed when missing and we are root.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v chromium >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
python3 -m venv .venv
.venv/bin/pip install -q -e '.[dev]'
# lint and format first: a style slip fails in seconds, not after the whole run
.venv/bin/ruff check .
.venv/bin/ruff format --check .
# MAVProxy, the ground station the tests drive, lives in a venv of its own: it
# requires opencv-python, which would shadow our opencv-contrib-python-headless.
python3 -m venv .venv-mavproxy
.venv-mavproxy/bin/pip install -q MAVProxy
export MAVPROXY="$PWD/.venv-mavproxy/bin/mavproxy.py"
# The container stage (tests/test_compose.py): Docker engine, Compose, a local base image, the wheelhouse.
# If this cannot be set up here, that test fails and says why.
if base=$(bash tests/docker_engine.sh | tail -1); then
    export SKYTRACK_TEST_BASE_IMAGE="$base"
fi
# every tier but slow (training, long evaluations): `bash tests/run.sh -m slow` runs those
if [ $# -eq 0 ]; then set -- -m "not slow"; fi
exec .venv/bin/pytest "$@"
