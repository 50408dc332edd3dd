#!/usr/bin/env bash
# Sets up everything vla-sct needs in ./.venv on a fresh Debian machine (run as root or with sudo).
#   scripts/setup.sh        the app and evaluation (embedded benchmark + LIBERO extra)
#   scripts/setup.sh test   also the test tools and Debian's Chromium for browser tests
set -euo pipefail
cd "$(dirname "$0")/.."
mode="${1:-app}"
PY="${PYTHON:-python3}"

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
export PIP_DISABLE_PIP_VERSION_CHECK=1
# torch first and pinned: this version is a CPU build on local disk; an unpinned torch pulls CUDA (GBs).
.venv/bin/pip install -q "torch==2.13.0"
extras="libero"
[ "$mode" = "test" ] && extras="libero,test"
.venv/bin/pip install -q -c scripts/constraints.txt -e ".[${extras}]"

if [ "$mode" = "test" ] && [ ! -x /usr/bin/chromium ]; then
  SUDO=""; [ "$(id -u)" = "0" ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium chromium-driver >/dev/null
fi
echo "vla-sct: environment ready in .venv"
