//! [`SequenceWriter`]: writes a sequence in the EuRoC / ASL layout ([`super::format`]).
//!
//! ## Crash safety (why an interrupted recording leaves a readable prefix)
//! - **PNGs and YAML files** are written to a hidden temporary file in the same directory and
//!   renamed into place; `rename` is atomic on POSIX file systems, so a file under its final
//!   name is always complete.
//! - **CSV files** are append-only. Rows are formatted into a memory buffer that only ever
//!   holds whole lines, and the buffer goes to the file with one `write_all` at each
//!   checkpoint (every frame, every 64 KiB, and [`SequenceWriter::finish`]). So the file
//!   always ends on a line boundary when the process stops between two writes, which is where
//!   a signal or a panic stops it. Rewriting each CSV by temp-and-rename at checkpoints would
//!   give the same guarantee at O(n^2) cost for long recordings, so the writer appends. The
//!   one gap, a kernel short write (disk full) or power loss mid-`write_all`, is covered by
//!   the reader: an unterminated final row is skipped and named, never half-used.
//! - A frame's `cam0/data.csv` row is appended only after its PNG has been renamed into place,
//!   and the CSVs are flushed right after, so every listed frame exists and the other streams
//!   lag the images by at most one frame period.
//!
//! Durability against power loss (`fsync`) is not attempted: it would cost a disk flush per
//! frame and the simulator can re-record.
//!
//! Every input is validated: timestamps must increase per stream, values must be finite,
//! images must match `sensor.yaml`'s resolution. Errors name the file.

use super::format::{
    fmt_f64, headers, paths, AltimeterRecord, CameraSensor, DatasetMeta, GroundTruthRecord,
    ImuRecord, ImuSensor, TagTruthRecord, TargetRecord, FORMAT_VERSION,
};
use super::yaml::YamlOut;
use super::DatasetError;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use std::fmt::Write as _;
use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Bytes of buffered CSV rows that trigger a write between checkpoints.
const FLUSH_BYTES: usize = 64 * 1024;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn invalid(file: &str, reason: impl Into<String>) -> DatasetError {
    DatasetError::Invalid {
        file: file.to_string(),
        reason: reason.into(),
    }
}

/// Writes `bytes` to `path` atomically: a hidden temporary file beside it, then `rename`.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let tmp = crate::limits::temp_sibling(path);
    {
        let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(bytes).map_err(io_err(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io_err(path))
}

/// One append-only CSV file, created with its header on first flush.
struct CsvStream {
    rel: &'static str,
    path: PathBuf,
    header: &'static str,
    file: Option<File>,
    pending: String,
    last_t_ns: Option<u64>,
    rows: u64,
}

impl CsvStream {
    fn new(root: &Path, rel: &'static str, header: &'static str) -> Self {
        Self {
            rel,
            path: root.join(rel),
            header,
            file: None,
            pending: String::new(),
            last_t_ns: None,
            rows: 0,
        }
    }

    /// Timestamps strictly increase (or, with `allow_equal`, do not decrease).
    fn check_time(&self, t_ns: u64, allow_equal: bool) -> Result<(), DatasetError> {
        match self.last_t_ns {
            Some(last) if t_ns < last || (t_ns == last && !allow_equal) => Err(invalid(
                self.rel,
                format!("timestamp {t_ns} ns does not follow {last} ns"),
            )),
            _ => Ok(()),
        }
    }

    /// Appends one complete row (`line` without its newline).
    fn push(&mut self, t_ns: u64, line: &str) -> Result<(), DatasetError> {
        self.pending.push_str(line);
        self.pending.push('\n');
        self.last_t_ns = Some(t_ns);
        self.rows += 1;
        if self.pending.len() >= FLUSH_BYTES {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the buffered whole lines with one `write_all`; creates the file (with its
    /// header) first if needed. `force` creates an empty file with just the header.
    fn flush_inner(&mut self, force: bool) -> Result<(), DatasetError> {
        if self.file.is_none() {
            if self.pending.is_empty() && !force {
                return Ok(());
            }
            if let Some(dir) = self.path.parent() {
                fs::create_dir_all(dir).map_err(io_err(dir))?;
            }
            let f = OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&self.path)
                .map_err(io_err(&self.path))?;
            self.file = Some(f);
            self.pending.insert(0, '\n');
            self.pending.insert_str(0, self.header);
        }
        if let Some(f) = self.file.as_mut() {
            if !self.pending.is_empty() {
                f.write_all(self.pending.as_bytes())
                    .map_err(io_err(&self.path))?;
                self.pending.clear();
            }
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), DatasetError> {
        self.flush_inner(false)
    }
}

fn finite_all(file: &str, what: &str, v: &[f64]) -> Result<(), DatasetError> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(invalid(file, format!("{what} must be finite, got {x}"))),
        None => Ok(()),
    }
}

fn join(v: &[f64]) -> String {
    let mut s = String::new();
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            s.push(',');
        }
        s.push_str(&fmt_f64(*x));
    }
    s
}

/// Counts of what a writer wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WriteSummary {
    /// Camera frames written.
    pub frames: u64,
    /// IMU rows written.
    pub imu: u64,
    /// Altimeter rows written.
    pub altimeter: u64,
    /// Ground-truth rows written.
    pub ground_truth: u64,
    /// Target rows written.
    pub target: u64,
    /// Tag-truth rows written.
    pub tags: u64,
}

/// Writes one sequence. Optional streams (altimeter, ground truth, target, tags) get their
/// file on their first row; `cam0` and `imu0` files exist from [`SequenceWriter::create`].
pub struct SequenceWriter {
    root: PathBuf,
    resolution: [u32; 2],
    compression: CompressionType,
    cam: CsvStream,
    imu: CsvStream,
    alt: CsvStream,
    gt: CsvStream,
    target: CsvStream,
    tags: CsvStream,
    /// Tag ids already written at the tags stream's last timestamp.
    tag_ids_at_last: Vec<u32>,
}

impl SequenceWriter {
    /// Creates the directory tree and writes `dataset.yaml`, `cam0/sensor.yaml`,
    /// `imu0/sensor.yaml` and the `cam0` / `imu0` CSV headers. `dir` must not exist or be
    /// empty: a sequence is never written over another.
    pub fn create(
        dir: &Path,
        meta: &DatasetMeta,
        camera: &CameraSensor,
        imu: &ImuSensor,
    ) -> Result<Self, DatasetError> {
        camera
            .check()
            .map_err(|(f, r)| invalid(paths::CAM0_SENSOR, format!("field `{f}`: {r}")))?;
        imu.check()
            .map_err(|(f, r)| invalid(paths::IMU0_SENSOR, format!("field `{f}`: {r}")))?;
        check_meta(meta)?;
        if dir.exists() {
            let mut entries = fs::read_dir(dir).map_err(io_err(dir))?;
            if entries.next().is_some() {
                return Err(DatasetError::Exists {
                    path: dir.to_path_buf(),
                });
            }
        }
        for sub in [paths::CAM0_DATA, "mav0/imu0"] {
            let d = dir.join(sub);
            fs::create_dir_all(&d).map_err(io_err(&d))?;
        }
        write_atomic(
            &dir.join(paths::DATASET_YAML),
            dataset_yaml(meta).as_bytes(),
        )?;
        write_atomic(
            &dir.join(paths::CAM0_SENSOR),
            camera_yaml(camera).as_bytes(),
        )?;
        write_atomic(&dir.join(paths::IMU0_SENSOR), imu_yaml(imu).as_bytes())?;
        let mut w = Self {
            root: dir.to_path_buf(),
            resolution: camera.resolution,
            compression: CompressionType::Default,
            cam: CsvStream::new(dir, paths::CAM0_CSV, headers::CAM0),
            imu: CsvStream::new(dir, paths::IMU0_CSV, headers::IMU0),
            alt: CsvStream::new(dir, paths::ALTIMETER0_CSV, headers::ALTIMETER0),
            gt: CsvStream::new(dir, paths::GROUND_TRUTH_CSV, headers::GROUND_TRUTH),
            target: CsvStream::new(dir, paths::TARGET0_CSV, headers::TARGET0),
            tags: CsvStream::new(dir, paths::CAM0_TAGS, headers::TAGS),
            tag_ids_at_last: Vec::new(),
        };
        w.cam.flush_inner(true)?;
        w.imu.flush_inner(true)?;
        Ok(w)
    }

    /// Trades file size for encoding speed (default: `CompressionType::Default`).
    pub fn set_png_compression(&mut self, c: CompressionType) {
        self.compression = c;
    }

    /// The sequence root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Writes one 8-bit grayscale frame (`pixels` row-major, `width * height` bytes) as
    /// `cam0/data/<t_ns>.png`, then its `cam0/data.csv` row, then flushes every CSV.
    pub fn write_frame(
        &mut self,
        t_ns: u64,
        width: u32,
        height: u32,
        pixels: &[u8],
    ) -> Result<(), DatasetError> {
        self.cam.check_time(t_ns, false)?;
        if [width, height] != self.resolution {
            return Err(invalid(
                paths::CAM0_CSV,
                format!(
                    "frame {t_ns}: image is {width}x{height} but sensor.yaml resolution is {}x{}",
                    self.resolution[0], self.resolution[1]
                ),
            ));
        }
        if pixels.len() as u64 != width as u64 * height as u64 {
            return Err(invalid(
                paths::CAM0_CSV,
                format!(
                    "frame {t_ns}: {} bytes for a {width}x{height} gray image",
                    pixels.len()
                ),
            ));
        }
        // 19 digits, as EuRoC names them: file-name order is time order.
        let name = format!("{t_ns:019}.png");
        let path = self.root.join(paths::CAM0_DATA).join(&name);
        let mut png = Vec::with_capacity(pixels.len() / 2);
        PngEncoder::new_with_quality(&mut png, self.compression, FilterType::Adaptive)
            .write_image(pixels, width, height, ExtendedColorType::L8)
            .map_err(|e| invalid(paths::CAM0_DATA, format!("{name}: PNG encoding: {e}")))?;
        write_atomic(&path, &png)?;
        self.cam.push(t_ns, &format!("{t_ns},{name}"))?;
        self.checkpoint()
    }

    /// One IMU sample.
    pub fn write_imu(&mut self, r: &ImuRecord) -> Result<(), DatasetError> {
        let f = paths::IMU0_CSV;
        self.imu.check_time(r.t_ns, false)?;
        finite_all(f, "gyro", &r.gyro_radps)?;
        finite_all(f, "accel", &r.accel_mps2)?;
        let mut v = [0.0; 6];
        v[..3].copy_from_slice(&r.gyro_radps);
        v[3..].copy_from_slice(&r.accel_mps2);
        self.imu.push(r.t_ns, &format!("{},{}", r.t_ns, join(&v)))
    }

    /// One altimeter sample; `None` (no echo) writes nothing.
    pub fn write_altimeter(&mut self, t_ns: u64, range_m: Option<f64>) -> Result<(), DatasetError> {
        let Some(range_m) = range_m else {
            return Ok(());
        };
        self.write_altimeter_record(&AltimeterRecord { t_ns, range_m })
    }

    /// One altimeter record (the range must be finite and >= 0).
    pub(crate) fn write_altimeter_record(
        &mut self,
        r: &AltimeterRecord,
    ) -> Result<(), DatasetError> {
        let f = paths::ALTIMETER0_CSV;
        self.alt.check_time(r.t_ns, false)?;
        if !(r.range_m.is_finite() && r.range_m >= 0.0) {
            return Err(invalid(f, format!("range must be >= 0, got {}", r.range_m)));
        }
        self.alt
            .push(r.t_ns, &format!("{},{}", r.t_ns, fmt_f64(r.range_m)))
    }

    /// One ground-truth state (the quaternion must be unit to 1e-6).
    pub fn write_ground_truth(&mut self, r: &GroundTruthRecord) -> Result<(), DatasetError> {
        let f = paths::GROUND_TRUTH_CSV;
        self.gt.check_time(r.t_ns, false)?;
        let mut v = Vec::with_capacity(16);
        v.extend_from_slice(&r.position_m);
        v.extend_from_slice(&r.q_wxyz);
        v.extend_from_slice(&r.velocity_mps);
        v.extend_from_slice(&r.gyro_bias_radps);
        v.extend_from_slice(&r.accel_bias_mps2);
        finite_all(f, "ground truth", &v)?;
        let n = r.q_wxyz.iter().map(|x| x * x).sum::<f64>().sqrt();
        if (n - 1.0).abs() > 1e-6 {
            return Err(invalid(f, format!("quaternion norm {n} is not 1")));
        }
        self.gt.push(r.t_ns, &format!("{},{}", r.t_ns, join(&v)))
    }

    /// One ground-robot state.
    pub fn write_target(&mut self, r: &TargetRecord) -> Result<(), DatasetError> {
        let f = paths::TARGET0_CSV;
        self.target.check_time(r.t_ns, false)?;
        let v = [
            r.position_ned_m[0],
            r.position_ned_m[1],
            r.position_ned_m[2],
            r.psi_rad,
            r.speed_mps,
            r.u1_mps2,
            r.u2_radps,
        ];
        finite_all(f, "target state", &v)?;
        self.target
            .push(r.t_ns, &format!("{},{}", r.t_ns, join(&v)))
    }

    /// One tag's truth in one frame. Several tags may share a timestamp (distinct ids);
    /// visible tags must have finite geometry.
    pub fn write_tag_truth(&mut self, r: &TagTruthRecord) -> Result<(), DatasetError> {
        let f = paths::CAM0_TAGS;
        self.tags.check_time(r.t_ns, true)?;
        if self.tags.last_t_ns == Some(r.t_ns) {
            if self.tag_ids_at_last.contains(&r.id) {
                return Err(invalid(
                    f,
                    format!("tag {} written twice at {} ns", r.id, r.t_ns),
                ));
            }
        } else {
            self.tag_ids_at_last.clear();
        }
        let mut v = Vec::with_capacity(12);
        for c in &r.corners_px {
            v.extend_from_slice(c);
        }
        v.extend_from_slice(&r.center_px);
        v.push(r.size_px);
        v.push(r.heading_rad);
        if r.visible {
            finite_all(f, "visible tag geometry", &v)?;
        }
        self.tag_ids_at_last.push(r.id);
        let mut line = format!("{},{},", r.t_ns, r.id);
        line.push_str(&join(&v));
        let _ = write!(line, ",{}", u8::from(r.visible));
        self.tags.push(r.t_ns, &line)
    }

    /// Writes all buffered CSV rows (whole lines only).
    pub fn checkpoint(&mut self) -> Result<(), DatasetError> {
        for s in self.streams_mut() {
            s.flush()?;
        }
        Ok(())
    }

    fn streams_mut(&mut self) -> [&mut CsvStream; 6] {
        [
            &mut self.cam,
            &mut self.imu,
            &mut self.alt,
            &mut self.gt,
            &mut self.target,
            &mut self.tags,
        ]
    }

    /// Counts so far.
    pub fn summary(&self) -> WriteSummary {
        WriteSummary {
            frames: self.cam.rows,
            imu: self.imu.rows,
            altimeter: self.alt.rows,
            ground_truth: self.gt.rows,
            target: self.target.rows,
            tags: self.tags.rows,
        }
    }

    /// Flushes everything and closes the files.
    pub fn finish(mut self) -> Result<WriteSummary, DatasetError> {
        self.checkpoint()?;
        Ok(self.summary())
    }
}

impl Drop for SequenceWriter {
    /// Best effort: a writer dropped without [`SequenceWriter::finish`] (an error or panic in
    /// the caller) still leaves its buffered whole rows on disk.
    fn drop(&mut self) {
        for s in self.streams_mut() {
            let _ = s.flush();
        }
    }
}

fn check_meta(m: &DatasetMeta) -> Result<(), DatasetError> {
    let f = paths::DATASET_YAML;
    if m.format_version != FORMAT_VERSION {
        return Err(invalid(
            f,
            format!(
                "format_version {} (this writer writes {FORMAT_VERSION})",
                m.format_version
            ),
        ));
    }
    if m.world_frame != "NED" {
        return Err(invalid(
            f,
            format!("world_frame must be NED, got `{}`", m.world_frame),
        ));
    }
    for (name, v) in [
        ("tag_size_m", m.tag_size_m),
        ("gravity_mps2", m.gravity_mps2),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(f, format!("field `{name}` must be > 0, got {v}")));
        }
    }
    for t in &m.extra_tags {
        if !(t.size_m.is_finite() && t.size_m > 0.0 && t.offset_m.iter().all(|v| v.is_finite())) {
            return Err(invalid(
                f,
                format!(
                    "extra tag {}: size_m must be > 0 and offset_m finite, got {} and {:?}",
                    t.id, t.size_m, t.offset_m
                ),
            ));
        }
    }
    if !(m.plate_height_m.is_finite() && m.plate_height_m >= 0.0) {
        return Err(invalid(
            f,
            format!(
                "field `plate_height_m` must be >= 0, got {}",
                m.plate_height_m
            ),
        ));
    }
    Ok(())
}

/// `dataset.yaml` text.
pub(crate) fn dataset_yaml(m: &DatasetMeta) -> String {
    let mut y = YamlOut::default();
    y.comment("tagloop sequence, EuRoC / ASL layout (see datasets/README.md).")
        .comment("Timestamps: integer ns. Quaternions: body-to-world, w x y z.")
        .comment("Pixels: OpenCV convention, (0, 0) = centre of the top-left pixel.")
        .raw("format_version", &m.format_version.to_string())
        .str("world_frame", &m.world_frame)
        .str("tag_family", &m.tag_family)
        .raw("tag_id", &m.tag_id.to_string())
        .num("tag_size_m", m.tag_size_m)
        .num("plate_height_m", m.plate_height_m)
        .num("gravity_mps2", m.gravity_mps2);
    if !m.extra_tags.is_empty() {
        let tags: Vec<String> = m
            .extra_tags
            .iter()
            .map(|t| {
                format!(
                    "[{}, {}, {}, {}]",
                    t.id,
                    fmt_f64(t.size_m),
                    fmt_f64(t.offset_m[0]),
                    fmt_f64(t.offset_m[1])
                )
            })
            .collect();
        y.comment(
            "The plate's other tags: [id, size_m, forward_m, right_m] from the plate centre.",
        )
        .raw("extra_tags", &format!("[{}]", tags.join(", ")));
    }
    y.str("comment", &m.comment);
    y.text
}

/// `cam0/sensor.yaml` text, in EuRoC's field order.
pub(crate) fn camera_yaml(c: &CameraSensor) -> String {
    let mut y = YamlOut::default();
    y.comment("General sensor definitions.")
        .raw("sensor_type", "camera")
        .str("comment", &c.comment)
        .blank()
        .comment("Sensor extrinsics wrt. the body-frame.")
        .matrix4("T_BS", &c.t_bs)
        .blank()
        .comment("Camera specific definitions.")
        .num("rate_hz", c.rate_hz)
        .raw(
            "resolution",
            &format!("[{}, {}]", c.resolution[0], c.resolution[1]),
        )
        .raw("camera_model", "pinhole")
        .list("intrinsics", &c.intrinsics)
        .raw("distortion_model", "radial-tangential")
        .list("distortion_coefficients", &c.distortion_coefficients);
    y.text
}

/// `imu0/sensor.yaml` text, in EuRoC's field order.
pub(crate) fn imu_yaml(s: &ImuSensor) -> String {
    let mut y = YamlOut::default();
    y.comment("Default imu sensor yaml file")
        .raw("sensor_type", "imu")
        .str("comment", &s.comment)
        .blank()
        .comment("Sensor extrinsics wrt. the body-frame.")
        .matrix4("T_BS", &s.t_bs)
        .num("rate_hz", s.rate_hz)
        .blank()
        .comment("inertial sensor noise model parameters (static)");
    for (k, v) in [
        ("gyroscope_noise_density", s.gyroscope_noise_density),
        ("gyroscope_random_walk", s.gyroscope_random_walk),
        ("accelerometer_noise_density", s.accelerometer_noise_density),
        ("accelerometer_random_walk", s.accelerometer_random_walk),
    ] {
        if let Some(v) = v {
            y.num(k, v);
        }
    }
    y.text
}
