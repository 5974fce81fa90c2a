#!/usr/bin/env bash
# Prepare docker/wheels: the project's own wheel and a wheel of every dependency, so the images
# build without any network access (docker/Dockerfile installs with --no-index from this folder).
# Run it with the Python the images use (3.11, Linux x86_64 or aarch64 to match the image).
# torch: pyproject pins torch==2.13.0; where pip's index offers only the CUDA build, give it
# the CPU index first:  PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu docker/wheelhouse.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
mkdir -p docker/wheels
rm -f docker/wheels/skytrack-*.whl          # always rebuild the project's own wheel
# (pip's notes about index folders that lack a package are noise here)
# the project's wheel and its dependencies, the training extra's too (the compose profile `train`)
"$PYTHON" -m pip wheel --quiet --wheel-dir docker/wheels --find-links docker/wheels '.[train]' \
    2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
echo "docker/wheels: $(ls docker/wheels | wc -l) wheels, $(du -sh docker/wheels | cut -f1)"
