#!/usr/bin/env python3
"""Writes BENCHMARKS.md (stdout) from the JSON that scripts/benchmarks.sh collected in DIR.

  bench_report.py DIR

DIR holds env.json, load_end.json and, per measurement ID, ID.cmd (the command as shown) and
ID.out (its JSON lines). Only the standard library is used.
"""

import json
import os
import statistics
import sys

W = sys.argv[1] if len(sys.argv) > 1 else sys.exit(__doc__)


def lines(i):
    with open(os.path.join(W, f"{i}.out")) as f:
        return [json.loads(x) for x in f if x.strip().startswith("{")]


def one(i):
    return lines(i)[-1]


def wall(i):
    """The process wall time `timed` wrote, s."""
    with open(os.path.join(W, f"{i}.wall")) as fh:
        return float(fh.read())


def cmd(i):
    with open(os.path.join(W, f"{i}.cmd")) as f:
        return f.read().strip().replace(W, "/tmp")


def f(x, nd=1):
    if x is None:
        return "-"
    return f"{x:,.{nd}f}"


env = json.load(open(os.path.join(W, "env.json")))
load_end = json.load(open(os.path.join(W, "load_end.json")))
out = []
p = out.append

p("# Benchmarks")
p("")
p("Every figure below comes from one run of `scripts/benchmarks.sh`, which builds the release")
p("binary, runs each command shown and writes this file; refresh it with that one command.")
p("Times are wall-clock; the peers (pybullet's TinyRenderer, pupil-apriltags) ran in the same")
p("run on the same machine, from PyPI in `.venv-bench`. The docs pages define the metrics;")
p("their values for this build are here. The load average below says whether other work")
p("shared the cores during the run (above about 1 on this 2-core machine, it did, and the")
p("wall-clock figures are slower than on an idle machine).")
p("")
p("| | |")
p("|---|---|")
p(f"| date | {env['date']} |")
p(f"| CPU | {env['cpu']} (`model name` of `/proc/cpuinfo`), {env['cores']} cores |")
p(f"| memory | {env['memory_gib']} GiB |")
p(f"| OS | {env['kernel']} |")
p(f"| toolchain | {env['rustc']}, release profile; {env['python']} for the peers |")
p(f"| tagloop | 0.1.0, commit {env['commit']} |")
p(f"| load average (1, 5, 15 min) | {env['load_start']} at the start, {load_end} at the end |")
p("")

# ---- summary
rt1 = one("render_640_t1")
prr = one("peer_render")
det_files = [d for d in lines("detect_files") if "time_us" in d]
n_img = len(det_files) // 3
tag_ms = statistics.median(d["time_us"] for d in det_files[n_img:]) / 1e3
pdet = one("peer_detect")
lat = [r for r in lines("latency") if r.get("run") == "median"][0]
sims = [one(f"sim_circle_{k}") for k in (1, 2, 3)]
rtf = statistics.median(s["real_time_factor"] for s in sims)

p("## Summary")
p("")
p("| what | tagloop | peer | ratio |")
p("|---|---|---|---|")
p(
    f"| render 640x480, one thread, frames/s | {f(rt1['fps'])} | pybullet TinyRenderer {prr['version']}: "
    f"{f(prr['fps'])} | **{rt1['fps'] / prr['fps']:.1f}x** faster |"
)
p(
    f"| AprilTag detection, 640x480 full frame, one thread, ms (median) | {f(tag_ms, 2)} | "
    f"pupil-apriltags {pdet['version']}: {f(pdet['ms_per_frame']['p50'], 2)} | "
    f"**{pdet['ms_per_frame']['p50'] / tag_ms:.2f}x** |"
)
p(
    f"| detector-to-command latency, 640x480 with ROI at 30 Hz, e2e p50 / p99 us | "
    f"{f(lat['e2e_us']['p50'], 0)} / {f(lat['e2e_us']['p99'], 0)} | | |"
)
p(f"| closed-loop `circle` (30 s, AprilTag on rendered frames), real-time factor | {rtf:.1f}x | | |")
p("")
p("Ratios are the peer's time over tagloop's (above 1: tagloop is faster). Rendering: both")
p("draw a downward view from 3 m of a textured ground filling the frame and the robot with its")
p("tag; tagloop adds exact-area antialiasing of the tag's cells, exposure, read and shot noise")
p("and vignetting (on by default), TinyRenderer shades and rasterises RGBA plus depth. Detection:")
p("both run the AprilTag 3 algorithm with the same settings (tag36h11, `quad_decimate` 2,")
p("`refine_edges`, `decode_sharpening` 0.25, one thread) on the same 20 rendered PNGs, three")
p("passes each; only the detection call is timed. Both wrap the same C algorithm, so a ratio")
p("near 1 is expected; what differs is the build of the C library and the binding.")
p("")

# ---- dynamics
d = one("dynamics")
p("## Truth dynamics")
p("")
p(f"`{cmd('dynamics')}`: RK4 steps of the 12-state rigid body with the mixer, median of")
p(f"{d['repeats']} repetitions of {d['steps']:,} steps.")
p("")
p("| steps/s (median) | ns/step | min / max steps/s |")
p("|---|---|---|")
p(
    f"| {d['steps_per_s_median'] / 1e6:.2f} M | {d['ns_per_step_median']:.0f} | "
    f"{d['steps_per_s_min'] / 1e6:.2f} M / {d['steps_per_s_max'] / 1e6:.2f} M |"
)
p("")

# ---- render
p("## Rendering")
p("")
p("| command | resolution | threads | frames/s | p50 / p99 ms per frame | exposure samples per frame |")
p("|---|---|---|---|---|---|")
for i in ("render_320", "render_640", "render_1280", "render_640_t1", "render_640_moving"):
    r = one(i)
    p(
        f"| `{cmd(i)}` | {r['width']}x{r['height']} | {r['threads']} | {f(r['fps'])} | "
        f"{r['ms_per_frame']['p50']:.2f} / {r['ms_per_frame']['p99']:.2f} | {r['mean_exposure_samples']:.1f} |"
    )
p(
    f"| `{cmd('peer_render')}` (pybullet {prr['version']}, TinyRenderer) | {prr['width']}x{prr['height']} | 1 | "
    f"{f(prr['fps'])} | {prr['ms_per_frame']['p50']:.2f} / {prr['ms_per_frame']['p99']:.2f} | |"
)
p("")
p("`--moving` gives the quadrotor a velocity and body rates, so motion blur integrates several")
p("instants per frame. In a closed-loop run the renderer draws only the detector's search")
p("window while it tracks, a small fraction of these full frames.")
p("")
p("The landing pad seen from 0.1 m above the plate, beside it (the box's side, its contact")
p("shadow and the ground fill the frame), median of 3 runs:")
p("")
p("| command | resolution | threads | frames/s (3 runs) | exposure samples per frame |")
p("|---|---|---|---|---|")
for i in ("render_pad", "render_pad_t1"):
    rs = [one(f"{i}_{k}") for k in (1, 2, 3)]
    fps = sorted(r["fps"] for r in rs)
    p(
        f"| `{cmd(i + '_1')}` | {rs[0]['width']}x{rs[0]['height']} | {rs[0]['threads']} | "
        f"**{f(fps[1])}** ({', '.join(f(x) for x in fps)}) | {rs[0]['mean_exposure_samples']:.1f} |"
    )
p("")

# ---- detect
p("## Detection")
p("")
p("`tagloop bench detect` times the detector on a synthetic sequence (a 60 px tag circling the")
p("image centre, 60 distinct frames); `--roi` searches a window around the constant-velocity")
p("prediction of the last two detections.")
p("")
p("| command | detector | p50 / p99 us | frames/s | detected |")
p("|---|---|---|---|---|")
for i in ("detect_apriltag", "detect_apriltag_roi", "detect_opencv", "detect_opencv_roi"):
    r = one(i)
    p(
        f"| `{cmd(i)}` | {r['detector']}{' ROI' if r['roi'] else ''} | {f(r['us']['p50'], 0)} / "
        f"{f(r['us']['p99'], 0)} | {f(r['fps'])} | {r['detected']} of {r['frames']} |"
    )
p("")
tag_found = sum(1 for d in det_files[n_img:] if d["detections"])
p("The same 20 rendered 640x480 frames (`tagloop render` at 2.3-3.3 m, tag 45-65 px),")
p("full-frame AprilTag, one thread:")
p("")
p("| command | median ms | frames with a detection / timed calls |")
p("|---|---|---|")
p(f"| `{cmd('detect_files')}` (tagloop, `time_us` of the 2nd and 3rd pass) | {tag_ms:.2f} | {tag_found} of {len(det_files) - n_img} |")
p(
    f"| `{cmd('peer_detect')}` (pupil-apriltags {pdet['version']}) | {pdet['ms_per_frame']['p50']:.2f} | "
    f"{pdet['detected']} of {pdet['calls']} |"
)
p("")

# The NASA photos: per-image times of the 10 passes (tagloop's `time_us`, pupil's own timer).
nasa = {}
for n in (1, 2):
    d = [x for x in lines(f"nasa_t{n}") if "time_us" in x]
    nasa[n] = (
        statistics.median(x["time_us"] for x in d) / 1e3,
        sum(len(x["detections"]) for x in d) / max(len(d), 1),
        one(f"peer_nasa_t{n}"),
        wall(f"nasa_t{n}") / max(len(d), 1) * 1e3,
    )
p("The three photos of `tests/data/apriltag-nasa` (799x533, 10-25 tags each in the library's")
p("references at full resolution), the median of")
p("the per-image times over 10 passes:")
p("")
p("| library | 1 thread ms | 2 threads ms | tags per photo |")
p("|---|---|---|---|")
p(
    f"| tagloop (AprilTag 3.4.5), `{cmd('nasa_t1').replace('--threads 1', '--threads N')}` | "
    f"{nasa[1][0]:.2f} | {nasa[2][0]:.2f} | {nasa[1][1]:.1f} |"
)
pn = nasa[1][2]
p(
    f"| pupil-apriltags {pn['version']}, `scripts/bench_peers.py detect-threads N 10 PHOTOS` | "
    f"{pn['ms_per_frame']['p50']:.2f} | {nasa[2][2]['ms_per_frame']['p50']:.2f} | {pn['tags_per_image']:.1f} |"
)
p(
    f"| tagloop, the whole command's wall time per photo (start-up and JPEG decoding included) | "
    f"{nasa[1][3]:.2f} | {nasa[2][3]:.2f} | |"
)
p("")
p("pupil-apriltags bundles an older AprilTag, which finds fewer tags in these photos (each")
p("decoded tag costs time). On a 2-vCPU machine AprilTag's own worker pool costs more than it")
p("saves (one call keeps about one CPU busy with either library), so the shipped")
p("`nthreads = 1` is the faster setting, and `tagloop detect --threads N` given several files")
p("searches N of them at once with one library thread each: the 2-thread column is then the")
p("time of one call while another photo is searched beside it.")
p("")

# ---- latency
def lat_row(i, label):
    r = [x for x in lines(i) if x.get("run") == "median"][0]
    over = r["e2e_us"]["p50"] - r["stages"]["detect_us"]["p50"]
    return (
        f"| `{cmd(i)}` | {label} | {f(r['e2e_us']['p50'], 0)} | {f(r['e2e_us']['p99'], 0)} | "
        f"{f(r['stages']['detect_us']['p50'], 0)} | {f(r['stages']['estimate_us']['p50'], 1)} | "
        f"{f(over, 0)} | {r['dropped']} of {r['frames']} |"
    )


p("## Detector-to-controller latency")
p("")
p("Paced at 30 Hz through the threaded pipeline (detect, EKF, controller on their own threads;")
p("wake-ahead, warming and pinning on), field-by-field median of 3 runs; the first 30 frames")
p("are left out of the percentiles. Overhead = e2e p50 - detect p50. See")
p("[docs/latency.md](docs/latency.md) for how to read it.")
p("")
p("| command | source | e2e p50 us | e2e p99 us | detect p50 us | EKF p50 us | overhead us | dropped |")
p("|---|---|---|---|---|---|---|---|")
p(lat_row("latency", "rendered 640x480, AprilTag, ROI"))
p(lat_row("latency_sample", "`datasets/sample` 320x240, AprilTag, ROI"))
p("")

# ---- closed loop
p("## Closed loop")
p("")
each = ", ".join("%.1f" % s["real_time_factor"] for s in sims)
wall = statistics.median(s["wall_s"] for s in sims)
p(
    f"`{cmd('sim_circle_1')}`, 3 runs: real-time factor median **{rtf:.1f}x** "
    f"({each}), wall {wall:.2f} s for 30 s simulated."
)
p("")
p("Each embedded scenario once, with its own seed (`tagloop sim --scenario NAME --no-video --json`);")
p("tracking = true horizontal distance quadrotor-tag after the settling time, estimate = EKF")
p("relative position error:")
p("")
p("| scenario | tracking RMS / max cm | altitude RMS cm | estimate RMS cm (xy / z) | NEES mean [95 % bounds of one sample] (states) | detection rate | real-time factor |")
p("|---|---|---|---|---|---|---|")
for s in ("circle", "hover", "line", "figure8", "stop-and-go", "altitude-step", "lost", "gust", "gyro-bias"):
    m = one(f"scenario_{s}")
    b = m["nees_bounds"]
    p(
        f"| {s} | {100 * m['tracking_rms_m']:.2f} / {100 * m['tracking_max_m']:.2f} | "
        f"{100 * m['altitude_rms_m']:.2f} | {100 * m['est_pos_rms_m']:.2f} ({100 * m['est_pos_rms_xy_m']:.2f} / "
        f"{100 * m['est_pos_rms_z_m']:.2f}) | {m['nees_mean']:.1f} [{b[0]:.1f}, {b[1]:.1f}] ({m['state_dim']}) | "
        f"{m['detection_rate']:.3f} | {m['real_time_factor']:.1f}x |"
    )
p("")
p("`altitude-step`'s altitude RMS includes its 1.5 m step of the set point. A single run's")
p("NEES is judged against the bounds of one sample; the NEES averaged over many runs is the")
p("sharper test (`--runs N`, [docs/sim.md](docs/sim.md)).")
p("")

# ---- latency budget
p("### Latency budget")
p("")
p(f"`{cmd('latency_budget')}` (4 seeds per point; [docs/latency.md](docs/latency.md)):")
p("")
p("| added ms | total ms | fusion | tracking RMS cm | tracking p95 cm | estimate RMS cm | diverged runs |")
p("|---|---|---|---|---|---|---|")
cm = lambda v: "-" if v is None else f"{100 * v:.2f}"
for r in lines("latency_budget"):
    # A point with a diverged run pools a runaway estimate: its errors say nothing.
    ok = r["diverged"] == 0
    show = lambda v: cm(v) if ok else "(diverged)"
    p(
        f"| {r['latency_ms']:.0f} | {r['total_latency_ms']:.0f} | {r['fusion']} | {show(r['tracking_rms_m'])} | "
        f"{show(r['tracking_p95_m'])} | {show(r['est_pos_rms_m'])} | {r['diverged']} of {r['runs']} |"
    )
p("")
p("`delayed` fuses each frame at its capture time through the filter's history; `at_arrival`")
p("stamps it with its arrival time, as a pipeline that ignores its latency does.")
p("")

# ---- landing
p("### Landing")
p("")
p("| command | landed | touchdown error p50 / p95 / max cm | descent speed at contact p95 m/s | time to land p50 s | runs with a re-initialisation |")
p("|---|---|---|---|---|---|")
for i in ("land", "land_moving"):
    m = one(i)
    p(
        f"| `{cmd(i)}` | {100 * m['landed_rate']:.0f} % | {cm(m['touchdown_error_p50_m'])} / "
        f"{cm(m['touchdown_error_p95_m'])} / {cm(m['touchdown_error_max_m'])} | {m['touchdown_vz_p95_mps']:.3f} | "
        f"{m['time_to_land_p50_s']:.1f} | {m['runs_with_reinit']} |"
    )
p("")

# ---- batches, eval, mcap
mc = one("mc")
ev = one("eval")
mp = one("mcap")
p("## Batches, recordings, MCAP")
p("")
p("| command | figure |")
p("|---|---|")
p(
    f"| `{cmd('mc')}` | {mc['runs']} runs of 30 s in {mc['wall_s']:.1f} s wall: "
    f"{mc['runs_per_s']:.2f} runs/s ({30 * mc['runs_per_s']:.0f}x real time over the batch) |"
)
p(
    f"| `{cmd('eval')}` | {ev['fps']:.0f} frames/s replayed (decode, detection, EKF); detection rate "
    f"{ev['detection_rate']:.3f}, pixel RMS {ev['pixel_rms_px']:.3f} px, position RMSE "
    f"{cm(ev['pos_rmse_m'])} cm (xy {cm(ev['pos_rmse_xy_m'])}, z {cm(ev['pos_rmse_z_m'])}), roll/pitch RMSE "
    f"{ev['att_rmse_rad']:.4f} rad, NEES {ev['nees_mean']:.1f} ({ev['nees_dof']} states, 95 % bounds of one "
    f"sample [{ev['nees_bounds'][0]:.1f}, {ev['nees_bounds'][1]:.1f}]) |"
)
p(
    f"| `{cmd('mcap')}` | `sim --no-video` {mp['plain_median_s']:.2f} s, with `--mcap` "
    f"{mp['mcap_median_s']:.2f} s: ratio **{mp['ratio']:.2f}** (budget {mp['budget_ratio']:.2f}); "
    f"CPU {mp['plain_cpu_median_s']:.2f} / {mp['mcap_cpu_median_s']:.2f} s; file "
    f"{mp['mcap_bytes'] / 1e6:.1f} MB ({mp['frames']} view) |"
)
p("")
# ---- speed targets
p("## Speed targets")
p("")
p("Each command three times in this run (median first, then every run); the target is met")
p("when the median is (frames/s, real-time factor, wall time) or every run is (ratios).")
p("")
p("| what | command | this run | target | met |")
p("|---|---|---|---|---|")
pad = sorted(one(f"render_pad_{k}")["fps"] for k in (1, 2, 3))
p(
    f"| landing pad at 0.4 m, frames/s | `{cmd('render_pad_1')}` | {f(pad[1])} ({', '.join(f(x) for x in pad)}) | "
    f">= 1500 | {'yes' if pad[1] >= 1500 else 'no'} |"
)
for name, i, target in (("land-moving", "sim_land_moving", 60), ("circle", "sim_circle", 100)):
    r = sorted(one(f"{i}_{k}")["real_time_factor"] for k in (1, 2, 3))
    p(
        f"| `{name}` sim, real-time factor | `{cmd(i + '_1')}` | {r[1]:.1f}x ({', '.join('%.1f' % x for x in r)}) | "
        f">= {target}x | {'yes' if r[1] >= target else 'no'} |"
    )
walls = []
for k in (1, 2, 3):
    with open(os.path.join(W, f"mc100_{k}.wall")) as fh:
        walls.append(float(fh.read()))
ws = sorted(walls)
p(
    f"| `mc circle`, 100 runs of 30 s, process wall s | `{cmd('mc100_1')}` | {ws[1]:.1f} ({', '.join('%.1f' % x for x in ws)}) | "
    f"< 30 | {'yes' if ws[1] < 30 else 'no'} |"
)
mr = [one(f"mcap_{k}")["ratio"] for k in (1, 2, 3)]
p(
    f"| `--mcap` over plain, wall ratio | `{cmd('mcap_1')}` | {statistics.median(mr):.2f} ({', '.join('%.2f' % x for x in mr)}) | "
    f"<= 1.20 every run | {'yes' if max(mr) <= 1.2 else 'no'} |"
)
lr = []
for k in (1, 2, 3):
    e = one(f"latency_{k}")["e2e_us"]
    lr.append(e["p99"] / e["p50"])
p(
    f"| latency e2e p99 / p50 | `{cmd('latency_1')}` | {statistics.median(lr):.2f} ({', '.join('%.2f' % x for x in lr)}) | "
    f"<= 1.5 every run | {'yes' if max(lr) <= 1.5 else 'no'} |"
)
p(
    f"| AprilTag on the NASA photos, 2 threads, ms | (the table above) | {nasa[2][0]:.2f} | "
    f"<= pupil-apriltags {nasa[2][2]['ms_per_frame']['p50']:.2f} | "
    f"{'yes' if nasa[2][0] <= nasa[2][2]['ms_per_frame']['p50'] else 'no'} |"
)
p("")
p("The AprilTag row compares one call's time: tagloop's with two photos searched at once (one")
p("library thread each), pupil-apriltags' with the library's two threads on one photo. One")
p(f"thread against one thread, tagloop's call takes {nasa[1][0]:.2f} ms and pupil-apriltags'")
p(f"{nasa[1][2]['ms_per_frame']['p50']:.2f} ms (it decodes fewer tags).")
p("")
p("The landing envelope (800 landings in wind, about 40 minutes) is in")
p("[docs/landing.md](docs/landing.md) with its command.")
p("")
p("Not in this file: the criterion micro-benchmarks in `benches/` (`cargo bench --bench NAME`:")
p("dynamics, render, detect, estimate, pipeline, dataset decode) and the detector accuracy sweep")
p("(`cargo bench --bench detect_accuracy`, [docs/detectors.md](docs/detectors.md)).")

print("\n".join(out))
