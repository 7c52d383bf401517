#!/usr/bin/env python3
"""Peer measurements for BENCHMARKS.md, run inside the venv that scripts/benchmarks.sh makes.

  bench_peers.py render WIDTH HEIGHT FRAMES   pybullet's TinyRenderer: a downward camera 3 m
                                              above a ground plane and a 0.6 m box carrying a
                                              tag texture, one thread (DIRECT mode)
  bench_peers.py detect REPEATS IMAGE...      pupil-apriltags on the same PNG files that
                                              `tagloop detect` times, with tagloop's shipped
                                              AprilTag settings
  bench_peers.py detect-threads N REPEATS IMAGE...
                                              the same with the library's `nthreads` = N

Each prints one JSON object: per-frame times in milliseconds (p50, p99) and frames per second.
Only the library call is timed (not image decoding or Python set-up).
"""

import json
import math
import sys
import time

import numpy as np


def percentiles(ms):
    ms = sorted(ms)
    at = lambda q: ms[min(len(ms) - 1, round((len(ms) - 1) * q))]
    return {"p50": at(0.5), "p99": at(0.99)}


def tag_texture(path, cells=10, px_per_cell=32, seed=1):
    """A tag36h11-like texture: white ring, black border, 6 x 6 random data cells (PNG)."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    grid = np.ones((cells, cells), dtype=np.uint8)  # 1 = white
    grid[1:-1, 1:-1] = 0
    grid[2:-2, 2:-2] = rng.integers(0, 2, size=(cells - 4, cells - 4))
    img = np.kron(grid, np.ones((px_per_cell, px_per_cell), dtype=np.uint8)) * 230 + 15
    Image.fromarray(img, mode="L").convert("RGB").save(path)


def render(width, height, frames):
    import os
    import tempfile

    import pybullet as p
    import pybullet_data

    p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath())
    p.loadURDF("plane.urdf")
    box = p.createMultiBody(
        baseMass=0,
        baseVisualShapeIndex=p.createVisualShape(p.GEOM_BOX, halfExtents=[0.3, 0.3, 0.15]),
        basePosition=[0, 0, 0.15],
    )
    with tempfile.TemporaryDirectory() as d:
        tex = os.path.join(d, "tag.png")
        tag_texture(tex)
        p.changeVisualShape(box, -1, textureUniqueId=p.loadTexture(tex))
    # The embedded camera: 80 deg horizontal field of view; pybullet takes the vertical one.
    f_px = (width / 2) / math.tan(math.radians(40))
    fov_v = math.degrees(2 * math.atan((height / 2) / f_px))
    proj = p.computeProjectionMatrixFOV(fov=fov_v, aspect=width / height, nearVal=0.1, farVal=50)
    warmup = max(1, frames // 10)
    ms = []
    for i in range(warmup + frames):
        t = 0.01 * i  # a slow 0.5 m circle, as `tagloop bench render` flies
        eye = [0.5 * math.cos(0.5 * t), 0.5 * math.sin(0.5 * t), 3.0]
        view = p.computeViewMatrix(eye, [eye[0], eye[1], 0.0], [math.cos(0.2 * t), math.sin(0.2 * t), 0])
        t0 = time.perf_counter()
        p.getCameraImage(
            width,
            height,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
        )
        dt = (time.perf_counter() - t0) * 1e3
        if i >= warmup:
            ms.append(dt)
    p.disconnect()
    return {
        "peer": "pybullet TinyRenderer",
        "version": __import__("importlib.metadata").metadata.version("pybullet"),
        "width": width,
        "height": height,
        "frames": frames,
        "threads": 1,
        "fps": len(ms) / (sum(ms) / 1e3),
        "ms_per_frame": percentiles(ms),
    }


def detect(repeats, paths, nthreads=1):
    import pupil_apriltags
    from PIL import Image

    det = pupil_apriltags.Detector(
        families="tag36h11",
        nthreads=nthreads,
        quad_decimate=2.0,
        quad_sigma=0.0,
        refine_edges=1,
        decode_sharpening=0.25,
    )
    images = [np.ascontiguousarray(np.asarray(Image.open(q).convert("L"))) for q in paths]
    det.detect(images[0])  # untimed warm-up
    ms, found, tags_found = [], 0, 0
    for _ in range(repeats):
        for img in images:
            t0 = time.perf_counter()
            tags = det.detect(img)
            ms.append((time.perf_counter() - t0) * 1e3)
            found += bool(tags)
            tags_found += len(tags)
    return {
        "peer": "pupil-apriltags",
        "version": __import__("importlib.metadata").metadata.version("pupil-apriltags"),
        "images": len(images),
        "calls": len(ms),
        "detected": found,
        "tags_per_image": tags_found / max(len(ms), 1),
        "nthreads": nthreads,
        "fps": len(ms) / (sum(ms) / 1e3),
        "ms_per_frame": percentiles(ms),
    }


def main():
    if len(sys.argv) >= 5 and sys.argv[1] == "render":
        out = render(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]))
    elif len(sys.argv) >= 4 and sys.argv[1] == "detect":
        out = detect(int(sys.argv[2]), sys.argv[3:])
    elif len(sys.argv) >= 5 and sys.argv[1] == "detect-threads":
        out = detect(int(sys.argv[3]), sys.argv[4:], nthreads=int(sys.argv[2]))
    else:
        sys.exit(__doc__)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
