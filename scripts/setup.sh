#!/usr/bin/env bash
# Install everything towerscan needs on a fresh Debian machine with Python 3.11 (run as root, or with
# sudo for apt-get). Safe to run again: what is installed is kept.
#
# Where it installs: into the active virtual environment ($VIRTUAL_ENV) when there is one (CI creates
# its own, see .ci/run); otherwise into .venv/ in the repository, created here (Debian's own Python is
# "externally managed" and refuses pip), with its `towerscan` linked into /usr/local/bin (root) or
# ~/.local/bin, so that `towerscan demo` works straight after. PYTHON=... picks the interpreter that
# creates .venv (default: python3).
set -euo pipefail
cd "$(dirname "$0")/.."

base_python="${PYTHON:-$(command -v python3 || command -v python || true)}"
if [ -z "${VIRTUAL_ENV:-}" ]; then
  if [ -z "$base_python" ] || ! "$base_python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "setup: error: towerscan needs Python 3.11 or newer (set PYTHON=/path/to/python3.11)" >&2
    exit 2
  fi
fi

# Debian packages: libusb (open3d's import), poppler-utils (pdftoppm: the report's page checks), Chromium (the
# review page's browser tests drive it through Playwright, whose own browser download is not used), Node.js and
# npm (the Khronos glTF Validator that checks model.glb; three.js for the review page), python3-venv where this
# Python cannot make a venv.
packages=(libusb-1.0-0 poppler-utils chromium)
command -v npm >/dev/null 2>&1 || packages+=(nodejs npm)
if [ -z "${VIRTUAL_ENV:-}" ] && [ ! -x .venv/bin/python ] && ! "$base_python" -c 'import ensurepip' 2>/dev/null; then
  packages+=(python3-venv)
fi
if command -v apt-get >/dev/null 2>&1; then
  apt_get() { if [ "$(id -u)" = 0 ]; then apt-get "$@"; else sudo apt-get "$@"; fi; }
  apt_get update -qq
  DEBIAN_FRONTEND=noninteractive apt_get install -y -qq --no-install-recommends "${packages[@]}" >/dev/null
else
  echo "setup: no apt-get here: install ${packages[*]} by hand" >&2
fi

if [ -n "${VIRTUAL_ENV:-}" ]; then
  python="$VIRTUAL_ENV/bin/python"
else
  [ -x .venv/bin/python ] || "$base_python" -m venv .venv
  python="$PWD/.venv/bin/python"
fi

# A CPU build of torch first: a plain "torch" from PyPI is a multi-GB CUDA build.
"$python" -m pip install -q "torch==2.13.0"
"$python" -m pip install -q -e ".[test]"

# The Khronos glTF Validator checks the report's GLB (tests/test_report_glb.py looks in tools/).
npm install --silent --no-audit --no-fund --prefix tools gltf-validator@2.0.0-dev.3.10 >/dev/null
# three.js for the review page (`towerscan review`), served from webreview/web/node_modules, pinned there.
npm install --silent --no-audit --no-fund --prefix webreview/web >/dev/null

if [ -z "${VIRTUAL_ENV:-}" ]; then
  bin_dir=/usr/local/bin
  [ -w "$bin_dir" ] || { bin_dir="$HOME/.local/bin"; mkdir -p "$bin_dir"; }
  ln -sf "$PWD/.venv/bin/towerscan" "$bin_dir/towerscan"
  echo "setup: towerscan installed in $PWD/.venv, linked as $bin_dir/towerscan"
  case ":$PATH:" in *":$bin_dir:"*) ;; *) echo "setup: add $bin_dir to PATH to run towerscan" >&2 ;; esac
else
  echo "setup: towerscan installed in $VIRTUAL_ENV"
fi
