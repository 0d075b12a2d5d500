#!/usr/bin/env bash
# Builds the wheel from this checkout, installs it into a fresh virtual environment outside the
# repository and runs a short `torch-hri demo` from an empty directory: what a new user gets.
# Checks that `torch_hri` is the only top-level import package and that the wheel carries LICENSE.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)
PY=${PYTHON:-python3}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$PY" -m pip wheel -q . --no-deps -w "$work/dist" >/dev/null
whl=$(ls "$work"/dist/torch_hri-*.whl)
"$PY" - "$whl" <<'PYEOF'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
top = sorted({n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))})
assert top == ["torch_hri"], f"wheel top-level entries: {top} (expected only torch_hri)"
lic = [n for n in names if ".dist-info/" in n and n.endswith(("LICENSE", "NOTICE"))]
assert len(lic) == 2, f"wheel .dist-info licence files: {lic} (expected LICENSE and NOTICE)"
for need in ("torch_hri/assets/panda.xml", "torch_hri/configs/hri_demo.yaml"):
    assert need in names, f"wheel lacks {need}"
print(f"wheel ok: top-level {top}, {len(names)} files, {', '.join(lic)}")
PYEOF
"$PY" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
"$work/venv/bin/python" -m pip install -q "torch==2.13.0"
"$work/venv/bin/python" -m pip install -q "$whl"
mkdir "$work/empty"
cd "$work/empty"
"$work/venv/bin/python" - <<'PYEOF'
import importlib.metadata as md
top = sorted(set((md.distribution("torch-hri").read_text("top_level.txt") or "").split()))
files = [str(f) for f in md.distribution("torch-hri").files]
pkgs = sorted({f.split("/")[0] for f in files if not f.split("/")[0].endswith(".dist-info") and not f.startswith("..")})
assert pkgs == ["torch_hri"], f"installed top-level packages: {pkgs}"
print("installed top-level packages:", pkgs)
PYEOF
# --help lists the config keys with their units, read from the sources the wheel ships
"$work/venv/bin/torch-hri" demo --help | grep -q "^  human.noise_std = 0.1  (float, N) " \
  || { echo "torch-hri demo --help from the wheel lists no human.noise_std with its unit" >&2; exit 1; }
# The default demo (the joint-torque estimate, sensing on) short enough for CI: 4 s of model identification,
# 3 episodes of 1 s, 1 s learn, 1 s apply, 2 s of replays (the full run is `torch-hri demo --out DIR`).
"$work/venv/bin/torch-hri" demo --out "$work/empty/run" \
  --set phases.collect=3 --set phases.segment=1 --set phases.learn=1 --set phases.apply=1 --set phases.replay=2 \
  --set identification.duration=4 --set output.progress=false >/dev/null
for f in report.md result.json; do test -s "$work/empty/run/$f" || { echo "demo wrote no $f" >&2; exit 1; }; done
ls "$work/empty/run"/tb/events.* >/dev/null 2>&1 || ls "$work/empty/run"/tb/*/events.* >/dev/null 2>&1 || { echo "demo wrote no TensorBoard events" >&2; exit 1; }
ls "$work/empty/run"/*.png >/dev/null 2>&1 || ls "$work/empty/run"/figures/*.png >/dev/null 2>&1 || { echo "demo wrote no figures" >&2; exit 1; }
echo "wheel smoke ok: torch-hri demo from an empty directory wrote $(ls "$work/empty/run" | tr '\n' ' ')"
