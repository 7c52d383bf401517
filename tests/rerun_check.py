#!/usr/bin/env python3
"""Independent check that Rerun reads a run file (`sim --mcap`) the way docs/viewing.md says.

    rerun_check.py FILE.mcap

Loads the file with rerun-sdk's own MCAP loader (`rerun.chunk.McapReader`, the importer of
`rerun FILE.mcap` and `rerun mcap convert`) and checks, against the file as the PyPI `mcap`
readers decode it:

- the overlay: per frame one `Points3D` on `/camera/image/detections` in the `camera` frame,
  with as many points as the rule of docs/viewing.md gives for that frame's
  `foxglove.ImageAnnotations`; projected through the `Pinhole` Rerun made of
  `/camera/calibration`, every annotation vertex has a point on it and every point lies on
  an annotation line or circle;
- the series: per JSON topic (the estimate, truth, command and NIS) one `Scalars` row on
  `/series/<topic>/position` per JSON message, named (`SeriesLines:names`) by the JSON
  fields in order, every value equal to the JSON value;
- the timeline: with `--timeline-type duration` the `message_log_time` timeline is a duration
  that starts at the run's first stamp (the file's first message), which is time zero.

Prints one JSON line with what it checked; exits 1 with a message on the first failed check.
"""
import json
import math
import sys
from collections import defaultdict

import numpy as np
import pyarrow as pa
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rerun.chunk import McapReader

OVERLAY = "/camera/image/detections"
SPACING_PX = 2.0  # OVERLAY_SPACING_PX
SERIES = ("/estimate/state", "/truth/state", "/control/command", "/nis")
# The points are float32 on rays at 1 m: about 1e-7 m of rounding, 1e-4 px at these focal
# lengths; 1e-2 px leaves room and still tells a point on a line from one beside it.
TOL_PX = 1e-2


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


def segments(pa_msg):
    """The segments a foxglove.PointsAnnotation draws (1 points, 2 loop, 3 strip, 4 list)."""
    p = [(q.x, q.y) for q in pa_msg.points]
    t = pa_msg.type
    if t == 2 and len(p) > 1:
        return [(p[i], p[(i + 1) % len(p)]) for i in range(len(p))]
    if t == 3:
        return [(p[i - 1], p[i]) for i in range(1, len(p))]
    if t == 4:
        return [(p[i - 1], p[i]) for i in range(1, len(p), 2)]
    return [(q, q) for q in p]


def expected_count(ann):
    """docs/viewing.md: a segment of length L gets ceil(L / 2 px) + 1 points (at least 2),
    a circle of diameter d max(8, ceil(pi d / 2 px)); texts none."""
    n = 0
    for pa_msg in ann.points:
        for (a, b) in segments(pa_msg):
            n += max(1, math.ceil(math.dist(a, b) / SPACING_PX)) + 1
    for c in ann.circles:
        n += max(8, math.ceil(math.pi * c.diameter / SPACING_PX))
    return n


def overlay_distance(uv, ann):
    """For each pixel of `uv` (n x 2), its distance to the nearest annotation line or circle."""
    a = np.array([s[0] for p in ann.points for s in segments(p)], dtype=float).reshape(-1, 2)
    b = np.array([s[1] for p in ann.points for s in segments(p)], dtype=float).reshape(-1, 2)
    best = np.full(len(uv), np.inf)
    if len(a):
        d = b - a
        l2 = np.maximum((d * d).sum(axis=1), 1e-300)
        f = np.clip(((uv[:, None, :] - a[None]) * d[None]).sum(axis=2) / l2, 0.0, 1.0)
        near = a[None] + f[..., None] * d[None]
        best = np.minimum(best, np.hypot(*(uv[:, None, :] - near).transpose(2, 0, 1)).min(axis=1))
    for c in ann.circles:
        r = np.hypot(uv[:, 0] - c.position.x, uv[:, 1] - c.position.y)
        best = np.minimum(best, np.abs(r - 0.5 * c.diameter))
    return best


def rows(path, timeline_type):
    """{entity: [(log_time, {column: value})]} from Rerun's loader."""
    out = defaultdict(list)
    time_types = {}
    for ch in McapReader(path, timeline_type=timeline_type).stream():
        rb = ch.to_record_batch()
        names = rb.schema.names
        if "message_log_time" not in names:
            continue
        time_types[ch.entity_path] = rb.schema.field("message_log_time").type
        cols = {n: rb.column(n).to_pylist() for n in names if ":" in n}
        times = rb.column("message_log_time").cast(pa.int64()).to_pylist()
        for i, t in enumerate(times):
            out[ch.entity_path].append((t, {n: v[i] for n, v in cols.items() if v[i] is not None}))
    return out, time_types


def main(path):
    # The file as the PyPI readers decode it.
    anns, json_msgs, first = {}, defaultdict(list), None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message in reader.iter_messages():
            first = message.log_time if first is None else min(first, message.log_time)
            if channel.topic in SERIES:
                json_msgs[channel.topic].append((message.log_time, json.loads(message.data)))
        for _, _, message, proto in reader.iter_decoded_messages(topics=["/camera/detections"]):
            anns[message.log_time] = proto

    ent, time_types = rows(path, "duration_ns")

    # Timeline: durations from the run's time zero.
    check(first == 0, f"the run's first stamp is {first} ns, not 0")
    t0 = min(t for r in ent.values() for t, _ in r)
    check(t0 == first, f"Rerun's timeline starts at {t0} ns, the file at {first} ns")
    check(all(pa.types.is_duration(t) for t in time_types.values()), f"timeline types {set(map(str, time_types.values()))}")

    # The pinhole Rerun made of the calibration, and the image's frame.
    pin = [c for _, c in ent["/camera/calibration"] if "Pinhole:image_from_camera" in c]
    check(pin, "no Pinhole on /camera/calibration")
    k = np.asarray(pin[0]["Pinhole:image_from_camera"][0], dtype=float).reshape(3, 3, order="F")
    check(pin[0]["Pinhole:parent_frame"] == ["camera"], f"pinhole parent {pin[0]['Pinhole:parent_frame']}")

    # The overlay (every frame; the images may be fewer).
    clouds = {t: c for t, c in ent[OVERLAY] if "Points3D:positions" in c}
    check(len(clouds) == len(anns) and len(anns) > 0, f"{len(clouds)} overlay frames for {len(anns)} annotated frames")
    total_points = 0
    for t, ann in anns.items():
        check(t in clouds, f"no overlay points at {t} ns")
        c = clouds[t]
        pts = np.asarray(c["Points3D:positions"], dtype=float).reshape(-1, 3)
        n = expected_count(ann)
        check(len(pts) == n, f"{t} ns: {len(pts)} overlay points, the rule gives {n}")
        check(c.get("CoordinateFrame:frame") == ["camera"], f"{t} ns: overlay frame {c.get('CoordinateFrame:frame')}")
        check(len(c.get("Points3D:colors", [])) == n, f"{t} ns: {len(c.get('Points3D:colors', []))} colours for {n} points")
        total_points += n
        if n == 0:
            continue
        uvw = pts @ k.T
        uv = uvw[:, :2] / uvw[:, 2:3]
        worst = float(overlay_distance(uv, ann).max())
        check(worst < TOL_PX, f"{t} ns: a projected overlay point {worst:.4f} px off the annotation")
        for pa_msg in ann.points:
            for q in pa_msg.points:
                d = float(np.min(np.hypot(uv[:, 0] - q.x, uv[:, 1] - q.y)))
                check(d < TOL_PX, f"{t} ns: annotation vertex ({q.x:.2f}, {q.y:.2f}) has no point ({d:.4f} px)")

    # The series: one row of named scalars per JSON message, the names the JSON fields.
    series_rows = {}
    for topic in SERIES:
        msgs = json_msgs[topic]
        check(msgs, f"no JSON messages on {topic}")
        e = f"/series{topic}/position"
        got = sorted((t, c) for t, c in ent.get(e, []) if "Scalars:scalars" in c)
        check(len(got) == len(msgs), f"{e}: {len(got)} rows for {len(msgs)} messages")
        for (t, c), (tj, obj) in zip(got, msgs):
            names, v = c.get("SeriesLines:names"), c["Scalars:scalars"]
            check(t == tj, f"{e}: row at {t} ns against the message at {tj} ns")
            check(names == list(obj), f"{e} at {t} ns: names {names} != fields {list(obj)}")
            check(len(v) == len(obj), f"{e} at {t} ns: {len(v)} values for {len(obj)} fields")
            for name, x in zip(names, v):
                want = obj[name]
                want = float("nan") if want is None else float(want)
                check(x == want or (math.isnan(x) and math.isnan(want)), f"{e} {name} at {t} ns: {x} != {want}")
        series_rows[e] = {"rows": len(got), "fields": len(msgs[0][1])}

    print(json.dumps({
        "overlay_frames": len(clouds),
        "overlay_points": total_points,
        "series": series_rows,
        "timeline_start_ns": t0,
        "timeline_type": str(next(iter(time_types.values()))),
    }))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail(__doc__)
    main(sys.argv[1])
