#!/usr/bin/env python3
"""Independent check of tagloop's MCAP files with the PyPI `mcap` readers.

    mcap_check.py run FILE.mcap    a run (`sim --mcap`): Foxglove protobuf + JSON topics
    mcap_check.py ros2 FILE.mcap   a ROS 2 bag (`export --ros2`): ros2msg schemas, CDR
    mcap_check.py live FILE.mcap   a live run (`live --mcap`): the run topics a live run has

Decodes every message with the PyPI decoders (protobuf from the schemas' descriptor sets,
CDR from the ros2msg definitions), checks schemas, encodings, per-topic log-time order and
a few values, and prints one JSON line: {"topics": {topic: count}, ...}. Exits 1 with a
message on the first failed check.
"""
import json
import sys
from collections import defaultdict

from mcap.reader import make_reader


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


RUN_TOPICS = {
    "/camera/image": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/camera/calibration": ("foxglove.CameraCalibration", "protobuf", "protobuf"),
    "/camera/detections": ("foxglove.ImageAnnotations", "protobuf", "protobuf"),
    "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
    "/estimate/state": ("tagloop.EstimateState", "jsonschema", "json"),
    "/truth/state": ("tagloop.TruthState", "jsonschema", "json"),
    "/control/command": ("tagloop.ControlCommand", "jsonschema", "json"),
    "/nis": ("tagloop.Nis", "jsonschema", "json"),
}

# A live run (`live --mcap`): no truth, so no /tf, /truth/state or /nis; its output instead.
LIVE_TOPICS = {
    "/camera/image": RUN_TOPICS["/camera/image"],
    "/camera/calibration": RUN_TOPICS["/camera/calibration"],
    "/camera/detections": RUN_TOPICS["/camera/detections"],
    "/estimate/state": RUN_TOPICS["/estimate/state"],
    "/landing_target": ("tagloop.LandingTarget", "jsonschema", "json"),
    "/latency": ("tagloop.LiveLatency", "jsonschema", "json"),
    "/camera/image/detections": ("foxglove.PointCloud", "protobuf", "protobuf"),
}

# Each JSON topic's fields again as named numbers for Rerun: /series/<json topic>, one
# sensor_msgs/JointState per JSON message (name = the fields, position = the values).
SERIES = ("sensor_msgs/msg/JointState", "ros2msg", "cdr")

# Written only by some runs (`sim --mcap-full-every`), checked when present.
OPTIONAL_RUN_TOPICS = {
    "/camera/image_full": ("foxglove.RawImage", "protobuf", "protobuf"),
}

ROS2_TYPES = {
    "/camera/image_raw": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "/camera/camera_info": ("sensor_msgs/msg/CameraInfo",),
    "/imu/data": ("sensor_msgs/msg/Imu",),
    "/altimeter/range": ("sensor_msgs/msg/Range",),
    "/ground_truth/odom": ("nav_msgs/msg/Odometry",),
    "/target/odom": ("nav_msgs/msg/Odometry",),
    "/tf_static": ("tf2_msgs/msg/TFMessage",),
}


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def roi_box(annotations, width, height):
    """The ROI box of a frame's overlay (the blue line loop, pixel edges), clamped to the
    image as the sim clamps its window; None without one."""
    for p in annotations.points:
        c = p.outline_color
        if p.type == 2 and len(p.points) == 4 and (c.r, c.g, c.b) == (0.2, 0.4, 1.0):
            xs = [q.x for q in p.points]
            ys = [q.y for q in p.points]
            x0, y0 = int(min(xs)), int(min(ys))
            x1, y1 = min(int(max(xs)), width), min(int(max(ys)), height)
            return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None
    return None


def check_detector_view(image, full, box):
    """A detector-view frame against the full frame of the same time: the whole frame, or
    the full frame's pixels inside the ROI box and 0 outside. Returns "whole" or "window"."""
    w, h = image.width, image.height
    img, ref = bytes(image.data), bytes(full.data)
    check(len(img) == len(ref) == w * h, "detector view and full frame sizes")
    if img == ref:
        return "whole"
    check(box is not None, f"a detector view at {image.timestamp.seconds} s that is neither the whole frame nor a window")
    x0, y0, x1, y1 = box
    for y in range(h):
        row, want = img[y * w:(y + 1) * w], ref[y * w:(y + 1) * w]
        if y0 <= y < y1:
            check(row[x0:x1] == want[x0:x1], f"window row {y} differs from the full frame")
            check(not any(row[:x0]) and not any(row[x1:]), f"row {y}: pixels outside the window")
        else:
            check(not any(row), f"row {y}: pixels outside the window")
    return "window"


def check_run(path, required, live=False):
    from mcap_protobuf.decoder import DecoderFactory

    counts = defaultdict(int)
    last = {}
    frames = set()
    views = defaultdict(int)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        check("tagloop" in meta, f"no `tagloop` metadata record (have {list(meta)})")
        if live:
            check(meta["tagloop"].get("command") == "live", "metadata: command is not live")
        else:
            check("seed" in meta["tagloop"], "configuration metadata lacks the seed")
        mode = meta["tagloop"].get("mcap_frames")
        check(mode in ("detector", "full"), f"mcap_frames metadata {mode!r}")
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        view = channels["/camera/image"].metadata.get("tagloop.view", "")
        check(view.startswith(mode), f"/camera/image channel metadata {view!r} for mode {mode}")
        props = {}
        series = defaultdict(int)
        json_msgs = defaultdict(list)
        series_msgs = defaultdict(list)
        for schema, channel, message in reader.iter_messages():
            t = channel.topic
            if t.startswith("/series/"):
                parent = t[len("/series"):]
                check(required.get(parent, ("", "", ""))[2] == "json", f"{t}: a series of no JSON topic")
                got = (schema.name, schema.encoding, channel.message_encoding)
                check(got == SERIES, f"{t}: schema {got}, expected {SERIES}")
                series[t] += 1
                series_msgs[parent].append((message.log_time, message.data))
                continue
            known = required.get(t) or OPTIONAL_RUN_TOPICS.get(t)
            check(known is not None or not live, f"{t}: not a topic of a live run")
            if known:
                name, senc, menc = known
                check(schema.name == name, f"{t}: schema {schema.name}, expected {name}")
                check(schema.encoding == senc, f"{t}: schema encoding {schema.encoding}")
                check(channel.message_encoding == menc, f"{t}: message encoding {channel.message_encoding}")
            check(message.log_time >= last.get(t, 0), f"{t}: log time goes back at {message.log_time}")
            last[t] = message.log_time
            counts[t] += 1
            if required.get(t, ("", "", ""))[2] == "json":
                if t not in props:
                    props[t] = set(json.loads(schema.data)["properties"])
                obj = json.loads(message.data)
                check(set(obj) == props[t], f"{t}: fields {sorted(obj)} differ from the schema's")
                json_msgs[t].append((message.log_time, obj))
        # Decode the protobuf topics with the descriptors the file carries; the full frames first (a few), to compare the detector's views at their stamps.
        fulls = {m.log_time: p for _, _, m, p in reader.iter_decoded_messages(topics=["/camera/image_full"])}
        images, boxes, overlay_stamps = {}, {}, set()
        for schema, channel, message, proto in reader.iter_decoded_messages(
            topics=["/camera/image", "/camera/image_full", "/camera/detections", "/tf", "/camera/calibration"]
        ):
            t = channel.topic
            stamp = proto.timestamp.seconds * 1_000_000_000 + proto.timestamp.nanos if t != "/tf" else None
            if t in ("/camera/image", "/camera/image_full"):
                check(proto.encoding == "mono8", f"{t}: image encoding {proto.encoding}")
                check(len(proto.data) == proto.step * proto.height, f"{t}: image data size")
                check(stamp == message.log_time, f"{t}: image timestamp != log time")
                if t == "/camera/image":
                    frames.add(message.log_time)
                    if message.log_time in fulls:
                        images[message.log_time] = proto
            elif t == "/camera/detections" and message.log_time in fulls:
                boxes[message.log_time] = proto
            elif t == "/camera/calibration":
                check(proto.distortion_model == "plumb_bob", "calibration model")
                check(len(proto.K) == 9 and proto.K[0] > 0, "calibration K")
            if t == "/camera/detections":
                check(stamp == message.log_time, "annotation timestamp != log time")
                overlay_stamps.add(message.log_time)
            elif t == "/tf":
                names = {(tf.parent_frame_id, tf.child_frame_id) for tf in proto.transforms}
                check(("world", "quad") in names and ("quad", "camera") in names, f"tf frames {names}")
                for tf in proto.transforms:
                    q = tf.rotation
                    n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) ** 0.5
                    check(abs(n - 1) < 1e-9, f"tf {tf.child_frame_id}: quaternion norm {n}")
    for t in required:
        check(counts.get(t, 0) > 0, f"no message on {t} (topics: {dict(counts)})")
    # The images may be fewer than the frames (an image rate): each has the overlay of its frame.
    check(counts["/camera/image"] <= counts["/camera/detections"], "more images than overlays")
    check(frames <= overlay_stamps, "an image without the overlay of its frame")
    check(counts["/camera/detections"] == counts.get("/camera/image/detections", counts["/camera/detections"]), "two overlay topics differ")
    # Every JSON message again as one JointState of its fields, in order, at its log time.
    from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
    decode = {}
    for t, (_, _, menc) in required.items():
        if menc != "json":
            continue
        got = series_msgs.get(t, [])
        check(len(got) == len(json_msgs[t]), f"/series{t}: {len(got)} messages for {len(json_msgs[t])} on {t}")
        for (ts, data), (tj, obj) in zip(got, json_msgs[t]):
            if t not in decode:
                sch = reader.get_summary().schemas
                sid = next(c.schema_id for c in reader.get_summary().channels.values() if c.topic == f"/series{t}")
                decode[t] = Ros2Decoders().decoder_for("cdr", sch[sid])
            js = decode[t](data)
            check(ts == tj, f"/series{t}: message at {ts} ns against {tj} ns")
            check(list(js.name) == list(obj), f"/series{t}: names {list(js.name)} != fields {list(obj)}")
            for name, x in zip(js.name, js.position):
                want = obj[name]
                want = float("nan") if want is None else float(want)
                check(x == want or (x != x and want != want), f"/series{t} {name} at {ts} ns: {x} != {want}")
    # The detector's view against the full frames (written at the same stamps).
    for t_ns, full in fulls.items():
        check(t_ns in frames, f"full frame at {t_ns} ns without a /camera/image frame")
        if mode == "detector":
            box = roi_box(boxes[t_ns], full.width, full.height) if t_ns in boxes else None
            views[check_detector_view(images[t_ns], full, box)] += 1
    return {
        "topics": dict(counts),
        "series": len(series),
        "frames": len(frames),
        "mode": mode,
        "views_checked": dict(views),
    }


def check_ros2(path, required):
    from mcap_ros2.decoder import DecoderFactory

    counts = defaultdict(int)
    last = {}
    values = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        check(header.profile == "ros2", f"profile {header.profile!r}")
        for schema, channel, message, msg in reader.iter_decoded_messages():
            t = channel.topic
            check(schema.encoding == "ros2msg", f"{t}: schema encoding {schema.encoding}")
            check(channel.message_encoding == "cdr", f"{t}: message encoding {channel.message_encoding}")
            if t in ROS2_TYPES:
                check(schema.name in ROS2_TYPES[t], f"{t}: type {schema.name}")
            check(message.log_time >= last.get(t, 0), f"{t}: log time goes back")
            last[t] = message.log_time
            counts[t] += 1
            if t == "/tf_static":
                kids = {tf.child_frame_id: tf for tf in msg.transforms}
                check("camera_optical_frame" in kids, f"tf_static children {list(kids)}")
                check(kids["camera_optical_frame"].header.frame_id == "base_link", "camera parent")
                continue
            check(stamp_ns(msg.header) == message.log_time, f"{t}: header.stamp != log time")
            if t == "/imu/data" and t not in values:
                check(msg.header.frame_id == "base_link", "imu frame")
                # FLU: a hovering quadrotor's accelerometer reads about +g on z.
                values["imu_accel_z_mps2"] = msg.linear_acceleration.z
                check(8.0 < msg.linear_acceleration.z < 11.5, f"imu a_z {msg.linear_acceleration.z}")
            if t == "/camera/image_raw" and t not in values:
                if schema.name == "sensor_msgs/msg/Image":
                    check(msg.encoding in ("mono8", "rgb8", "bgr8"), f"encoding {msg.encoding}")
                    check(len(msg.data) == msg.step * msg.height, "image data size")
                values["image_frame"] = msg.header.frame_id
            if t == "/camera/camera_info" and t not in values:
                check(msg.distortion_model == "plumb_bob", "camera model")
                check(len(msg.k) == 9 and msg.k[0] > 0 and msg.k[8] == 1.0, "K")
                values["camera_info_k"] = list(msg.k)
            if t == "/ground_truth/odom" and t not in values:
                check(msg.header.frame_id == "map" and msg.child_frame_id == "base_link", "odom frames")
                # ENU: the quadrotor flies above the ground.
                check(msg.pose.pose.position.z > 0.5, f"truth z {msg.pose.pose.position.z}")
                values["truth_z_m"] = msg.pose.pose.position.z
    for t in required:
        check(counts.get(t, 0) > 0, f"no message on {t} (topics: {dict(counts)})")
    return {"topics": dict(counts), "values": values}


def main():
    if len(sys.argv) < 3 or sys.argv[1] not in ("run", "ros2", "live"):
        fail(__doc__)
    kind, path = sys.argv[1], sys.argv[2]
    if kind == "run":
        out = check_run(path, RUN_TOPICS)
    elif kind == "live":
        out = check_run(path, LIVE_TOPICS, live=True)
    else:
        out = check_ros2(path, ROS2_TYPES)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
