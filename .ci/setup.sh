#!/usr/bin/env bash
# Installs the system packages tagloop needs, only when missing; idempotent.
# OpenCV 4.6 + contrib (aruco) for the `opencv` feature, clang/libclang for its bindings.
# Deliberately NOT libapriltag-dev: AprilTag 3.4.5 is built from apriltag-sys's bundled source.
set -euo pipefail
pkgs=(libopencv-dev libopencv-contrib-dev clang libclang-dev pkg-config python3-venv)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}" >&2
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

# Independent Python checkers (PyPI) in a venv at .venv, never the system Python: the packages
# listed in .ci/python-requirements.txt. Tests using them skip (with a message) without it.
cd "$(dirname "$0")/.."
if command -v python3 >/dev/null 2>&1; then
  [ -x .venv/bin/python ] || python3 -m venv .venv || echo "setup: cannot create .venv" >&2
  if [ -x .venv/bin/python ]; then
    .venv/bin/python -m pip install -q --disable-pip-version-check -r .ci/python-requirements.txt \
      || echo "setup: pip install failed; the Python cross-checks will be skipped" >&2
  fi
fi
