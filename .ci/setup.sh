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

# Independent checkers from PyPI, in a venv git ignores (.venv at the repository root); the
# tests that use them print a message and skip when it is missing. Add a package to the list.
venv_pkgs=(mcap==1.6.0 mcap-ros2-support==0.6.0 mcap-protobuf-support==0.6.0)
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv" || echo "setup: cannot create $venv; Python cross-checks will be skipped" >&2
fi
if [ -x "$venv/bin/python" ]; then
  missing_py=()
  for p in "${venv_pkgs[@]}"; do
    "$venv/bin/python" -m pip show -q "${p%%==*}" >/dev/null 2>&1 || missing_py+=("$p")
  done
  if [ ${#missing_py[@]} -gt 0 ]; then
    echo "setup: pip installing ${missing_py[*]} into $venv" >&2
    "$venv/bin/python" -m pip install -q "${missing_py[@]}" \
      || echo "setup: pip install failed; Python cross-checks will be skipped" >&2
  fi
fi
