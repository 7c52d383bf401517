"""A fake flight controller for `tagloop live` tests (pymavlink, MAVLink 2, common set).

It replays a tagloop EuRoC sequence's IMU, ground truth and altimeter in real time on
127.0.0.1 as HIGHRES_IMU, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and DISTANCE_SENSOR,
answers TIMESYNC requests, and logs every message tagloop sends as one JSON line on stdout.
Its clock is the host's CLOCK_MONOTONIC plus --offset-ns, so a test can check tagloop's
time alignment exactly. Each replayed message carries the autopilot-clock time of its
recording instant (as an autopilot stamps a sample when it is taken, not when it is sent).

The replay starts when the first message from tagloop arrives, or, with --start-on-stdin, at
the host time of a line `{"start_host_ns": N}` on stdin: the recording's first frame instant
is then host time N, so that a camera that released that frame at N (tagloop's image
directory source) and the replayed IMU show the same recording instant at the same host time.
In that mode it streams, as an autopilot that sends HIGHRES_IMU on request, only once tagloop
has asked for it (SET_MESSAGE_INTERVAL); events whose instant is past by then go out at once,
with their stamps.

Faults: --corrupt N sends N HIGHRES_IMU frames with a broken CRC and N frames of a message
id outside the common set; --silent-after S stops all streaming S seconds into the replay.
"""

import argparse
import csv
import json
import os
import sys
import threading
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402


def rows(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        r = csv.reader(f)
        next(r)
        return [[float(x) for x in row] for row in r if row]


def first_column(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        r = csv.reader(f)
        next(r)
        return [int(row[0]) for row in r if row]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seq", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--offset-ns", type=int, default=0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--corrupt", type=int, default=0)
    ap.add_argument("--silent-after", type=float, default=None)
    ap.add_argument("--start-on-stdin", action="store_true")
    a = ap.parse_args()

    def fc_ns():
        return time.monotonic_ns() + a.offset_ns

    m = os.path.join(a.seq, "mav0")
    imu = rows(os.path.join(m, "imu0", "data.csv"))
    gt = rows(os.path.join(m, "state_groundtruth_estimate0", "data.csv"))
    alt = rows(os.path.join(m, "altimeter0", "data.csv"))
    events = [(r[0], 0, r) for r in imu] + [(r[0], 1, r) for r in gt] + [(r[0], 2, r) for r in alt]
    events.sort(key=lambda e: (e[0], e[1]))
    frames = first_column(os.path.join(m, "cam0", "data.csv"))
    # The recording instant that the replay's start maps to: the first frame's, else the first event's.
    t_rec0 = min(frames) if frames else events[0][0]

    start_line = {}
    if a.start_on_stdin:

        def read_start():
            for line in sys.stdin:
                try:
                    start_line["host_ns"] = int(json.loads(line)["start_host_ns"])
                    return
                except (ValueError, KeyError):
                    continue

        threading.Thread(target=read_start, daemon=True).start()

    conn = mavutil.mavlink_connection(a.connect, source_system=1, source_component=1, dialect="common")
    link = conn.mav
    out = sys.stdout

    def log(d):
        out.write(json.dumps(d) + "\n")
        out.flush()

    def heartbeat():
        link.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_ACTIVE)

    log({"ready": True})
    started = None
    requested = set()
    next_hb = 0.0
    k = 0
    corrupt_left = a.corrupt
    next_corrupt = 0.5
    t_end = time.monotonic() + a.duration
    while time.monotonic() < t_end:
        now = time.monotonic()
        if now >= next_hb:
            heartbeat()
            next_hb = now + (1.0 if started else 0.05)
        while True:
            msg = conn.recv_match(blocking=False)
            if msg is None:
                break
            t = msg.get_type()
            if started is None and not a.start_on_stdin and t in ("HEARTBEAT", "TIMESYNC"):
                started = time.monotonic_ns()
            if t == "TIMESYNC" and msg.tc1 == 0:
                link.timesync_send(fc_ns(), msg.ts1)
            elif t == "LANDING_TARGET":
                log({"landing_target": msg.to_dict(), "recv_fc_ns": fc_ns()})
            elif t == "COMMAND_LONG":
                requested.add((msg.command, int(msg.param1)))
                log({"command": msg.command, "param1": msg.param1, "param2": msg.param2})
            elif t == "HEARTBEAT":
                log({"heartbeat": msg.type, "sysid": msg.get_srcSystem(), "compid": msg.get_srcComponent()})
        if started is None and "host_ns" in start_line and (511, 105) in requested:
            started = start_line["host_ns"]
        if started is None:
            time.sleep(0.002)
            continue
        elapsed_ns = time.monotonic_ns() - started
        elapsed = elapsed_ns * 1e-9
        silent = a.silent_after is not None and elapsed > a.silent_after
        while not silent and k < len(events) and events[k][0] - t_rec0 <= elapsed_ns:
            t_ev, kind, r = events[k]
            k += 1
            # The recording instant on the autopilot's clock.
            t = int(started + (t_ev - t_rec0)) + a.offset_ns
            if kind == 0:
                link.highres_imu_send(t // 1000, r[4], r[5], r[6], r[1], r[2], r[3], 0, 0, 0, 0, 0, 0, 0, 0x3F)
            elif kind == 1:
                # p_RS_R (NED), q_RS (w, x, y, z): body to NED, as ATTITUDE_QUATERNION's.
                link.attitude_quaternion_send(t // 1_000_000, r[4], r[5], r[6], r[7], 0, 0, 0)
                link.local_position_ned_send(t // 1_000_000, r[1], r[2], r[3], r[8], r[9], r[10])
            else:
                cm = int(round(r[1] * 100))
                link.distance_sensor_send(t // 1_000_000, 20, 4000, cm, mav.MAV_DISTANCE_SENSOR_ULTRASOUND, 0,
                                          mav.MAV_SENSOR_ROTATION_PITCH_270, 255)
        if corrupt_left > 0 and elapsed >= next_corrupt and not silent:
            corrupt_left -= 1
            next_corrupt = elapsed + 0.1
            bad = bytearray(link.highres_imu_encode(fc_ns() // 1000, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(link))
            bad[-1] ^= 0xFF  # the CRC's high byte
            link.seq = (link.seq + 1) % 256  # pack() leaves the sequence to send()
            conn.write(bytes(bad))
            # A MAVLink 2 frame of message id 0xABCDEF (not in the common set), its own sequence.
            payload = b"\x01\x02\x03\x04"
            hdr = bytes([0xFD, len(payload), 0, 0, link.seq, 1, 1, 0xEF, 0xCD, 0xAB])
            link.seq = (link.seq + 1) % 256
            conn.write(hdr + payload + b"\x00\x00")
        time.sleep(0.0005)
    log({"done": True, "sent_events": k})


if __name__ == "__main__":
    main()
