#!/usr/bin/env bash
# The C++ deployment check of CI: build deploy/build/hri_rt against the repository's .venv (made by
# scripts/setup.sh), export the default demo's double loop (sensing, libfranka's command path and the
# joint-torque force estimate inside the exported controller), run 0.5 s of the C++ 1 kHz loop and replay it in
# Python (exit status 1 above 1e-9 rad / 1e-6 N·m); then the same with a wrist force sensor instead of the
# estimate (configs/hri_demo_sensing.yaml). Nothing is cached outside the repository.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH="$PWD/.venv/bin:$PATH"
if ! command -v cmake > /dev/null; then
  pip install --quiet "cmake>=3.18"
fi
bash deploy/build.sh
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python -m eval.export --out "$work/export" --verify-steps 50
deploy/build/hri_rt --controller "$work/export/controller.ts" --scenario "$work/export/scenario.ts" \
  --model "$work/export/plant.xml" --seconds 0.5 --out "$work"
python -m eval.export --out "$work/export" --check "$work/trajectory.csv"
python -m eval.export --out "$work/export_sensing" --config configs/hri_demo_sensing.yaml --verify-steps 50
deploy/build/hri_rt --controller "$work/export_sensing/controller.ts" --scenario "$work/export_sensing/scenario.ts" \
  --model "$work/export_sensing/plant.xml" --seconds 0.5 --out "$work/rt_sensing"
python -m eval.export --out "$work/export_sensing" --check "$work/rt_sensing/trajectory.csv"
