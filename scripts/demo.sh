#!/usr/bin/env bash
# Sets up the environment and runs the library's main job.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m eval.hri_demo --out runs/demo "$@"
