#!/usr/bin/env bash
# Regenerates BENCHMARKS.md on this machine: builds the release binary, runs the `tagloop
# bench ...` subcommands and a few closed-loop runs with --json, measures the peers
# (pybullet's TinyRenderer, pupil-apriltags) in the same run from a venv it creates
# (.venv-bench, PyPI), and writes the tables with the command of every figure.
#
#   scripts/benchmarks.sh            # about 10 minutes on 2 cores, once the binary is built
#
# Environment: CARGO_TARGET_DIR (where the release binary is built), TAGLOOP_BENCH_VENV (the
# peers' venv, default .venv-bench), TAGLOOP_BENCH_OUT (default BENCHMARKS.md). Run it on an
# otherwise idle machine: every figure is a wall-clock time.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
target=${CARGO_TARGET_DIR:-$root/target}
bin=$target/release/tagloop
venv=${TAGLOOP_BENCH_VENV:-$root/.venv-bench}
out=${TAGLOOP_BENCH_OUT:-$root/BENCHMARKS.md}
work=$(mktemp -d "${TMPDIR:-/tmp}/tagloop-bench.XXXXXX")
trap 'rm -rf "$work"' EXIT

say() { printf 'benchmarks: %s\n' "$*" >&2; }

say "building the release binary"
# Build output only when the build fails.
if ! log=$(cargo build --release --quiet 2>&1); then
  printf '%s\n' "$log" >&2
  exit 1
fi

if [ ! -x "$venv/bin/python" ]; then
  say "creating $venv (pybullet, pupil-apriltags)"
  python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --disable-pip-version-check -r scripts/bench-requirements.txt

# run ID CMD...: runs `tagloop CMD...`, keeping its stdout (JSON lines) and the command as shown.
run() {
  local id=$1
  shift
  say "$id: tagloop $*"
  printf 'tagloop %s\n' "$*" >"$work/$id.cmd"
  "$bin" "$@" >"$work/$id.out"
}
# timed ID CMD...: `run`, and the process's wall time (start-up included) in ID.wall.
timed() {
  local id=$1 t0 t1
  t0=$(date +%s.%N)
  run "$@"
  t1=$(date +%s.%N)
  awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.3f\n", b - a }' >"$work/$id.wall"
}
# peer ID ARGS...: the peers' script in the venv.
peer() {
  local id=$1
  shift
  say "$id: bench_peers.py $*"
  printf 'scripts/bench_peers.py %s\n' "$*" >"$work/$id.cmd"
  "$venv/bin/python" scripts/bench_peers.py "$@" 2>/dev/null | grep '^{' >"$work/$id.out"
}

{
  echo "{"
  echo "  \"date\": \"$(date -u +%Y-%m-%d)\","
  echo "  \"cpu\": \"$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')\","
  echo "  \"cores\": $(nproc),"
  echo "  \"memory_gib\": $(awk '/MemTotal/ {printf "%.0f", $2 / 1048576}' /proc/meminfo),"
  echo "  \"kernel\": \"$(uname -sr)\","
  echo "  \"rustc\": \"$(rustc --version)\","
  echo "  \"python\": \"$("$venv/bin/python" --version 2>&1)\","
  echo "  \"commit\": \"$(git rev-parse --short=12 HEAD 2>/dev/null || echo unknown)$(git status --porcelain -- src models Cargo.toml Cargo.lock 2>/dev/null | grep -q . && echo +modified)\","
  echo "  \"load_start\": \"$(cut -d' ' -f1-3 /proc/loadavg)\""
  echo "}"
} >"$work/env.json"

# Truth dynamics.
run dynamics bench dynamics --json

# Rendering, and the same view from pybullet's TinyRenderer.
run render_320 bench render --resolution 320x240 --frames 1000 --json
run render_640 bench render --resolution 640x480 --frames 1000 --json
run render_1280 bench render --resolution 1280x960 --frames 200 --json
run render_640_t1 bench render --resolution 640x480 --frames 500 --threads 1 --json
run render_640_moving bench render --resolution 640x480 --frames 500 --moving --json
peer peer_render render 640 480 100
# The landing pad from 0.1 m above the plate, beside it (3 runs each).
for k in 1 2 3; do
  run "render_pad_$k" bench render --scenario land-moving --altitude 0.4 --json
  run "render_pad_t1_$k" bench render --scenario land-moving --altitude 0.4 --threads 1 --json
done

# Detection: the bench's synthetic sequence, then the same rendered PNGs for tagloop and
# pupil-apriltags (20 poses at 2.5-3.5 m, tag 45-65 px).
run detect_apriltag bench detect --detector apriltag --frames 300 --json
run detect_apriltag_roi bench detect --detector apriltag --roi --frames 1000 --json
run detect_opencv bench detect --detector opencv --frames 300 --json
run detect_opencv_roi bench detect --detector opencv --roi --frames 1000 --json
mkdir -p "$work/frames"
for i in $(seq 0 19); do
  read -r n e alt yaw head < <(awk -v i="$i" 'BEGIN {
    printf "%.3f %.3f %.3f %.1f %.1f\n", 0.4 * sin(i), 0.4 * cos(1.3 * i), 2.8 + 0.5 * sin(0.7 * i),
      37 * i % 360, 53 * i % 360 }')
  "$bin" render --quad "$n,$e,$alt" --attitude "0,0,$yaw" --target "0,0,$head" --frame "$i" \
    --out "$work/frames/f$(printf %02d "$i").png" >/dev/null
done
frames=("$work"/frames/*.png)
run detect_files detect --json "${frames[@]}" "${frames[@]}" "${frames[@]}"
printf 'tagloop detect --json FRAMES x 3\n' >"$work/detect_files.cmd"
peer peer_detect detect 3 "${frames[@]}"
printf 'scripts/bench_peers.py detect 3 FRAMES\n' >"$work/peer_detect.cmd"
# The three photos the tests use, 10 passes, one and two threads, both libraries.
nasa=(tests/data/apriltag-nasa/*.jpg)
for n in 1 2; do
  passes=()
  for _ in $(seq 10); do passes+=("${nasa[@]}"); done
  timed "nasa_t$n" detect --json --threads "$n" "${passes[@]}"
  printf 'tagloop detect --json --threads %s tests/data/apriltag-nasa/*.jpg (x10)\n' "$n" >"$work/nasa_t$n.cmd"
  peer "peer_nasa_t$n" detect-threads "$n" 10 "${nasa[@]}"
done

# Detector-to-controller latency through the threaded pipeline.
run latency bench latency --roi --frames 330 --repeat 3 --json --out "$work/latency" --force
run latency_sample bench latency --source datasets/sample --roi --repeat 3 --json --out "$work/latency-sample" --force

# Closed loop: real-time factor (3 runs) and each embedded scenario once.
for k in 1 2 3; do
  run "sim_circle_$k" sim --scenario circle --no-video --json --out "$work/sim-circle" --force
  run "sim_land_moving_$k" sim --scenario land-moving --no-video --json --out "$work/sim-land-moving" --force
done
for s in circle hover line figure8 stop-and-go altitude-step lost gust gyro-bias; do
  run "scenario_$s" sim --scenario "$s" --no-video --json --out "$work/scenario-$s" --force
done
run latency_budget sim --scenario circle --detector truth --latency-sweep 0,50,100,200 --json --out "$work/budget" --force
run land sim --scenario land --runs 10 --no-video --json --out "$work/land" --force
run land_moving sim --scenario land-moving --runs 10 --no-video --json --out "$work/land-moving" --force

# Batches, recorded sequences, MCAP.
run mc mc circle --runs 20 --out "$work/mc" --json
for k in 1 2 3; do
  timed "mc100_$k" mc circle --runs 100 --out "$work/mc100" --force --json
done
run eval eval datasets/sample --json --out "$work/eval" --force
run mcap bench mcap --runs 3 --json
for k in 1 2 3; do
  run "mcap_$k" bench mcap --json
  run "latency_$k" bench latency --roi --json --out "$work/latency-$k" --force
done

echo "\"$(cut -d' ' -f1-3 /proc/loadavg)\"" >"$work/load_end.json"
"$venv/bin/python" scripts/bench_report.py "$work" >"$out.tmp"
mv "$out.tmp" "$out"
say "wrote $out"
