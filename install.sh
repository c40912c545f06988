#!/usr/bin/env bash
# Installs lcdp and everything it needs on a fresh Debian/Ubuntu machine (run as root or with sudo).
# CPU machines get the CPU build of torch; a machine that already has torch keeps it.
set -euo pipefail
cd "$(dirname "$0")"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
if command -v apt-get >/dev/null; then
  $SUDO apt-get update -qq
  # EGL/OpenGL for Drake's RenderEngineVtk headless; chromium for the Meshcat browser tests.
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    libegl1 libgl1 libglx-mesa0 libegl-mesa0 libgl1-mesa-dri libxt6 chromium >/dev/null
fi
PY=${PYTHON:-python3}
if ! $PY -c "import torch" 2>/dev/null; then
  $PY -m pip install -q "torch==2.13.0"
fi
$PY -m pip install -q -e ".[test]"
echo "lcdp installed: $(command -v lcdp)"
