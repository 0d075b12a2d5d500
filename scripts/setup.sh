#!/usr/bin/env bash
# Creates .venv (if missing) and installs torch-hri with its dev extra.
# CPU torch is installed first and explicitly: a bare `torch` requirement pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# System libraries for MuJoCo's offscreen renderer (`--render`): MUJOCO_GL=egl needs libEGL (glvnd)
# with Mesa's EGL vendor and DRI drivers (software llvmpipe where there is no GPU), MUJOCO_GL=osmesa
# needs libOSMesa. Installed only as root with apt-get present; a failure here never fails the setup
# (without them --render prints a one-line skip, and the viewer's test is skipped).
# xvfb + xauth: a virtual X display for `demo --viewer` headless (`xvfb-run -a`) and its test under software GL.
render_pkgs=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libosmesa6 xvfb xauth)
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && command -v dpkg-query >/dev/null 2>&1; then
  missing=()
  for p in "${render_pkgs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    if ! (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
          "${missing[@]}") >/dev/null 2>&1; then
      echo "setup.sh: could not apt-get install ${missing[*]} (--render may skip)" >&2
    fi
  fi
fi

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  .venv/bin/python -m pip install -q "torch==2.13.0"
fi
# dev includes the render extra (imageio-ffmpeg: an ffmpeg binary with libx264 for --render's MP4)
.venv/bin/python -m pip install -q -e ".[dev]"
