//! Camera sources for `tagloop live`: a directory of images, a video file, a V4L2 device
//! and a GStreamer pipeline (the last three through OpenCV's videoio).
//!
//! Every frame carries its capture time on the host's `CLOCK_MONOTONIC` (the clock the
//! MAVLink time alignment maps to the autopilot's) and says where the time came from
//! ([`StampSource`]):
//! - a V4L2 device: the driver's buffer timestamp (`CAP_PROP_POS_MSEC`, which V4L2 drivers
//!   take from `CLOCK_MONOTONIC` at the end of exposure) when it lies within
//!   [`DRIVER_STAMP_WINDOW_NS`] before the grab, else the host's clock at the grab;
//! - a GStreamer pipeline: the host's clock at the grab (the pipeline's running time is not
//!   on the host's clock);
//! - a video file: frames are released at their position in the file
//!   (`CAP_PROP_POS_MSEC`), or at `--rate` when given, and stamped at the release;
//! - an image directory: frame `k` is released at `start + k / rate` and stamped with that
//!   slot (a late release shows as capture latency).
//!
//! Image directories are read in timestamp order when every file name (without extension)
//! is a number, as EuRoC's `<t_ns>.png` are, else in file-name order.

use crate::interrupt::StopFlag;
use image::GrayImage;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A driver stamp older than this at the grab is not taken as the capture time (a clock the
/// driver keeps on another base than `CLOCK_MONOTONIC`), ns.
pub const DRIVER_STAMP_WINDOW_NS: u64 = 1_000_000_000;

/// Reopen attempts of a device that stops delivering frames, and the wait between them.
pub const RECONNECT_ATTEMPTS: u32 = 10;
/// Wait between reopen attempts.
pub const RECONNECT_WAIT: Duration = Duration::from_millis(500);

/// The host's `CLOCK_MONOTONIC`, ns (the clock of every live timestamp).
pub fn host_monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always available on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the host monotonic time `t_ns`, waking early when a stop is requested.
pub(crate) fn sleep_until_ns(t_ns: u64, stop: &StopFlag) {
    loop {
        let now = host_monotonic_ns();
        if now >= t_ns || stop.is_set() {
            return;
        }
        std::thread::sleep(Duration::from_nanos((t_ns - now).min(20_000_000)));
    }
}

/// Errors opening or reading a camera.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The source does not exist or cannot be read.
    #[error("camera {source_name}: {reason}")]
    Open {
        /// The `--camera` argument.
        source_name: String,
        /// Why.
        reason: String,
    },
    /// A device stopped delivering frames and did not come back within the retries.
    #[error("camera {source_name}: no frame after {attempts} reopen attempts ({reason})")]
    Lost {
        /// The `--camera` argument.
        source_name: String,
        /// Reopen attempts made.
        attempts: u32,
        /// The last failure.
        reason: String,
    },
    /// This build has no OpenCV (`--no-default-features`): only image directories.
    #[error("camera {0}: video files, devices and GStreamer pipelines need the `opencv` feature")]
    NoVideoio(String),
}

/// What a `--camera` argument names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraSpec {
    /// A directory of images.
    ImageDir(PathBuf),
    /// A video file.
    VideoFile(PathBuf),
    /// A V4L2 device (`/dev/videoN`).
    Device(PathBuf),
    /// A GStreamer pipeline ending in `appsink` (`gst:PIPELINE`).
    Gstreamer(String),
}

impl CameraSpec {
    /// Classifies a `--camera` argument: `gst:` prefix, a `/dev/` path, a directory, else a
    /// video file.
    pub fn parse(arg: &str) -> Result<Self, CameraError> {
        let open = |reason: String| CameraError::Open {
            source_name: arg.to_string(),
            reason,
        };
        if let Some(p) = arg.strip_prefix("gst:") {
            if p.trim().is_empty() {
                return Err(open("empty GStreamer pipeline after `gst:`".into()));
            }
            return Ok(Self::Gstreamer(p.to_string()));
        }
        let path = PathBuf::from(arg);
        if arg.starts_with("/dev/") {
            return Ok(Self::Device(path));
        }
        if !path.exists() {
            return Err(open(
                "no such file or directory (expected /dev/videoN, a video file, gst:PIPELINE \
                 or an image directory)"
                    .into(),
            ));
        }
        if path.is_dir() {
            Ok(Self::ImageDir(path))
        } else {
            Ok(Self::VideoFile(path))
        }
    }

    /// Whether the source is a device that may come back after failing (reconnect).
    pub fn reconnects(&self) -> bool {
        matches!(self, Self::Device(_) | Self::Gstreamer(_))
    }
}

/// Where a frame's capture time came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StampSource {
    /// The camera driver's buffer timestamp (V4L2, `CLOCK_MONOTONIC`).
    Driver,
    /// The frame's position in a video file, released in real time from the first frame.
    FilePosition,
    /// The host's `CLOCK_MONOTONIC` when the frame was grabbed (or released at `--rate`).
    HostMonotonic,
}

/// One frame from a camera.
#[derive(Debug, Clone)]
pub struct Grabbed {
    /// 0-based index of the frame in the run.
    pub index: u64,
    /// 8-bit gray image.
    pub image: GrayImage,
    /// Capture time, host `CLOCK_MONOTONIC`, ns.
    pub t_ns: u64,
    /// Where `t_ns` came from.
    pub stamp: StampSource,
    /// Host time the frame was in memory, ns (`>= t_ns`): grab to here is the capture stage.
    pub grabbed_ns: u64,
    /// The image's file name (image directories).
    pub name: Option<String>,
}

/// A camera that delivers frames one by one (`Send`: `bench latency --source` runs it on the
/// pipeline's source thread).
pub trait FrameSource: Send {
    /// The next frame; `Ok(None)` at the end of a file or directory, or when `stop` is set.
    fn next_frame(&mut self, stop: &StopFlag) -> Result<Option<Grabbed>, CameraError>;
    /// Frames the source skipped (undecodable, wrong size), with why.
    fn skipped(&self) -> &[String];
    /// A line describing the source (kind, timestamps).
    fn describe(&self) -> String;
}

/// Opens a camera; `rate_hz` paces image directories (and video files when given).
pub fn open(
    spec: &CameraSpec,
    arg: &str,
    rate_hz: Option<f64>,
) -> Result<Box<dyn FrameSource>, CameraError> {
    match spec {
        CameraSpec::ImageDir(dir) => Ok(Box::new(ImageDirCamera::open(
            dir,
            rate_hz.unwrap_or(30.0),
        )?)),
        #[cfg(feature = "opencv")]
        _ => Ok(Box::new(videoio::VideoCamera::open(
            spec.clone(),
            arg,
            rate_hz,
        )?)),
        #[cfg(not(feature = "opencv"))]
        _ => Err(CameraError::NoVideoio(arg.to_string())),
    }
}

/// Image file extensions an image directory is read for.
const IMAGE_EXTENSIONS: [&str; 4] = ["png", "jpg", "jpeg", "pgm"];

/// The images of `dir`, in timestamp order when every stem is a number, else by name.
pub fn list_images(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        let ext_ok = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)));
        if ext_ok && path.is_file() {
            files.push(path);
        }
    }
    let number = |p: &PathBuf| -> Option<u128> { p.file_stem()?.to_str()?.parse().ok() };
    if !files.is_empty() && files.iter().all(|p| number(p).is_some()) {
        files.sort_by_key(|p| (number(p), p.clone()));
    } else {
        files.sort();
    }
    Ok(files)
}

/// Reads and decodes one image file to 8-bit gray through the detector's decoder (one file
/// size and pixel limit, truncated JPEGs refused); the error says why, the caller names the
/// file.
pub(crate) fn decode_image_file(path: &Path) -> Result<image::GrayImage, String> {
    let bytes = crate::limits::read_capped(path, crate::limits::MAX_IMAGE_FILE_BYTES, "image")
        .map_err(|e| e.to_string())?;
    crate::detect::decode_gray(&bytes)
}

/// A directory of images released at a fixed rate.
pub struct ImageDirCamera {
    dir: PathBuf,
    files: Vec<PathBuf>,
    next: usize,
    index: u64,
    period_ns: u64,
    start_ns: Option<u64>,
    size: Option<(u32, u32)>,
    skipped: Vec<String>,
}

impl ImageDirCamera {
    /// Lists the images of `dir`, released at `rate_hz`.
    pub fn open(dir: &Path, rate_hz: f64) -> Result<Self, CameraError> {
        let open = |reason: String| CameraError::Open {
            source_name: dir.display().to_string(),
            reason,
        };
        let (lo, hi) = crate::limits::RATE_RANGE_HZ;
        if !(rate_hz.is_finite() && (lo..=hi).contains(&rate_hz)) {
            return Err(open(format!("--rate {rate_hz} Hz must be in [{lo}, {hi}]")));
        }
        let files = list_images(dir).map_err(|e| open(e.to_string()))?;
        if files.is_empty() {
            return Err(open(format!(
                "no images ({}) in the directory",
                IMAGE_EXTENSIONS.join(", ")
            )));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            files,
            next: 0,
            index: 0,
            period_ns: (1e9 / rate_hz).round() as u64,
            start_ns: None,
            size: None,
            skipped: Vec::new(),
        })
    }
}

impl FrameSource for ImageDirCamera {
    fn next_frame(&mut self, stop: &StopFlag) -> Result<Option<Grabbed>, CameraError> {
        while self.next < self.files.len() {
            if stop.is_set() {
                return Ok(None);
            }
            let path = self.files[self.next].clone();
            self.next += 1;
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let img = decode_image_file(&path);
            let img = match img {
                Ok(i) => i,
                Err(reason) => {
                    self.skipped
                        .push(format!("{name}: {reason}; frame skipped"));
                    continue;
                }
            };
            match self.size {
                None => self.size = Some(img.dimensions()),
                Some(s) if s != img.dimensions() => {
                    self.skipped.push(format!(
                        "{name}: {}x{} but the first image is {}x{}; frame skipped",
                        img.width(),
                        img.height(),
                        s.0,
                        s.1
                    ));
                    continue;
                }
                Some(_) => {}
            }
            let start = *self.start_ns.get_or_insert_with(host_monotonic_ns);
            let due = start + self.index * self.period_ns;
            sleep_until_ns(due, stop);
            if stop.is_set() {
                return Ok(None);
            }
            let now = host_monotonic_ns();
            let g = Grabbed {
                index: self.index,
                image: img,
                // Captured at its slot; a late release shows as capture latency.
                t_ns: due,
                stamp: StampSource::HostMonotonic,
                grabbed_ns: now,
                name: Some(name),
            };
            self.index += 1;
            return Ok(Some(g));
        }
        Ok(None)
    }

    fn skipped(&self) -> &[String] {
        &self.skipped
    }

    fn describe(&self) -> String {
        format!(
            "image directory {} ({} images, released every {:.1} ms, stamped with their slot \
             on the host's monotonic clock)",
            self.dir.display(),
            self.files.len(),
            self.period_ns as f64 / 1e6
        )
    }
}

#[cfg(feature = "opencv")]
mod videoio {
    use super::*;
    use opencv::core::Mat;
    use opencv::prelude::*;
    use opencv::videoio as cv;

    /// A video file, V4L2 device or GStreamer pipeline through OpenCV's `VideoCapture`.
    pub struct VideoCamera {
        spec: CameraSpec,
        arg: String,
        cap: cv::VideoCapture,
        rate_hz: Option<f64>,
        index: u64,
        start: Option<(u64, f64)>,
        skipped: Vec<String>,
        reconnects: u32,
    }

    fn cv_open(spec: &CameraSpec) -> Result<cv::VideoCapture, String> {
        let (name, api) = match spec {
            CameraSpec::VideoFile(p) => (p.display().to_string(), cv::CAP_ANY),
            CameraSpec::Device(p) => (p.display().to_string(), cv::CAP_V4L2),
            CameraSpec::Gstreamer(s) => (s.clone(), cv::CAP_GSTREAMER),
            CameraSpec::ImageDir(p) => (p.display().to_string(), cv::CAP_ANY),
        };
        let cap = cv::VideoCapture::from_file(&name, api).map_err(|e| e.to_string())?;
        if !cap.is_opened().map_err(|e| e.to_string())? {
            return Err(match spec {
                CameraSpec::Gstreamer(_) => {
                    "OpenCV cannot open the pipeline (it must end in appsink, and OpenCV must \
                     be built with GStreamer)"
                        .into()
                }
                _ => "OpenCV cannot open it (not a video OpenCV decodes, or no such device)".into(),
            });
        }
        Ok(cap)
    }

    impl VideoCamera {
        pub(super) fn open(
            spec: CameraSpec,
            arg: &str,
            rate_hz: Option<f64>,
        ) -> Result<Self, CameraError> {
            if let Some(r) = rate_hz {
                let (lo, hi) = crate::limits::RATE_RANGE_HZ;
                if !(r.is_finite() && (lo..=hi).contains(&r)) {
                    return Err(CameraError::Open {
                        source_name: arg.into(),
                        reason: format!("--rate {r} Hz must be in [{lo}, {hi}]"),
                    });
                }
            }
            let cap = cv_open(&spec).map_err(|reason| CameraError::Open {
                source_name: arg.into(),
                reason,
            })?;
            Ok(Self {
                spec,
                arg: arg.into(),
                cap,
                rate_hz,
                index: 0,
                start: None,
                skipped: Vec::new(),
                reconnects: 0,
            })
        }

        fn to_gray(mat: &Mat) -> Result<GrayImage, String> {
            let mut gray = Mat::default();
            let src = match mat.channels() {
                1 => mat.try_clone().map_err(|e| e.to_string())?,
                3 => {
                    opencv::imgproc::cvt_color_def(mat, &mut gray, opencv::imgproc::COLOR_BGR2GRAY)
                        .map_err(|e| e.to_string())?;
                    gray
                }
                4 => {
                    opencv::imgproc::cvt_color_def(
                        mat,
                        &mut gray,
                        opencv::imgproc::COLOR_BGRA2GRAY,
                    )
                    .map_err(|e| e.to_string())?;
                    gray
                }
                c => return Err(format!("{c}-channel frames are not supported")),
            };
            let src = if src.is_continuous() {
                src
            } else {
                src.try_clone().map_err(|e| e.to_string())?
            };
            if src.depth() != opencv::core::CV_8U {
                return Err("frames must be 8-bit".into());
            }
            let (w, h) = (src.cols() as u32, src.rows() as u32);
            let bytes = src.data_bytes().map_err(|e| e.to_string())?.to_vec();
            GrayImage::from_raw(w, h, bytes).ok_or_else(|| "frame buffer size mismatch".into())
        }

        /// One read; `Err` for a failed read, `Ok(None)` at the end of a file.
        fn read(&mut self) -> Result<Option<(Mat, u64, f64)>, String> {
            let mut mat = Mat::default();
            let ok = self.cap.read(&mut mat).map_err(|e| e.to_string())?;
            let now = host_monotonic_ns();
            if !ok || mat.empty() {
                return match self.spec {
                    CameraSpec::VideoFile(_) => Ok(None),
                    _ => Err("the device delivered no frame".into()),
                };
            }
            let pos_ms = self.cap.get(cv::CAP_PROP_POS_MSEC).unwrap_or(-1.0);
            Ok(Some((mat, now, pos_ms)))
        }
    }

    impl FrameSource for VideoCamera {
        fn next_frame(&mut self, stop: &StopFlag) -> Result<Option<Grabbed>, CameraError> {
            loop {
                if stop.is_set() {
                    return Ok(None);
                }
                let (mat, now, pos_ms) = match self.read() {
                    Ok(Some(x)) => x,
                    Ok(None) => return Ok(None),
                    Err(reason) if self.spec.reconnects() => {
                        let mut last = reason;
                        let mut back = false;
                        for attempt in 1..=RECONNECT_ATTEMPTS {
                            if stop.is_set() {
                                return Ok(None);
                            }
                            eprintln!(
                                "camera {}: {last}; reopening ({attempt}/{RECONNECT_ATTEMPTS})",
                                self.arg
                            );
                            std::thread::sleep(RECONNECT_WAIT);
                            match cv_open(&self.spec) {
                                Ok(c) => {
                                    self.cap = c;
                                    self.reconnects += 1;
                                    back = true;
                                    break;
                                }
                                Err(e) => last = e,
                            }
                        }
                        if !back {
                            return Err(CameraError::Lost {
                                source_name: self.arg.clone(),
                                attempts: RECONNECT_ATTEMPTS,
                                reason: last,
                            });
                        }
                        continue;
                    }
                    Err(reason) => {
                        return Err(CameraError::Open {
                            source_name: self.arg.clone(),
                            reason,
                        })
                    }
                };
                let image = match Self::to_gray(&mat) {
                    Ok(i) => i,
                    Err(r) => {
                        self.skipped
                            .push(format!("frame {}: {r}; skipped", self.index));
                        continue;
                    }
                };
                let (t_ns, stamp) = match &self.spec {
                    CameraSpec::VideoFile(_) => {
                        let (t0, p0) = *self.start.get_or_insert((now, pos_ms.max(0.0)));
                        let offset_ns = match self.rate_hz {
                            Some(r) => (self.index as f64 * 1e9 / r) as u64,
                            None if pos_ms >= p0 => ((pos_ms - p0) * 1e6) as u64,
                            None => 0,
                        };
                        let due = t0 + offset_ns;
                        sleep_until_ns(due, stop);
                        (due, StampSource::FilePosition)
                    }
                    CameraSpec::Device(_) => {
                        let drv = (pos_ms * 1e6) as u64;
                        if pos_ms > 0.0 && drv <= now && now - drv < DRIVER_STAMP_WINDOW_NS {
                            (drv, StampSource::Driver)
                        } else {
                            (now, StampSource::HostMonotonic)
                        }
                    }
                    _ => (now, StampSource::HostMonotonic),
                };
                let g = Grabbed {
                    index: self.index,
                    image,
                    t_ns,
                    stamp,
                    grabbed_ns: host_monotonic_ns().max(t_ns),
                    name: None,
                };
                self.index += 1;
                return Ok(Some(g));
            }
        }

        fn skipped(&self) -> &[String] {
            &self.skipped
        }

        fn describe(&self) -> String {
            match &self.spec {
                CameraSpec::VideoFile(p) => format!(
                    "video file {} (released {}, stamped on the host's monotonic clock at \
                     release)",
                    p.display(),
                    match self.rate_hz {
                        Some(r) => format!("at {r} Hz"),
                        None => "at its recorded frame times".into(),
                    }
                ),
                CameraSpec::Device(p) => format!(
                    "V4L2 device {} (driver timestamps when on CLOCK_MONOTONIC, else the \
                     host's clock at grab; {} reconnects)",
                    p.display(),
                    self.reconnects
                ),
                CameraSpec::Gstreamer(s) => {
                    format!("GStreamer pipeline `{s}` (host's monotonic clock at grab)")
                }
                CameraSpec::ImageDir(p) => p.display().to_string(),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numeric_names_sort_as_numbers_else_by_name() {
        let d = tempdir();
        for n in ["100.png", "20.png", "3.png"] {
            GrayImage::new(8, 8).save(d.join(n)).unwrap();
        }
        let names: Vec<_> = list_images(&d)
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["3.png", "20.png", "100.png"]);
        GrayImage::new(8, 8).save(d.join("a.png")).unwrap();
        let names: Vec<_> = list_images(&d)
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["100.png", "20.png", "3.png", "a.png"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn image_dir_releases_at_rate_and_skips_bad_frames() {
        let d = tempdir();
        GrayImage::new(8, 8).save(d.join("1.png")).unwrap();
        std::fs::write(d.join("2.png"), b"not a png").unwrap();
        GrayImage::new(16, 8).save(d.join("3.png")).unwrap();
        GrayImage::new(8, 8).save(d.join("4.png")).unwrap();
        let mut cam = ImageDirCamera::open(&d, 100.0).unwrap();
        let stop = StopFlag::never();
        let a = cam.next_frame(&stop).unwrap().unwrap();
        let b = cam.next_frame(&stop).unwrap().unwrap();
        assert!(cam.next_frame(&stop).unwrap().is_none());
        assert_eq!((a.index, b.index), (0, 1));
        assert_eq!(b.name.as_deref(), Some("4.png"));
        // Released one period apart on the host clock (stamped at the slot).
        assert_eq!(b.t_ns - a.t_ns, 10_000_000);
        assert_eq!(cam.skipped().len(), 2, "{:?}", cam.skipped());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn spec_classification() {
        assert_eq!(
            CameraSpec::parse("gst:videotestsrc ! appsink").unwrap(),
            CameraSpec::Gstreamer("videotestsrc ! appsink".into())
        );
        assert!(matches!(
            CameraSpec::parse("/dev/video7").unwrap(),
            CameraSpec::Device(_)
        ));
        let e = CameraSpec::parse("/nonexistent/x.mp4")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no such file"), "{e}");
    }

    fn tempdir() -> PathBuf {
        let d = std::env::temp_dir().join(format!(
            "tagloop-live-cam-{}-{}",
            std::process::id(),
            host_monotonic_ns()
        ));
        std::fs::create_dir_all(&d).unwrap();
        d
    }
}
