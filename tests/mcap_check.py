#!/usr/bin/env python3
"""Independent check of tagloop's MCAP files with the PyPI `mcap` readers.

    mcap_check.py run FILE.mcap    a run (`sim --mcap`): Foxglove protobuf + JSON topics
    mcap_check.py ros2 FILE.mcap   a ROS 2 bag (`export --ros2`): ros2msg schemas, CDR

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


def check_run(path, required):
    from mcap_protobuf.decoder import DecoderFactory

    counts = defaultdict(int)
    last = {}
    frames = set()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        check("tagloop" in meta, f"no `tagloop` metadata record (have {list(meta)})")
        check("seed" in meta["tagloop"], "configuration metadata lacks the seed")
        props = {}
        for schema, channel, message in reader.iter_messages():
            t = channel.topic
            if t in RUN_TOPICS:
                name, senc, menc = RUN_TOPICS[t]
                check(schema.name == name, f"{t}: schema {schema.name}, expected {name}")
                check(schema.encoding == senc, f"{t}: schema encoding {schema.encoding}")
                check(channel.message_encoding == menc, f"{t}: message encoding {channel.message_encoding}")
            check(message.log_time >= last.get(t, 0), f"{t}: log time goes back at {message.log_time}")
            last[t] = message.log_time
            counts[t] += 1
            if RUN_TOPICS.get(t, ("", "", ""))[2] == "json":
                if t not in props:
                    props[t] = set(json.loads(schema.data)["properties"])
                obj = json.loads(message.data)
                check(set(obj) == props[t], f"{t}: fields {sorted(obj)} differ from the schema's")
        # Decode the protobuf topics with the descriptors the file carries.
        for schema, channel, message, proto in reader.iter_decoded_messages(
            topics=["/camera/image", "/camera/detections", "/tf", "/camera/calibration"]
        ):
            t = channel.topic
            stamp = proto.timestamp.seconds * 1_000_000_000 + proto.timestamp.nanos if t != "/tf" else None
            if t == "/camera/image":
                check(proto.encoding == "mono8", f"image encoding {proto.encoding}")
                check(len(proto.data) == proto.step * proto.height, "image data size")
                check(stamp == message.log_time, "image timestamp != log time")
                frames.add(message.log_time)
            elif t == "/camera/calibration":
                check(proto.distortion_model == "plumb_bob", "calibration model")
                check(len(proto.K) == 9 and proto.K[0] > 0, "calibration K")
            elif t == "/camera/detections":
                check(stamp == message.log_time, "annotation timestamp != log time")
            elif t == "/tf":
                names = {(tf.parent_frame_id, tf.child_frame_id) for tf in proto.transforms}
                check(("world", "quad") in names and ("quad", "camera") in names, f"tf frames {names}")
                for tf in proto.transforms:
                    q = tf.rotation
                    n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) ** 0.5
                    check(abs(n - 1) < 1e-9, f"tf {tf.child_frame_id}: quaternion norm {n}")
    for t in required:
        check(counts.get(t, 0) > 0, f"no message on {t} (topics: {dict(counts)})")
    check(counts["/camera/image"] == counts["/camera/detections"], "one overlay per frame")
    return {"topics": dict(counts), "frames": len(frames)}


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
    if len(sys.argv) < 3 or sys.argv[1] not in ("run", "ros2"):
        fail(__doc__)
    kind, path = sys.argv[1], sys.argv[2]
    if kind == "run":
        out = check_run(path, RUN_TOPICS)
    else:
        out = check_ros2(path, ROS2_TYPES)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
