//! [`Sequence::open`]: reads and validates a sequence without decoding its images.
//!
//! Fatal (an `Err`): the root or a required file missing (`cam0/data.csv`, `cam0/sensor.yaml`,
//! `imu0/data.csv`, `imu0/sensor.yaml`), a `sensor.yaml` / `dataset.yaml` syntax error or
//! missing / invalid field (named), no readable frame, no IMU sample.
//!
//! Non-fatal ([`Problem`] records, the affected row or frame skipped, everything else kept):
//! malformed CSV rows (file and line), header spelling that does not match, duplicate or
//! non-monotonic timestamps, missing / truncated / wrong-size PNGs, tag rows without a frame,
//! IMU gaps over [`ReadOptions::max_imu_gap_s`]. Images are only probed here (PNG header and
//! trailing `IEND` chunk); [`Sequence::decode`] decodes one frame on demand.
//!
//! Nothing here panics on bad input: every index is checked, every number parsed with its
//! error handled (the proptest fuzz tests in `tests/dataset_fuzz.rs` hold it to that).

use super::format::{
    header_names, headers, paths, s_from_ns, AltimeterRecord, CameraSensor, DatasetMeta,
    GroundTruthRecord, ImuRecord, ImuSensor, TagTruthRecord, TargetRecord, FORMAT_VERSION,
};
use super::yaml::{self, Entry, Yaml};
use super::DatasetError;
use crate::frames::wrap_angle;
use crate::limits;
use image::codecs::png::PngDecoder;
use image::{ColorType, DynamicImage, GrayImage, ImageDecoder};
use nalgebra::{Quaternion, UnitQuaternion};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::{Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// A non-fatal problem: the file (relative to the sequence root), the 1-based line when the
/// file is a CSV, and what was wrong and done about it. The `errors` list of
/// `tagloop eval --json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Problem {
    pub file: String,
    pub line: Option<usize>,
    pub reason: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(l) => write!(f, "{}:{}: {}", self.file, l, self.reason),
            None => write!(f, "{}: {}", self.file, self.reason),
        }
    }
}

/// Reader settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadOptions {
    /// IMU gaps longer than this are reported (and listed in [`Sequence::imu_gaps`]), s.
    pub max_imu_gap_s: f64,
    /// IMU gaps longer than this many nominal periods (the median sample interval) are
    /// reported too: at 200 Hz a 100 ms hole already doubles the position error. The
    /// smaller of the two thresholds applies (`f64::INFINITY` leaves only the absolute one).
    pub imu_gap_periods: f64,
    /// Check each PNG's header and end on open (two small reads per frame) so missing,
    /// truncated and wrong-size images are skipped up front rather than at decode time.
    pub probe_images: bool,
    /// Problems listed per CSV file before the rest are only counted (one summary record).
    pub max_problems_per_file: usize,
    /// Ground truth and target are interpolated only between samples this close, s.
    pub max_interp_span_s: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            max_imu_gap_s: 0.5,
            imu_gap_periods: 5.0,
            probe_images: true,
            max_problems_per_file: 100,
            max_interp_span_s: 0.1,
        }
    }
}

/// One listed, probed frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Frame {
    pub t_ns: u64,
    /// Image path relative to the sequence root (`mav0/cam0/data/<name>`).
    pub file: String,
    /// Line of `cam0/data.csv` that lists it.
    pub line: usize,
}

/// A listed frame skipped at open: its timestamp and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SkippedFrame {
    pub t_ns: u64,
    pub problem: Problem,
}

/// An interval without IMU samples longer than [`ReadOptions::max_imu_gap_s`] (including
/// frames before the first or after the last IMU sample).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImuGap {
    pub start_ns: u64,
    pub end_ns: u64,
}

/// An opened sequence. Every vector is sorted by strictly increasing timestamp (`tags` by
/// `(t_ns, id)`); optional streams are `None` when their file is absent.
#[derive(Debug, Clone)]
pub struct Sequence {
    pub root: PathBuf,
    /// `dataset.yaml`, absent from third-party (EuRoC) sequences.
    pub meta: Option<DatasetMeta>,
    pub camera: CameraSensor,
    pub imu_sensor: ImuSensor,
    /// Frames that passed the open-time checks, in time order.
    pub frames: Vec<Frame>,
    /// Listed frames skipped at open (their problems are also in `problems`).
    pub skipped_frames: Vec<SkippedFrame>,
    pub imu: Vec<ImuRecord>,
    pub imu_gaps: Vec<ImuGap>,
    pub altimeter: Option<Vec<AltimeterRecord>>,
    pub ground_truth: Option<Vec<GroundTruthRecord>>,
    pub target: Option<Vec<TargetRecord>>,
    pub tags: Option<Vec<TagTruthRecord>>,
    /// Every non-fatal problem, in the order found.
    pub problems: Vec<Problem>,
    options: ReadOptions,
}

/// Collects a file's problems up to a cap, then counts.
pub struct ProblemSink {
    file: String,
    cap: usize,
    list: Vec<Problem>,
    suppressed: usize,
}

impl ProblemSink {
    pub fn new(file: &str, cap: usize) -> Self {
        Self {
            file: file.to_string(),
            cap,
            list: Vec::new(),
            suppressed: 0,
        }
    }

    pub fn push(&mut self, line: Option<usize>, reason: impl Into<String>) {
        if self.list.len() < self.cap {
            self.list.push(Problem {
                file: self.file.clone(),
                line,
                reason: reason.into(),
            });
        } else {
            self.suppressed += 1;
        }
    }

    pub fn finish(mut self) -> Vec<Problem> {
        if self.suppressed > 0 {
            self.list.push(Problem {
                file: self.file,
                line: None,
                reason: format!(
                    "{} further problems in this file not listed",
                    self.suppressed
                ),
            });
        }
        self.list
    }
}

/// Column labels of a header constant, as spelled (units dropped), for messages.
fn labels(header: &str) -> Vec<&str> {
    header
        .trim_start_matches('#')
        .split(',')
        .map(|c| c.split('[').next().unwrap_or(c).trim())
        .collect()
}

fn clip(s: &str) -> String {
    let mut out: String = s.chars().take(40).collect();
    if s.chars().count() > 40 {
        out.push_str("...");
    }
    out
}

/// Parses a timestamp field: a non-negative integer of nanoseconds.
fn parse_ts(s: &str) -> Result<u64, String> {
    s.parse::<u64>()
        .map_err(|_| format!("timestamp `{}` is not a non-negative integer [ns]", clip(s)))
}

fn parse_num(label: &str, s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        _ => Err(format!("`{label}` = `{}` is not a finite number", clip(s))),
    }
}

/// Splits `bytes` into CSV rows, checks the header, and hands each data row's fields to
/// `parse`; returns `(line, value)` of the rows that parsed. Blank lines and `#` comment
/// lines after the header are ignored.
pub fn parse_csv_rows<T>(
    bytes: &[u8],
    header: &str,
    sink: &mut ProblemSink,
    mut parse: impl FnMut(&[&str]) -> Result<T, String>,
) -> Vec<(usize, T)> {
    let expected = header_names(header);
    let n_cols = expected.len();
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let mut out = Vec::new();
    let mut seen_first = false;
    let ends_with_newline = bytes.last() == Some(&b'\n');
    let n_lines = bytes.split(|&b| b == b'\n').count();
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        let no = i + 1;
        let is_last = i + 1 == n_lines;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let Ok(line) = std::str::from_utf8(raw) else {
            sink.push(Some(no), "not UTF-8 text; row skipped");
            seen_first = true;
            continue;
        };
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if line.starts_with('#') {
            if !seen_first {
                seen_first = true;
                let got = header_names(line);
                if got.len() != n_cols {
                    sink.push(
                        Some(no),
                        format!(
                            "header has {} columns, expected {n_cols} (`{}`)",
                            got.len(),
                            clip(header)
                        ),
                    );
                } else if let Some(k) = (0..n_cols).find(|&k| got[k] != expected[k]) {
                    sink.push(
                        Some(no),
                        format!(
                            "header column {} is `{}`, expected `{}`; columns read in the standard order",
                            k + 1,
                            clip(&got[k]),
                            expected[k]
                        ),
                    );
                }
            }
            continue;
        }
        if !seen_first {
            seen_first = true;
            sink.push(
                Some(no),
                format!("no header line (expected `{}`)", clip(header)),
            );
        }
        let mut fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() == n_cols + 1 && fields.last() == Some(&"") {
            fields.pop();
        }
        let truncated = is_last && !ends_with_newline;
        let result = if fields.len() != n_cols {
            Err(format!("expected {n_cols} fields, found {}", fields.len()))
        } else {
            parse(&fields)
        };
        match result {
            Ok(v) => out.push((no, v)),
            Err(reason) if truncated => sink.push(
                Some(no),
                format!("truncated last row (interrupted write?): {reason}; row skipped"),
            ),
            Err(reason) => sink.push(Some(no), format!("{reason}; row skipped")),
        }
    }
    out
}

/// Keeps rows whose key strictly increases; names and skips the others.
fn keep_increasing<T, K: PartialOrd + Copy + std::fmt::Debug>(
    rows: Vec<(usize, T)>,
    sink: &mut ProblemSink,
    key: impl Fn(&T) -> K,
    show: impl Fn(K) -> String,
) -> Vec<(usize, T)> {
    let mut out: Vec<(usize, T)> = Vec::with_capacity(rows.len());
    for (line, r) in rows {
        let k = key(&r);
        if let Some((last_line, last)) = out.last() {
            let lk = key(last);
            if k == lk {
                sink.push(
                    Some(line),
                    format!(
                        "duplicate timestamp {} (first at line {last_line}); row skipped",
                        show(k)
                    ),
                );
                continue;
            }
            if k < lk {
                sink.push(
                    Some(line),
                    format!(
                        "timestamp {} goes back from {} (line {last_line}); row skipped",
                        show(k),
                        show(lk)
                    ),
                );
                continue;
            }
        }
        out.push((line, r));
    }
    out
}

fn nums<const N: usize>(labels: &[&str], fields: &[&str], from: usize) -> Result<[f64; N], String> {
    let mut out = [0.0; N];
    for (k, v) in out.iter_mut().enumerate() {
        *v = parse_num(labels[from + k], fields[from + k])?;
    }
    Ok(out)
}

/// `cam0/data.csv`: `(line, t_ns, filename)` rows, time-ordered.
pub fn parse_cam0_csv(bytes: &[u8], sink: &mut ProblemSink) -> Vec<(usize, (u64, String))> {
    let rows = parse_csv_rows(bytes, headers::CAM0, sink, |f| {
        let t = parse_ts(f[0])?;
        let name = f[1];
        if name.is_empty() {
            return Err("empty filename".into());
        }
        if name.contains('/') || name.contains('\\') || name.starts_with('.') {
            return Err(format!(
                "filename `{}` must be a plain file name in cam0/data/",
                clip(name)
            ));
        }
        if !name.to_ascii_lowercase().ends_with(".png") {
            return Err(format!("filename `{}` is not a .png", clip(name)));
        }
        Ok((t, name.to_string()))
    });
    keep_increasing(rows, sink, |r| r.0, |t| format!("{t} ns"))
}

/// Largest plausible IMU rate, rad/s (about 5700 deg/s, over the 2000-4000 deg/s range of
/// MEMS gyros); a row beyond it is skipped and named.
pub const MAX_IMU_GYRO_RADPS: f64 = 100.0;
/// Largest plausible specific force, m/s^2 (about 200 g, over MEMS accelerometers' 16-200 g).
pub const MAX_IMU_ACCEL_MPS2: f64 = 2000.0;

/// `imu0/data.csv`.
pub fn parse_imu_csv(bytes: &[u8], sink: &mut ProblemSink) -> Vec<(usize, ImuRecord)> {
    let l = labels(headers::IMU0);
    let rows = parse_csv_rows(bytes, headers::IMU0, sink, |f| {
        let r = ImuRecord {
            t_ns: parse_ts(f[0])?,
            gyro_radps: nums(&l, f, 1)?,
            accel_mps2: nums(&l, f, 4)?,
        };
        let (g, a) = (MAX_IMU_GYRO_RADPS, MAX_IMU_ACCEL_MPS2);
        for (k, v) in r.gyro_radps.iter().enumerate() {
            if v.abs() > g {
                return Err(format!(
                    "`{}` = {v} is beyond the plausible +-{g} rad/s",
                    l[1 + k]
                ));
            }
        }
        for (k, v) in r.accel_mps2.iter().enumerate() {
            if v.abs() > a {
                return Err(format!(
                    "`{}` = {v} is beyond the plausible +-{a} m/s^2",
                    l[4 + k]
                ));
            }
        }
        Ok(r)
    });
    keep_increasing(rows, sink, |r| r.t_ns, |t| format!("{t} ns"))
}

/// `altimeter0/data.csv`.
pub fn parse_altimeter_csv(bytes: &[u8], sink: &mut ProblemSink) -> Vec<(usize, AltimeterRecord)> {
    let l = labels(headers::ALTIMETER0);
    let rows = parse_csv_rows(bytes, headers::ALTIMETER0, sink, |f| {
        let t_ns = parse_ts(f[0])?;
        let range_m = parse_num(l[1], f[1])?;
        if range_m < 0.0 {
            return Err(format!("range {range_m} m is negative"));
        }
        Ok(AltimeterRecord { t_ns, range_m })
    });
    keep_increasing(rows, sink, |r| r.t_ns, |t| format!("{t} ns"))
}

/// `state_groundtruth_estimate0/data.csv`; quaternions are normalised (rows whose norm is
/// off by more than 1% are rejected: that is not a rounding error).
pub fn parse_ground_truth_csv(
    bytes: &[u8],
    sink: &mut ProblemSink,
) -> Vec<(usize, GroundTruthRecord)> {
    let l = labels(headers::GROUND_TRUTH);
    let rows = parse_csv_rows(bytes, headers::GROUND_TRUTH, sink, |f| {
        let t_ns = parse_ts(f[0])?;
        let position_m = nums(&l, f, 1)?;
        let q: [f64; 4] = nums(&l, f, 4)?;
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        // The components are finite, so `n` is finite or +inf (overflow), never NaN.
        if (n - 1.0).abs() > 0.01 {
            return Err(format!("quaternion norm {n} is not 1"));
        }
        Ok(GroundTruthRecord {
            t_ns,
            position_m,
            q_wxyz: q.map(|x| x / n),
            velocity_mps: nums(&l, f, 8)?,
            gyro_bias_radps: nums(&l, f, 11)?,
            accel_bias_mps2: nums(&l, f, 14)?,
        })
    });
    keep_increasing(rows, sink, |r| r.t_ns, |t| format!("{t} ns"))
}

/// `target0/data.csv`.
pub fn parse_target_csv(bytes: &[u8], sink: &mut ProblemSink) -> Vec<(usize, TargetRecord)> {
    let l = labels(headers::TARGET0);
    let rows = parse_csv_rows(bytes, headers::TARGET0, sink, |f| {
        let v: [f64; 7] = nums(&l, f, 1)?;
        Ok(TargetRecord {
            t_ns: parse_ts(f[0])?,
            position_ned_m: [v[0], v[1], v[2]],
            psi_rad: v[3],
            speed_mps: v[4],
            u1_mps2: v[5],
            u2_radps: v[6],
        })
    });
    keep_increasing(rows, sink, |r| r.t_ns, |t| format!("{t} ns"))
}

/// `cam0/tags.csv`: sorted by `(t_ns, id)`, unique. Invisible rows may carry NaN geometry.
pub fn parse_tags_csv(bytes: &[u8], sink: &mut ProblemSink) -> Vec<(usize, TagTruthRecord)> {
    let l = labels(headers::TAGS);
    let rows = parse_csv_rows(bytes, headers::TAGS, sink, |f| {
        let t_ns = parse_ts(f[0])?;
        let id = f[1]
            .parse::<u32>()
            .map_err(|_| format!("`id` = `{}` is not a non-negative integer", clip(f[1])))?;
        let visible = match f[14] {
            "1" | "true" => true,
            "0" | "false" => false,
            other => return Err(format!("`visible` = `{}` is not 0 or 1", clip(other))),
        };
        let mut v = [0.0; 12];
        for (k, x) in v.iter_mut().enumerate() {
            let s = f[2 + k];
            *x = match s.parse::<f64>() {
                Ok(x) if x.is_finite() || (!visible && x.is_nan()) => x,
                _ => {
                    return Err(format!(
                        "`{}` = `{}` is not a finite number{}",
                        l[2 + k],
                        clip(s),
                        if visible { " (tag is visible)" } else { "" }
                    ))
                }
            };
        }
        Ok(TagTruthRecord {
            t_ns,
            id,
            corners_px: [[v[0], v[1]], [v[2], v[3]], [v[4], v[5]], [v[6], v[7]]],
            center_px: [v[8], v[9]],
            size_px: v[10],
            heading_rad: v[11],
            visible,
        })
    });
    keep_increasing(
        rows,
        sink,
        |r| (r.t_ns, r.id),
        |(t, id)| format!("{t} ns for tag {id}"),
    )
}

fn fatal_yaml(path: &Path, e: yaml::YamlError) -> DatasetError {
    DatasetError::Yaml {
        path: path.to_path_buf(),
        line: e.line,
        message: e.message,
    }
}

/// Typed access to a parsed YAML mapping; errors name the file and field.
struct Fields<'a> {
    path: &'a Path,
    map: &'a [Entry],
}

impl<'a> Fields<'a> {
    fn entry(&self, field: &str) -> Result<&'a Entry, DatasetError> {
        yaml::get(self.map, field).ok_or_else(|| DatasetError::MissingField {
            path: self.path.to_path_buf(),
            field: field.to_string(),
        })
    }

    fn bad(&self, field: &str, line: usize, reason: String) -> DatasetError {
        DatasetError::Field {
            path: self.path.to_path_buf(),
            field: field.to_string(),
            reason: format!("line {line}: {reason}"),
        }
    }

    fn get<T>(
        &self,
        field: &str,
        conv: impl Fn(&'a Yaml) -> Result<T, String>,
    ) -> Result<T, DatasetError> {
        let e = self.entry(field)?;
        conv(&e.value).map_err(|r| self.bad(field, e.line, r))
    }

    fn opt<T>(
        &self,
        field: &str,
        conv: impl Fn(&'a Yaml) -> Result<T, String>,
    ) -> Result<Option<T>, DatasetError> {
        match yaml::get(self.map, field) {
            None => Ok(None),
            Some(e) => conv(&e.value)
                .map(Some)
                .map_err(|r| self.bad(field, e.line, r)),
        }
    }

    /// A string field that must be one of `allowed`.
    fn one_of(&self, field: &str, allowed: &[&str]) -> Result<String, DatasetError> {
        let e = self.entry(field)?;
        let s = yaml::as_str(&e.value).map_err(|r| self.bad(field, e.line, r))?;
        if allowed.contains(&s) {
            Ok(s.to_string())
        } else {
            Err(self.bad(
                field,
                e.line,
                format!(
                    "`{}` is not supported (expected {})",
                    clip(s),
                    allowed.join(" or ")
                ),
            ))
        }
    }
}

fn read_text(path: &Path) -> Result<String, DatasetError> {
    // Regular files only, at most `limits::MAX_TEXT_FILE_BYTES`.
    let bytes = limits::read_capped(path, limits::MAX_TEXT_FILE_BYTES, "YAML")?;
    String::from_utf8(bytes).map_err(|_| DatasetError::Yaml {
        path: path.to_path_buf(),
        line: 0,
        message: "not UTF-8 text".into(),
    })
}

fn check_sensor<T>(
    path: &Path,
    v: T,
    check: impl Fn(&T) -> Result<(), (&'static str, String)>,
) -> Result<T, DatasetError> {
    check(&v).map_err(|(field, reason)| DatasetError::Field {
        path: path.to_path_buf(),
        field: field.to_string(),
        reason,
    })?;
    Ok(v)
}

/// Parses `cam0/sensor.yaml` text (EuRoC fields; `comment` optional).
pub fn parse_camera_sensor(text: &str, path: &Path) -> Result<CameraSensor, DatasetError> {
    let map = yaml::parse(text).map_err(|e| fatal_yaml(path, e))?;
    let f = Fields { path, map: &map };
    f.one_of("sensor_type", &["camera"])?;
    f.one_of("camera_model", &["pinhole"])?;
    f.one_of("distortion_model", &["radial-tangential", "radtan"])?;
    let res: [f64; 2] = f.get("resolution", yaml::as_f64_array)?;
    let resolution = {
        let e = f.entry("resolution")?;
        let mut r = [0u32; 2];
        for (k, x) in res.iter().enumerate() {
            let max = limits::MAX_IMAGE_SIDE_PX;
            if !(x.fract() == 0.0 && *x >= 1.0 && *x <= max as f64) {
                return Err(f.bad(
                    "resolution",
                    e.line,
                    format!("element {k}: expected an integer in [1, {max}], got {x}"),
                ));
            }
            r[k] = *x as u32;
        }
        r
    };
    let s = CameraSensor {
        comment: f
            .opt("comment", |v| yaml::as_str(v).map(str::to_string))?
            .unwrap_or_default(),
        t_bs: f.get("T_BS", yaml::as_matrix4)?,
        rate_hz: f.get("rate_hz", yaml::as_f64)?,
        resolution,
        intrinsics: f.get("intrinsics", yaml::as_f64_array)?,
        distortion_coefficients: f.get("distortion_coefficients", yaml::as_f64_array)?,
    };
    check_sensor(path, s, CameraSensor::check)
}

/// Parses `imu0/sensor.yaml` text (`sensor_type`, `T_BS`, `rate_hz` required; noise optional).
pub fn parse_imu_sensor(text: &str, path: &Path) -> Result<ImuSensor, DatasetError> {
    let map = yaml::parse(text).map_err(|e| fatal_yaml(path, e))?;
    let f = Fields { path, map: &map };
    f.one_of("sensor_type", &["imu"])?;
    let s = ImuSensor {
        comment: f
            .opt("comment", |v| yaml::as_str(v).map(str::to_string))?
            .unwrap_or_default(),
        t_bs: f.get("T_BS", yaml::as_matrix4)?,
        rate_hz: f.get("rate_hz", yaml::as_f64)?,
        gyroscope_noise_density: f.opt("gyroscope_noise_density", yaml::as_f64)?,
        gyroscope_random_walk: f.opt("gyroscope_random_walk", yaml::as_f64)?,
        accelerometer_noise_density: f.opt("accelerometer_noise_density", yaml::as_f64)?,
        accelerometer_random_walk: f.opt("accelerometer_random_walk", yaml::as_f64)?,
    };
    check_sensor(path, s, ImuSensor::check)
}

/// Parses `dataset.yaml` text (every field required but `comment`).
pub fn parse_dataset_meta(text: &str, path: &Path) -> Result<DatasetMeta, DatasetError> {
    let map = yaml::parse(text).map_err(|e| fatal_yaml(path, e))?;
    let f = Fields { path, map: &map };
    let format_version = f.get("format_version", yaml::as_u32)?;
    if format_version == 0 || format_version > FORMAT_VERSION {
        let e = f.entry("format_version")?;
        return Err(f.bad(
            "format_version",
            e.line,
            format!("version {format_version} is not supported (this tagloop reads 1..={FORMAT_VERSION})"),
        ));
    }
    let world_frame = f.one_of("world_frame", &["NED"])?;
    let positive = |field: &str| -> Result<f64, DatasetError> {
        let v = f.get(field, yaml::as_f64)?;
        if v > 0.0 {
            Ok(v)
        } else {
            let e = f.entry(field)?;
            Err(f.bad(field, e.line, format!("must be > 0, got {v}")))
        }
    };
    let tag_size_m = positive("tag_size_m")?;
    let gravity_mps2 = positive("gravity_mps2")?;
    let plate_height_m = f.get("plate_height_m", yaml::as_f64)?;
    if plate_height_m < 0.0 {
        let e = f.entry("plate_height_m")?;
        return Err(f.bad(
            "plate_height_m",
            e.line,
            format!("must be >= 0, got {plate_height_m}"),
        ));
    }
    Ok(DatasetMeta {
        format_version,
        world_frame,
        tag_family: f.get("tag_family", |v| yaml::as_str(v).map(str::to_string))?,
        tag_id: f.get("tag_id", yaml::as_u32)?,
        tag_size_m,
        plate_height_m,
        gravity_mps2,
        comment: f
            .opt("comment", |v| yaml::as_str(v).map(str::to_string))?
            .unwrap_or_default(),
    })
}

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
/// The `IEND` chunk every complete PNG ends with: length 0, type, CRC.
const PNG_IEND: [u8; 12] = [0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82];

/// Reads a PNG's size from its `IHDR` and checks that it ends with `IEND` (a file cut short
/// by an interrupted write does not). Returns `(width, height)` or the reason it is unusable.
pub fn probe_png(path: &Path) -> Result<(u32, u32), String> {
    // Never open a FIFO or a device (opening a FIFO blocks).
    limits::check_regular(path, limits::MAX_IMAGE_FILE_BYTES, "image").map_err(|e| match e {
        limits::InputError::NotFound { .. } => "missing image".to_string(),
        other => other.to_string(),
    })?;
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

/// Reads an optional CSV: `None` when the file does not exist.
fn read_optional(root: &Path, rel: &str, problems: &mut Vec<Problem>) -> Option<Vec<u8>> {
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

fn read_required(root: &Path, rel: &str) -> Result<Vec<u8>, DatasetError> {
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
fn imu_to_body(sensor: &ImuSensor, path: &Path, imu: &mut [ImuRecord]) -> Result<(), DatasetError> {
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

/// Median interval between consecutive IMU samples, ns (`None` with fewer than two).
fn median_interval_ns(rows: &[(usize, ImuRecord)]) -> Option<f64> {
    let mut dts: Vec<u64> = rows.windows(2).map(|w| w[1].1.t_ns - w[0].1.t_ns).collect();
    if dts.is_empty() {
        return None;
    }
    let mid = dts.len() / 2;
    Some(*dts.select_nth_unstable(mid).1 as f64)
}

fn strip_lines<T>(rows: Vec<(usize, T)>) -> Vec<T> {
    rows.into_iter().map(|(_, r)| r).collect()
}

impl Sequence {
    /// Opens a sequence with the default [`ReadOptions`].
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DatasetError> {
        Self::open_with(dir, &ReadOptions::default())
    }

    pub fn open_with(dir: impl AsRef<Path>, opts: &ReadOptions) -> Result<Self, DatasetError> {
        let root = dir.as_ref().to_path_buf();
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
        let qa = unit_quat(a.q_wxyz);
        let qb = unit_quat(b.q_wxyz);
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

fn unit_quat(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// The samples around `t` and the interpolation fraction; an exact hit gives `(r, r, 0)`.
fn bracket<T>(v: &[T], t: u64, ts: impl Fn(&T) -> u64, max_span_s: f64) -> Option<(&T, &T, f64)> {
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
