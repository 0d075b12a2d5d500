#!/usr/bin/env bash
# The Table II comparison on every fixed-base arm of a MuJoCo Menagerie checkout, one table:
#   bash scripts/menagerie_arms.sh CHECKOUT OUT [--only NAME[,NAME]] [--duration S] [--timeout-s S] [--set k=v ...]
# CHECKOUT is yours (git clone https://github.com/google-deepmind/mujoco_menagerie); nothing of it ships here.
# Writes OUT/menagerie_arms.json, OUT/menagerie_arms.md and one tracking run per arm under OUT/arms/; a rerun
# into the same OUT keeps the arms whose command is unchanged (--overwrite starts again).
set -euo pipefail
if [ "$#" -lt 2 ]; then
  echo "usage: bash scripts/menagerie_arms.sh CHECKOUT OUT [torch-hri tracking menagerie args ...]" >&2
  exit 2
fi
checkout="$1"
out="$2"
shift 2
repo="$(cd "$(dirname "$0")/.." && pwd)"
python="$repo/.venv/bin/python"
[ -x "$python" ] || python="$(command -v python3)"
# each arm's 1 kHz loop is a chain of small, latency-bound kernels: more threads per run only contend
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
# runs from a checkout without an installed torch_hri too (the arms' processes inherit it)
export PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}"
exec "$python" -m torch_hri.experiments.cli tracking menagerie "$checkout" --out "$out" "$@"
