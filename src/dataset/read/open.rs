//! [`Sequence::open`]: the files read in order, PNGs probed, the IMU rotated into the
//! body frame, and the lookups (interpolated ground truth and target at a time).

use super::*;
use crate::frames;

pub(super) const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
/// The `IEND` chunk every complete PNG ends with: length 0, type, CRC.
pub(super) const PNG_IEND: [u8; 12] = [0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82];

/// Reads a PNG's size from its `IHDR` and checks that it ends with `IEND` (a file cut short
/// by an interrupted write does not). Returns `(width, height)` or the reason it is unusable.
pub fn probe_png(path: &Path) -> Result<(u32, u32), String> {
    // Never open a FIFO or a device (opening a FIFO blocks).
    limits::check_regular(path, limits::MAX_IMAGE_FILE_BYTES, "image").map_err(|e| match e {
        limits::InputError::NotFound { .. } => "missing image".to_string(),
        other => other.to_string(),
    })?;
    crate::limits::check_openable(path).map_err(|e| e.to_string())?;
    let mut f = match fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err("missing image".into()),
        Err(e) => return Err(format!("cannot open: {e}")),
    };
    let len = f.metadata().map_err(|e| format!("cannot stat: {e}"))?.len();
    let mut head = [0u8; 33];
    if len < (head.len() + PNG_IEND.len()) as u64 {
        return Err(format!("truncated PNG ({len} bytes)"));
    }
    f.read_exact(&mut head)
        .map_err(|e| format!("cannot read: {e}"))?;
    if head[..8] != PNG_SIGNATURE {
        return Err("not a PNG file (bad signature)".into());
    }
    if &head[12..16] != b"IHDR" {
        return Err("not a PNG file (no IHDR chunk)".into());
    }
    let w = u32::from_be_bytes([head[16], head[17], head[18], head[19]]);
    let h = u32::from_be_bytes([head[20], head[21], head[22], head[23]]);
    let mut tail = [0u8; 12];
    f.seek(SeekFrom::End(-(PNG_IEND.len() as i64)))
        .and_then(|_| f.read_exact(&mut tail))
        .map_err(|e| format!("cannot read: {e}"))?;
    if tail != PNG_IEND {
        return Err(format!(
            "truncated PNG ({len} bytes, no IEND chunk at the end; interrupted write?)"
        ));
    }
    Ok((w, h))
}

/// The first bytes of an MCAP file.
pub const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
/// The first bytes of an SQLite 3 database (rosbag2's `sqlite3` storage, `.db3`).
pub const SQLITE_MAGIC: &[u8] = b"SQLite format 3\0";
/// The file rosbag2 writes in a bag folder.
pub const ROSBAG2_METADATA: &str = "metadata.yaml";

/// What an input holds, told by its content (not its name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    /// A EuRoC sequence directory (`mav0/`).
    Euroc,
    /// A rosbag2 folder (`metadata.yaml` and its storage files), as `ros2 bag record`
    /// writes it.
    Rosbag2Folder,
    /// A bare MCAP file (`\x89MCAP0\r\n`).
    Mcap,
    /// A bare sqlite3 bag file (`SQLite format 3`).
    Sqlite3,
}

impl InputKind {
    /// A ROS 2 bag of any layout.
    pub fn is_bag(self) -> bool {
        self != Self::Euroc
    }
}

const LOOKED_FOR: &str = "looked for a EuRoC sequence directory (mav0/), a rosbag2 folder \
    (metadata.yaml), an MCAP file (first bytes 89 4D 43 41 50 30 0D 0A) or a sqlite3 bag \
    (first bytes \"SQLite format 3\")";

/// Tells what `path` holds: a directory with `metadata.yaml` is a rosbag2 folder, one with
/// `mav0/` a EuRoC sequence; a regular file is an MCAP or sqlite3 bag by its first bytes.
/// Anything else is one error naming what was looked for and what was found.
pub fn detect_input(path: &Path) -> Result<InputKind, DatasetError> {
    let unrecognized = |found: String| DatasetError::Unrecognized {
        path: path.to_path_buf(),
        reason: format!("{found}; {LOOKED_FOR}"),
    };
    let meta = match fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(DatasetError::Missing {
                path: path.to_path_buf(),
            })
        }
        Err(source) => {
            return Err(DatasetError::Io {
                path: path.to_path_buf(),
                source,
            })
        }
    };
    if meta.is_dir() {
        if path.join(ROSBAG2_METADATA).is_file() {
            return Ok(InputKind::Rosbag2Folder);
        }
        if path.join("mav0").is_dir() {
            return Ok(InputKind::Euroc);
        }
        let mut names: Vec<String> = fs::read_dir(path)
            .map_err(|source| DatasetError::Io {
                path: path.to_path_buf(),
                source,
            })?
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .collect();
        names.sort();
        let n = names.len();
        names.truncate(5);
        let found = if n == 0 {
            "an empty directory".to_string()
        } else {
            format!(
                "a directory with {n} entries ({}{}) but neither mav0/ nor {ROSBAG2_METADATA}",
                names.join(", "),
                if n > names.len() { ", ..." } else { "" }
            )
        };
        return Err(unrecognized(found));
    }
    // Never open a FIFO or a device (opening a FIFO blocks).
    let len = limits::check_regular(path, u64::MAX, "bag")?;
    let mut head = [0u8; 16];
    let mut f = fs::File::open(path).map_err(|source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut got = 0;
    while got < head.len() {
        match f.read(&mut head[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(source) => {
                return Err(DatasetError::Io {
                    path: path.to_path_buf(),
                    source,
                })
            }
        }
    }
    let head = &head[..got];
    if head.starts_with(MCAP_MAGIC) {
        return Ok(InputKind::Mcap);
    }
    if head.starts_with(SQLITE_MAGIC) {
        return Ok(InputKind::Sqlite3);
    }
    let found = if len == 0 {
        "an empty file (0 bytes)".to_string()
    } else {
        let hex: Vec<String> = head.iter().take(8).map(|b| format!("{b:02X}")).collect();
        format!("a {len}-byte file starting with {}", hex.join(" "))
    };
    Err(unrecognized(found))
}

/// Reads an optional CSV: `None` when the file does not exist.
pub(super) fn read_optional(
    root: &Path,
    rel: &str,
    problems: &mut Vec<Problem>,
) -> Option<Vec<u8>> {
    let path = root.join(rel);
    match limits::read_capped(&path, limits::MAX_CSV_FILE_BYTES, "CSV") {
        Ok(b) => Some(b),
        Err(e) if e.is_not_found() => None,
        Err(e) => {
            problems.push(Problem {
                file: rel.to_string(),
                line: None,
                reason: format!("{e}; stream ignored"),
            });
            None
        }
    }
}

pub(super) fn read_required(root: &Path, rel: &str) -> Result<Vec<u8>, DatasetError> {
    Ok(limits::read_capped(
        &root.join(rel),
        limits::MAX_CSV_FILE_BYTES,
        "CSV",
    )?)
}

/// Rotates IMU samples from the sensor frame S into the body frame B with `imu0`'s `T_BS`
/// (`w_B = R_BS w_S`, `a_B = R_BS a_S`), so the rest of tagloop sees body-frame rates and
/// specific force. A translation (lever arm) would add rotational terms to the specific
/// force that the replay does not model, so it is refused.
pub(super) fn imu_to_body(
    sensor: &ImuSensor,
    path: &Path,
    imu: &mut [ImuRecord],
) -> Result<(), DatasetError> {
    let t = &sensor.t_bs;
    let lever_m = [t[0][3], t[1][3], t[2][3]];
    if lever_m.iter().any(|v| v.abs() > 1e-9) {
        return Err(DatasetError::Field {
            path: path.to_path_buf(),
            field: "T_BS".into(),
            reason: format!(
                "translation {lever_m:?} m: an IMU offset from the body origin (lever arm) is \
                 not supported; only a rotation is applied"
            ),
        });
    }
    let r = nalgebra::Matrix3::from_fn(|i, j| t[i][j]);
    if r == nalgebra::Matrix3::identity() {
        return Ok(());
    }
    for s in imu.iter_mut() {
        s.gyro_radps = (r * nalgebra::Vector3::from(s.gyro_radps)).into();
        s.accel_mps2 = (r * nalgebra::Vector3::from(s.accel_mps2)).into();
    }
    Ok(())
}

/// Median interval between consecutive IMU samples ([`crate::stats::Sorted::median`]), ns
/// (`None` with fewer than two).
pub(super) fn median_interval_ns(rows: &[(usize, ImuRecord)]) -> Option<f64> {
    let dts = rows.windows(2).map(|w| (w[1].1.t_ns - w[0].1.t_ns) as f64);
    crate::stats::Sorted::finite(dts).median()
}

pub(super) fn strip_lines<T>(rows: Vec<(usize, T)>) -> Vec<T> {
    rows.into_iter().map(|(_, r)| r).collect()
}

impl Sequence {
    /// Opens a sequence with the default [`ReadOptions`].
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DatasetError> {
        Self::open_with(dir, &ReadOptions::default())
    }

    /// Opens a sequence with explicit read options: fatal errors are `Err`, the rest become
    /// `problems`.
    pub fn open_with(dir: impl AsRef<Path>, opts: &ReadOptions) -> Result<Self, DatasetError> {
        let root = dir.as_ref().to_path_buf();
        crate::limits::check_openable(&root)?;
        if !root.is_dir() {
            return Err(DatasetError::Missing { path: root });
        }
        let cap = opts.max_problems_per_file;
        let mut problems = Vec::new();

        let meta_path = root.join(paths::DATASET_YAML);
        let meta = if meta_path.exists() {
            Some(parse_dataset_meta(&read_text(&meta_path)?, &meta_path)?)
        } else {
            None
        };
        let cam_path = root.join(paths::CAM0_SENSOR);
        let camera = parse_camera_sensor(&read_text(&cam_path)?, &cam_path)?;
        let imu_path = root.join(paths::IMU0_SENSOR);
        let imu_sensor = parse_imu_sensor(&read_text(&imu_path)?, &imu_path)?;

        // Frames: listed, then probed in parallel.
        let cam_bytes = read_required(&root, paths::CAM0_CSV)?;
        let mut sink = ProblemSink::new(paths::CAM0_CSV, cap);
        let listed = parse_cam0_csv(&cam_bytes, &mut sink);
        problems.extend(sink.finish());
        if listed.is_empty() {
            return Err(DatasetError::Empty {
                path: root.join(paths::CAM0_CSV),
                reason: "no frames listed".into(),
            });
        }
        let [rw, rh] = camera.resolution;
        let probed: Vec<Result<Frame, SkippedFrame>> = listed
            .into_par_iter()
            .map(|(line, (t_ns, name))| {
                let file = format!("{}/{name}", paths::CAM0_DATA);
                let skip = |reason: String| SkippedFrame {
                    t_ns,
                    problem: Problem {
                        file: file.clone(),
                        line: None,
                        reason: format!(
                            "{reason} (frame {t_ns} ns, {} line {line}); frame skipped",
                            paths::CAM0_CSV
                        ),
                    },
                };
                if opts.probe_images {
                    match probe_png(&root.join(&file)) {
                        Err(r) => return Err(skip(r)),
                        Ok((w, h)) if (w, h) != (rw, rh) => {
                            return Err(skip(format!(
                                "image is {w}x{h} but {} resolution is {rw}x{rh}",
                                paths::CAM0_SENSOR
                            )))
                        }
                        Ok(_) => {}
                    }
                }
                Ok(Frame { t_ns, file, line })
            })
            .collect();
        let mut frames = Vec::with_capacity(probed.len());
        let mut skipped_frames = Vec::new();
        for p in probed {
            match p {
                Ok(f) => frames.push(f),
                Err(pr) => skipped_frames.push(pr),
            }
        }
        problems.extend(skipped_frames.iter().map(|s| s.problem.clone()));
        if frames.is_empty() {
            let first: Vec<String> = skipped_frames
                .iter()
                .take(3)
                .map(|s| s.problem.to_string())
                .collect();
            return Err(DatasetError::Empty {
                path: root.join(paths::CAM0_CSV),
                reason: format!(
                    "none of the {} listed frames is readable; first: {}",
                    skipped_frames.len(),
                    first.join("; ")
                ),
            });
        }

        // IMU (required).
        let imu_bytes = read_required(&root, paths::IMU0_CSV)?;
        let mut sink = ProblemSink::new(paths::IMU0_CSV, cap);
        let imu_rows = parse_imu_csv(&imu_bytes, &mut sink);
        if imu_rows.is_empty() {
            problems.extend(sink.finish());
            return Err(DatasetError::Empty {
                path: root.join(paths::IMU0_CSV),
                reason: "no IMU samples".into(),
            });
        }
        let mut imu_gaps = Vec::new();
        let abs_gap_ns = (opts.max_imu_gap_s * 1e9).max(0.0);
        let period_ns = median_interval_ns(&imu_rows);
        let rel_gap_ns = period_ns.map_or(f64::INFINITY, |p| opts.imu_gap_periods * p);
        let gap_ns = abs_gap_ns.min(rel_gap_ns);
        let limit = if rel_gap_ns < abs_gap_ns {
            format!(
                "over {} times the median IMU period of {:.4} s",
                opts.imu_gap_periods,
                period_ns.unwrap_or(0.0) * 1e-9
            )
        } else {
            format!("over {} s", opts.max_imu_gap_s)
        };
        for w in imu_rows.windows(2) {
            let (a, b) = (&w[0].1, &w[1].1);
            let dt = b.t_ns - a.t_ns;
            if dt as f64 > gap_ns {
                sink.push(
                    Some(w[1].0),
                    format!(
                        "IMU gap of {:.3} s from {} ns to {} ns ({limit}; the filter coasts)",
                        s_from_ns(dt),
                        a.t_ns,
                        b.t_ns,
                    ),
                );
                imu_gaps.push(ImuGap {
                    start_ns: a.t_ns,
                    end_ns: b.t_ns,
                });
            }
        }
        let mut imu = strip_lines(imu_rows);
        imu_to_body(&imu_sensor, &imu_path, &mut imu)?;
        let (first_imu, last_imu) = (imu[0].t_ns, imu[imu.len() - 1].t_ns);
        let (first_frame, last_frame) = (frames[0].t_ns, frames[frames.len() - 1].t_ns);
        if first_frame < first_imu && (first_imu - first_frame) as f64 > abs_gap_ns {
            sink.push(
                None,
                format!(
                    "no IMU data for the first {:.3} s of frames (IMU starts at {first_imu} ns)",
                    s_from_ns(first_imu - first_frame)
                ),
            );
            imu_gaps.insert(
                0,
                ImuGap {
                    start_ns: first_frame,
                    end_ns: first_imu,
                },
            );
        }
        if last_frame > last_imu && (last_frame - last_imu) as f64 > abs_gap_ns {
            sink.push(
                None,
                format!(
                    "no IMU data for the last {:.3} s of frames (IMU ends at {last_imu} ns)",
                    s_from_ns(last_frame - last_imu)
                ),
            );
            imu_gaps.push(ImuGap {
                start_ns: last_imu,
                end_ns: last_frame,
            });
        }
        problems.extend(sink.finish());

        // Optional streams.
        let altimeter = read_optional(&root, paths::ALTIMETER0_CSV, &mut problems).map(|b| {
            let mut s = ProblemSink::new(paths::ALTIMETER0_CSV, cap);
            let r = strip_lines(parse_altimeter_csv(&b, &mut s));
            problems.extend(s.finish());
            r
        });
        let ground_truth = read_optional(&root, paths::GROUND_TRUTH_CSV, &mut problems).map(|b| {
            let mut s = ProblemSink::new(paths::GROUND_TRUTH_CSV, cap);
            let r = strip_lines(parse_ground_truth_csv(&b, &mut s));
            problems.extend(s.finish());
            r
        });
        let target = read_optional(&root, paths::TARGET0_CSV, &mut problems).map(|b| {
            let mut s = ProblemSink::new(paths::TARGET0_CSV, cap);
            let r = strip_lines(parse_target_csv(&b, &mut s));
            problems.extend(s.finish());
            r
        });
        let tags = read_optional(&root, paths::CAM0_TAGS, &mut problems).map(|b| {
            let mut s = ProblemSink::new(paths::CAM0_TAGS, cap);
            let rows = parse_tags_csv(&b, &mut s);
            // Tags must belong to a listed frame (skipped frames count: their truth is
            // still truth, and eval reports those frames as skipped).
            let mut listed: Vec<u64> = frames.iter().map(|f| f.t_ns).collect();
            listed.extend(skipped_frames.iter().map(|s| s.t_ns));
            listed.sort_unstable();
            let mut out = Vec::with_capacity(rows.len());
            for (line, r) in rows {
                if listed.binary_search(&r.t_ns).is_ok() {
                    out.push(r);
                } else {
                    s.push(
                        Some(line),
                        format!(
                            "no frame at {} ns in {}; row skipped",
                            r.t_ns,
                            paths::CAM0_CSV
                        ),
                    );
                }
            }
            problems.extend(s.finish());
            out
        });

        Ok(Self {
            root,
            meta,
            camera,
            imu_sensor,
            frames,
            skipped_frames,
            imu,
            imu_gaps,
            altimeter,
            ground_truth,
            target,
            tags,
            problems,
            options: opts.clone(),
        })
    }

    /// Listed frames, readable or not.
    pub fn frames_listed(&self) -> usize {
        self.frames.len() + self.skipped_frames.len()
    }

    /// Decodes frame `i` to 8-bit gray (other PNG colour types and depths are converted).
    /// A frame that cannot be decoded is a [`Problem`] naming its file; the caller counts it
    /// as skipped and goes on.
    pub fn decode(&self, i: usize) -> Result<GrayImage, Problem> {
        let Some(frame) = self.frames.get(i) else {
            return Err(Problem {
                file: paths::CAM0_CSV.to_string(),
                line: None,
                reason: format!("no frame {i} (sequence has {})", self.frames.len()),
            });
        };
        let fail = |reason: String| Problem {
            file: frame.file.clone(),
            line: None,
            reason: format!("{reason} (frame {} ns); frame skipped", frame.t_ns),
        };
        let path = self.root.join(&frame.file);
        let bytes =
            limits::read_capped(&path, limits::MAX_IMAGE_FILE_BYTES, "image").map_err(|e| {
                fail(match e {
                    limits::InputError::NotFound { .. } => "missing image".to_string(),
                    other => other.to_string(),
                })
            })?;
        let dec = PngDecoder::new(Cursor::new(&bytes[..]))
            .map_err(|e| fail(format!("cannot decode PNG: {e}")))?;
        let (w, h) = dec.dimensions();
        let [rw, rh] = self.camera.resolution;
        if (w, h) != (rw, rh) {
            return Err(fail(format!(
                "image is {w}x{h} but {} resolution is {rw}x{rh}",
                paths::CAM0_SENSOR
            )));
        }
        let img = if dec.color_type() == ColorType::L8 {
            let mut buf = vec![0u8; w as usize * h as usize];
            dec.read_image(&mut buf)
                .map_err(|e| fail(format!("cannot decode PNG: {e}")))?;
            GrayImage::from_raw(w, h, buf)
        } else {
            DynamicImage::from_decoder(dec)
                .map(|d| Some(d.into_luma8()))
                .map_err(|e| fail(format!("cannot decode PNG: {e}")))?
        };
        img.ok_or_else(|| fail("decoded buffer has the wrong size".into()))
    }

    /// The tag truth rows of the frame at `t_ns` (empty without `tags.csv`).
    pub fn tags_at(&self, t_ns: u64) -> &[TagTruthRecord] {
        let Some(tags) = &self.tags else {
            return &[];
        };
        let a = tags.partition_point(|r| r.t_ns < t_ns);
        let b = tags.partition_point(|r| r.t_ns <= t_ns);
        &tags[a..b]
    }

    /// Ground truth at `t_ns`: exact sample, or linear (position, velocity, biases) and slerp
    /// (attitude) interpolation between the neighbouring samples when they are at most
    /// [`ReadOptions::max_interp_span_s`] apart; `None` outside the data or across a gap.
    pub fn ground_truth_at(&self, t_ns: u64) -> Option<GroundTruthRecord> {
        let gt = self.ground_truth.as_ref()?;
        let (a, b, s) = bracket(gt, t_ns, |r| r.t_ns, self.options.max_interp_span_s)?;
        let lerp3 = |x: [f64; 3], y: [f64; 3]| [0, 1, 2].map(|k| x[k] + s * (y[k] - x[k]));
        let qa = frames::quat_from_wxyz(a.q_wxyz);
        let qb = frames::quat_from_wxyz(b.q_wxyz);
        let q = qa
            .try_slerp(&qb, s, 1e-9)
            .unwrap_or(if s < 0.5 { qa } else { qb });
        Some(GroundTruthRecord {
            t_ns,
            position_m: lerp3(a.position_m, b.position_m),
            q_wxyz: [q.w, q.i, q.j, q.k],
            velocity_mps: lerp3(a.velocity_mps, b.velocity_mps),
            gyro_bias_radps: lerp3(a.gyro_bias_radps, b.gyro_bias_radps),
            accel_bias_mps2: lerp3(a.accel_bias_mps2, b.accel_bias_mps2),
        })
    }

    /// Target state at `t_ns`, interpolated like [`Sequence::ground_truth_at`] (the heading
    /// along the shorter arc).
    pub fn target_at(&self, t_ns: u64) -> Option<TargetRecord> {
        let tg = self.target.as_ref()?;
        let (a, b, s) = bracket(tg, t_ns, |r| r.t_ns, self.options.max_interp_span_s)?;
        let lerp = |x: f64, y: f64| x + s * (y - x);
        Some(TargetRecord {
            t_ns,
            position_ned_m: [0, 1, 2].map(|k| lerp(a.position_ned_m[k], b.position_ned_m[k])),
            psi_rad: wrap_angle(a.psi_rad + s * wrap_angle(b.psi_rad - a.psi_rad)),
            speed_mps: lerp(a.speed_mps, b.speed_mps),
            u1_mps2: lerp(a.u1_mps2, b.u1_mps2),
            u2_radps: lerp(a.u2_radps, b.u2_radps),
        })
    }
}

/// The samples around `t` and the interpolation fraction; an exact hit gives `(r, r, 0)`.
pub(super) fn bracket<T>(
    v: &[T],
    t: u64,
    ts: impl Fn(&T) -> u64,
    max_span_s: f64,
) -> Option<(&T, &T, f64)> {
    let i = v.partition_point(|r| ts(r) < t);
    if let Some(r) = v.get(i) {
        if ts(r) == t {
            return Some((r, r, 0.0));
        }
    }
    if i == 0 || i >= v.len() {
        return None;
    }
    let (a, b) = (&v[i - 1], &v[i]);
    let span = ts(b) - ts(a);
    if s_from_ns(span) > max_span_s {
        return None;
    }
    Some((a, b, (t - ts(a)) as f64 / span as f64))
}
