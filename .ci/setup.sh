#!/usr/bin/env bash
# Installs the system packages tagloop needs, only when missing; idempotent.
# OpenCV 4.6 + contrib (aruco) for the `opencv` feature, clang/libclang for its bindings.
# Deliberately NOT libapriltag-dev: AprilTag 3.4.5 is built from apriltag-sys's bundled source.
set -euo pipefail
pkgs=(libopencv-dev libopencv-contrib-dev clang libclang-dev pkg-config)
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
