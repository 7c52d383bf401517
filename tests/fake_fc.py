"""A fake flight controller for `tagloop live` tests (pymavlink, MAVLink 2, common set).

It replays a tagloop EuRoC sequence's IMU, ground truth and altimeter in real time on
127.0.0.1 as HIGHRES_IMU, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and DISTANCE_SENSOR,
answers TIMESYNC requests, and logs every message tagloop sends as one JSON line on stdout.
Its clock is the host's CLOCK_MONOTONIC plus --offset-ns, so a test can check tagloop's
time alignment exactly. The replay starts when the first message from tagloop arrives.

Faults: --corrupt N sends N HIGHRES_IMU frames with a broken CRC and N frames of a message
id outside the common set; --silent-after S stops all streaming S seconds into the replay.
"""

import argparse
import csv
import json
import os
import sys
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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seq", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--offset-ns", type=int, default=0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--corrupt", type=int, default=0)
    ap.add_argument("--silent-after", type=float, default=None)
    a = ap.parse_args()

    def fc_ns():
        return time.monotonic_ns() + a.offset_ns

    m = os.path.join(a.seq, "mav0")
    imu = rows(os.path.join(m, "imu0", "data.csv"))
    gt = rows(os.path.join(m, "state_groundtruth_estimate0", "data.csv"))
    alt = rows(os.path.join(m, "altimeter0", "data.csv"))
    events = [(r[0], 0, r) for r in imu] + [(r[0], 1, r) for r in gt] + [(r[0], 2, r) for r in alt]
    events.sort(key=lambda e: (e[0], e[1]))
    t_rec0 = events[0][0]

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
            if started is None and t in ("HEARTBEAT", "TIMESYNC"):
                started = time.monotonic()
            if t == "TIMESYNC" and msg.tc1 == 0:
                link.timesync_send(fc_ns(), msg.ts1)
            elif t == "LANDING_TARGET":
                log({"landing_target": msg.to_dict(), "recv_fc_ns": fc_ns()})
            elif t == "COMMAND_LONG":
                log({"command": msg.command, "param1": msg.param1, "param2": msg.param2})
            elif t == "HEARTBEAT":
                log({"heartbeat": msg.type, "sysid": msg.get_srcSystem(), "compid": msg.get_srcComponent()})
        if started is None:
            time.sleep(0.002)
            continue
        elapsed = time.monotonic() - started
        silent = a.silent_after is not None and elapsed > a.silent_after
        while not silent and k < len(events) and (events[k][0] - t_rec0) * 1e-9 <= elapsed:
            _, kind, r = events[k]
            k += 1
            t = fc_ns()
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
