#!/usr/bin/env bash
# Installs the system libraries vservo needs when they are missing: EGL/Mesa for MuJoCo's offscreen
# CPU rendering (llvmpipe), python3-venv for the project's virtual environment, and poppler-utils'
# pdftoppm, with which the tests print the target PDF (tests/test_target_render.py).
# Usage: scripts/ensure-system-libs.sh [PYTHON]   (the interpreter that makes the venv; python3 if not given)
set -euo pipefail
py=${1:-python3}
missing=()
ldconfig -p | grep -q 'libEGL.so.1' || missing+=(libegl1)
ldconfig -p | grep -q 'libEGL_mesa.so.0' || missing+=(libegl-mesa0)
ldconfig -p | grep -q 'libGL.so.1' || missing+=(libgl1)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || ls /usr/lib/*/dri/*swrast* >/dev/null 2>&1 \
    || missing+=(libgl1-mesa-dri)
"$py" -c 'import venv, ensurepip' 2>/dev/null || missing+=(python3-venv)
command -v pdftoppm >/dev/null || missing+=(poppler-utils)
if [ ${#missing[@]} -gt 0 ]; then
    echo "vservo setup: installing system packages: ${missing[*]}" >&2
    if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi
