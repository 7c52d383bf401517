#!/usr/bin/env bash
# Regenerates the pictures in docs/img/ from the release binary's own output:
#   camera.png    frame 72 (t = 7.2 s) of `tagloop sim --scenario land`'s camera.gif: the
#                 landing pad's big tag tracked, its nested tag outlined
#   descent.png   that run's descent.png (height and tag size against time), downscaled
#   tracking.png  `tagloop sim --scenario circle`'s tracks.png (top view), downscaled
#   latency.png   the histograms of `tagloop bench latency --roi`, downscaled
# Each is kept small (PNG with a reduced palette, well under 150 KB). Needs ImageMagick
# (installed with apt-get when missing).
#
#   scripts/docs-images.sh
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
target=${CARGO_TARGET_DIR:-$root/target}
bin=$target/release/tagloop
work=$(mktemp -d "${TMPDIR:-/tmp}/tagloop-img.XXXXXX")
trap 'rm -rf "$work"' EXIT

# A real ImageMagick (some machines have a `convert` stand-in that is not one).
find_im() {
  for c in magick convert-im6.q16 /usr/bin/convert convert; do
    if "$c" -version 2>/dev/null | grep -q ImageMagick; then
      echo "$c"
      return 0
    fi
  done
  return 1
}
if ! im=$(find_im); then
  echo "docs-images: installing imagemagick" >&2
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends imagemagick
  im=$(find_im)
fi
# Build output only when the build fails.
if ! log=$(cargo build --release --quiet 2>&1); then
  printf '%s\n' "$log" >&2
  exit 1
fi

# The scenarios' own seeds make both runs deterministic: the pictures change only when the
# code does.
"$bin" sim --scenario land --out "$work/land" --force >/dev/null 2>&1
# camera.gif holds every third frame at 10 frames/s.
"$im" "$work/land/camera.gif" -coalesce "$work/frame-%03d.png"
"$im" "$work/frame-072.png" -strip docs/img/camera.png
"$im" "$work/land/descent.png" -resize 800x -strip -colors 64 docs/img/descent.png
"$bin" sim --scenario circle --no-video --out "$work/circle" --force >/dev/null 2>&1
"$im" "$work/circle/tracks.png" -resize 560x -strip -colors 32 docs/img/tracking.png

"$bin" bench latency --roi --frames 330 --out "$work/latency" --force >/dev/null
"$im" "$work/latency/latency_hist.png" -resize 720x -strip -colors 32 docs/img/latency.png

ls -l docs/img/*.png >&2
