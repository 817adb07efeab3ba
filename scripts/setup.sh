#!/usr/bin/env bash
# Create .venv with femtools and its dependencies, after making sure the system libraries the
# wheels load at import time are present:
#   libusb-1.0.so.0  open3d 0.20 links it even in the CPU wheel (import fails without it)
#   libEGL.so.1 + Mesa DRI   pyvista/VTK off-screen rendering of the QA figures
#   libgomp.so.1     OpenMP runtime of open3d / libigl wheels
#   chromium         the browser of the reports' 3-D viewer tests (Playwright drives /usr/bin/chromium;
#                    its own browser download is not used). Optional: without root it is only mentioned,
#                    and those tests skip with the reason.
# As root the missing Debian packages are installed; otherwise we stop and say what to install.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${VENV:-.venv}

need=()
have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
have_lib 'libusb-1.0.so.0' || need+=(libusb-1.0-0)
have_lib 'libEGL.so.1' || need+=(libegl1)
have_lib 'libgomp.so.1' || need+=(libgomp1)
[ -d /usr/lib/x86_64-linux-gnu/dri ] || [ -d /usr/lib/aarch64-linux-gnu/dri ] || need+=(libgl1-mesa-dri)
if [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then need+=(chromium)
  else echo "setup: note: no /usr/bin/chromium (apt-get install chromium); the browser tests will skip" >&2; fi
fi
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing system packages: ${need[*]}"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
  else
    echo "setup: missing system packages: ${need[*]}" >&2
    echo "setup: install them first, e.g.: sudo apt-get install ${need[*]}" >&2
    exit 1
  fi
fi

"$PY" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || {
  echo "setup: femtools needs Python >= 3.11 ($PY is $("$PY" --version 2>&1))" >&2; exit 1; }
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
log=$(mktemp)
if ! { "$VENV/bin/python" -m pip install -q --upgrade pip && "$VENV/bin/python" -m pip install -q -e '.[dev]'; } >"$log" 2>&1; then
  grep -v '^WARNING: Location' "$log" >&2; rm -f "$log"
  echo "setup: pip could not install femtools into $VENV (messages above)" >&2; exit 1
fi
rm -f "$log"
"$VENV/bin/python" -c 'import femtools, open3d, igl, pyvista' || {
  echo "setup: the environment in $VENV does not import; see the messages above" >&2; exit 1; }
# The Khronos glTF validator (npm gltf-validator, pinned in tools/gltf-validator/package.json), which
# tests/test_gltf.py runs on every .glb it writes: only where npm exists, only once (the test skips
# without it); a failed install is reported, not fatal.
if command -v npm >/dev/null && [ ! -f tools/gltf-validator/node_modules/gltf-validator/package.json ]; then
  if npm install --prefix tools/gltf-validator --no-audit --no-fund --loglevel=error >/dev/null 2>&1; then
    echo "setup: installed the glTF validator (tools/gltf-validator)"
  else
    echo "setup: warning: npm could not install gltf-validator; tests/test_gltf.py skips its validation" >&2
  fi
fi
touch "$VENV/.femtools-installed"
echo "setup: ready ($VENV)"
