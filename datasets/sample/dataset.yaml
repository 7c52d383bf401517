# tagloop sequence, EuRoC / ASL layout (see datasets/README.md).
# Timestamps: integer ns. Quaternions: body-to-world, w x y z.
# Pixels: OpenCV convention, (0, 0) = centre of the top-left pixel.
format_version: 1
world_frame: NED
tag_family: tag36h11
tag_id: 0
tag_size_m: 0.4
plate_height_m: 0.3
gravity_mps2: 9.81
comment: 'tagloop record: scenario circle, seed 1, detector apriltag, duration 3.5 s, feedforward true'
