//! Camera calibration files in the formats users have: EuRoC `sensor.yaml`, Kalibr
//! `camchain.yaml`, ROS `camera_info` YAML and OpenCV `FileStorage` YAML. Each becomes a
//! [`CameraSensor`] (the EuRoC description every other tagloop command reads), with errors
//! that name the file, the field and, where the parser knows it, the line.
//!
//! - **EuRoC** (`sensor_type: camera`): read by [`crate::dataset::read::parse_camera_sensor`].
//! - **Kalibr** (`cam0:` with `intrinsics`, `distortion_coeffs`, `resolution`): `pinhole`
//!   with `radtan` (or `none`) distortion; `T_cam_imu`, when present, maps IMU coordinates
//!   into the camera's, and the IMU axes are taken as the body's (front, right, down, the
//!   flight controller's).
//! - **ROS `camera_info`** (`image_width`, `camera_matrix: {rows, cols, data}`,
//!   `distortion_model: plumb_bob`) and **OpenCV** (`%YAML:1.0`, `camera_matrix:
//!   !!opencv-matrix`): intrinsics from the 3x3 matrix, distortion `k1, k2, p1, p2[, k3]`.
//!   Neither carries the mounting: the camera gets the nominal downward mount (image x =
//!   body right, image y = body back).
//!
//! The camera model holds radial-tangential `k1, k2, p1, p2`. A file's `k3` (and any higher
//! coefficient) is accepted only while its largest displacement inside the image is below
//! [`MAX_DROPPED_DISTORTION_PX`]; otherwise the field is refused.

use crate::camera::{Camera, Distortion, Intrinsics, Mount};
use crate::dataset::yaml::{self, Entry, Yaml};
use crate::dataset::{CameraSensor, DatasetError};
use nalgebra::{Matrix3, Vector3};
use std::path::Path;

/// Largest image displacement, px, of the distortion terms the camera model does not hold
/// (`k3` and up) that a calibration may carry and still be read: a tenth of a pixel, below
/// the detector's corner noise.
pub const MAX_DROPPED_DISTORTION_PX: f64 = 0.1;

/// The format a calibration file was read as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CalibFormat {
    /// EuRoC / ASL `sensor.yaml`.
    Euroc,
    /// Kalibr `camchain.yaml` (its `cam0`).
    Kalibr,
    /// ROS `camera_info` YAML (`camera_calibration`'s output).
    RosCameraInfo,
    /// OpenCV `FileStorage` YAML (`calibrateCamera` samples' output).
    Opencv,
}

impl CalibFormat {
    /// The name printed in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Euroc => "euroc",
            Self::Kalibr => "kalibr",
            Self::RosCameraInfo => "ros-camera-info",
            Self::Opencv => "opencv",
        }
    }
}

/// A calibration read from a file.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The camera as EuRoC describes it (resolution, intrinsics, distortion, `T_BS`).
    pub sensor: CameraSensor,
    /// The format the file was read as.
    pub format: CalibFormat,
    /// What was assumed or dropped (the nominal mount, a small `k3`).
    pub notes: Vec<String>,
}

impl Calibration {
    /// The camera model.
    pub fn camera(&self) -> Camera {
        self.sensor.camera()
    }

    /// Checks the calibration against a frame of `width x height` px; the error names the
    /// file's resolution field.
    pub fn check_frame_size(
        &self,
        path: &Path,
        width: u32,
        height: u32,
    ) -> Result<(), DatasetError> {
        let [w, h] = self.sensor.resolution;
        if [w, h] == [width, height] {
            return Ok(());
        }
        let field = match self.format {
            CalibFormat::Euroc | CalibFormat::Kalibr => "resolution",
            CalibFormat::RosCameraInfo | CalibFormat::Opencv => "image_width, image_height",
        };
        Err(DatasetError::Field {
            path: path.to_path_buf(),
            field: field.into(),
            reason: format!(
                "the calibration is for {w}x{h} px but the camera delivers {width}x{height} px"
            ),
        })
    }
}

fn missing(path: &Path, field: &str) -> DatasetError {
    DatasetError::MissingField {
        path: path.to_path_buf(),
        field: field.to_string(),
    }
}

fn bad(path: &Path, field: &str, line: usize, reason: impl std::fmt::Display) -> DatasetError {
    DatasetError::Field {
        path: path.to_path_buf(),
        field: field.to_string(),
        reason: format!("line {line}: {reason}"),
    }
}

/// Typed fields of one mapping; `prefix` is the field path of the mapping (`cam0.`).
struct Map<'a> {
    path: &'a Path,
    map: &'a [Entry],
    prefix: &'a str,
}

impl<'a> Map<'a> {
    fn name(&self, field: &str) -> String {
        format!("{}{field}", self.prefix)
    }
    fn entry(&self, field: &str) -> Result<&'a Entry, DatasetError> {
        yaml::get(self.map, field).ok_or_else(|| missing(self.path, &self.name(field)))
    }
    fn get<T>(
        &self,
        field: &str,
        conv: impl Fn(&'a Yaml) -> Result<T, String>,
    ) -> Result<T, DatasetError> {
        let e = self.entry(field)?;
        conv(&e.value).map_err(|r| bad(self.path, &self.name(field), e.line, r))
    }
    fn has(&self, field: &str) -> bool {
        yaml::get(self.map, field).is_some()
    }
    fn err(&self, field: &str, reason: impl std::fmt::Display) -> DatasetError {
        let line = yaml::get(self.map, field).map_or(0, |e| e.line);
        bad(self.path, &self.name(field), line, reason)
    }
}

/// A sequence of numbers of any length.
fn numbers(v: &Yaml) -> Result<Vec<f64>, String> {
    match v {
        Yaml::Seq(items) => items
            .iter()
            .enumerate()
            .map(|(i, x)| yaml::as_f64(x).map_err(|e| format!("element {i}: {e}")))
            .collect(),
        _ => Err("expected a sequence of numbers".into()),
    }
}

/// The `data` of a `{rows, cols, data}` matrix (ROS and OpenCV), row-major, with its shape.
fn matrix(v: &Yaml) -> Result<(usize, usize, Vec<f64>), String> {
    let Yaml::Map(m) = v else {
        return Err("expected a mapping with rows, cols, data".into());
    };
    let dim = |k: &str| -> Result<usize, String> {
        let e = yaml::get(m, k).ok_or_else(|| format!("missing `{k}`"))?;
        yaml::as_u32(&e.value)
            .map(|n| n as usize)
            .map_err(|r| format!("`{k}`: {r}"))
    };
    let (rows, cols) = (dim("rows")?, dim("cols")?);
    let data = yaml::get(m, "data").ok_or("missing `data`")?;
    let d = numbers(&data.value).map_err(|r| format!("`data`: {r}"))?;
    if d.len() != rows * cols {
        return Err(format!(
            "`data` holds {} numbers for a {rows}x{cols} matrix",
            d.len()
        ));
    }
    Ok((rows, cols, d))
}

/// Kalibr's `T_cam_imu`: four rows `[a, b, c, d]`, as a block or flow sequence.
fn kalibr_matrix4(v: &Yaml) -> Result<[[f64; 4]; 4], String> {
    let Yaml::Seq(rows) = v else {
        return Err("expected four rows of four numbers".into());
    };
    if rows.len() != 4 {
        return Err(format!("expected 4 rows, got {}", rows.len()));
    }
    let mut out = [[0.0; 4]; 4];
    for (i, r) in rows.iter().enumerate() {
        out[i] = yaml::as_f64_array::<4>(r).map_err(|e| format!("row {i}: {e}"))?;
    }
    Ok(out)
}

fn side(v: f64, what: &str) -> Result<u32, String> {
    let max = crate::limits::MAX_IMAGE_SIDE_PX;
    if v.fract() == 0.0 && v >= 1.0 && v <= max as f64 {
        Ok(v as u32)
    } else {
        Err(format!(
            "{what}: expected an integer in [1, {max}], got {v}"
        ))
    }
}

/// `T_BS` of a camera whose body-to-camera rotation and optical centre are given.
fn t_bs_of(camera_from_body: &Matrix3<f64>, offset_b: &Vector3<f64>) -> [[f64; 4]; 4] {
    let r_bs = camera_from_body.transpose();
    let mut t = [[0.0; 4]; 4];
    for (i, row) in t.iter_mut().enumerate().take(3) {
        for (j, v) in row.iter_mut().enumerate().take(3) {
            *v = r_bs[(i, j)];
        }
        row[3] = offset_b[i];
    }
    t[3][3] = 1.0;
    t
}

/// The largest displacement, px, that the radial terms `k3` (r^6), `k4`.. of OpenCV's
/// rational model would add at the image's farthest corner; the coefficients beyond the
/// fifth are bounded by their sum of magnitudes at that radius.
fn dropped_distortion_px(k: &Intrinsics, extra: &[f64]) -> f64 {
    let corners = [
        (0.0, 0.0),
        (k.width as f64 - 1.0, 0.0),
        (0.0, k.height as f64 - 1.0),
        (k.width as f64 - 1.0, k.height as f64 - 1.0),
    ];
    let r_max = corners
        .iter()
        .map(|(u, v)| ((u - k.cx) / k.fx).hypot((v - k.cy) / k.fy))
        .fold(0.0, f64::max);
    let f = k.fx.max(k.fy);
    let k3 = extra.first().copied().unwrap_or(0.0);
    let rest: f64 = extra.iter().skip(1).map(|c| c.abs()).sum();
    f * r_max * (k3.abs() * r_max.powi(6) + rest * r_max.powi(2))
}

/// Reads a calibration file in any of the four formats. `rate_hz` is the frame rate the
/// description carries when the file has none (all but EuRoC).
pub fn read_calibration(path: &Path, rate_hz: f64) -> Result<Calibration, DatasetError> {
    let bytes = crate::limits::read_capped(path, crate::limits::MAX_TEXT_FILE_BYTES, "YAML")?;
    let text = String::from_utf8(bytes).map_err(|_| DatasetError::Yaml {
        path: path.to_path_buf(),
        line: 0,
        message: "not UTF-8 text".into(),
    })?;
    parse_calibration(&text, path, rate_hz)
}

/// [`read_calibration`] on the file's text (`path` names it in errors).
pub fn parse_calibration(
    text: &str,
    path: &Path,
    rate_hz: f64,
) -> Result<Calibration, DatasetError> {
    let map = yaml::parse(text).map_err(|e| DatasetError::Yaml {
        path: path.to_path_buf(),
        line: e.line,
        message: e.message,
    })?;
    let top = Map {
        path,
        map: &map,
        prefix: "",
    };
    if top.has("sensor_type") {
        let sensor = crate::dataset::read::parse_camera_sensor(text, path)?;
        return Ok(Calibration {
            sensor,
            format: CalibFormat::Euroc,
            notes: Vec::new(),
        });
    }
    if let Some(cam0) = yaml::get(&map, "cam0") {
        let Yaml::Map(m) = &cam0.value else {
            return Err(bad(path, "cam0", cam0.line, "expected a mapping"));
        };
        return kalibr(
            &Map {
                path,
                map: m,
                prefix: "cam0.",
            },
            rate_hz,
        );
    }
    if top.has("camera_matrix") || top.has("image_width") {
        let ros = top.has("distortion_model") || top.has("camera_name");
        let format = if ros {
            CalibFormat::RosCameraInfo
        } else {
            CalibFormat::Opencv
        };
        return matrix_format(&top, format, rate_hz);
    }
    Err(DatasetError::Field {
        path: path.to_path_buf(),
        field: "(top level)".into(),
        reason: "not a camera calibration this reader knows: expected EuRoC `sensor_type`, \
                 Kalibr `cam0`, or ROS / OpenCV `camera_matrix` and `image_width`"
            .into(),
    })
}

fn finish(
    m: &Map<'_>,
    format: CalibFormat,
    k: Intrinsics,
    coeffs: &[f64],
    coeffs_field: &str,
    extrinsic: Option<(Matrix3<f64>, Vector3<f64>)>,
    rate_hz: f64,
) -> Result<Calibration, DatasetError> {
    let mut notes = Vec::new();
    if !(coeffs.is_empty() || coeffs.len() >= 4) {
        return Err(m.err(
            coeffs_field,
            format!(
                "expected k1, k2, p1, p2 (and optionally k3 and more), got {} numbers",
                coeffs.len()
            ),
        ));
    }
    let c = |i: usize| coeffs.get(i).copied().unwrap_or(0.0);
    let extra = coeffs.get(4..).unwrap_or(&[]);
    if extra.iter().any(|&x| x != 0.0) {
        let px = dropped_distortion_px(&k, extra);
        if px > MAX_DROPPED_DISTORTION_PX {
            return Err(m.err(
                coeffs_field,
                format!(
                    "k3 and higher terms {extra:?} move a corner pixel by {px:.2} px; the \
                     camera model holds k1, k2, p1, p2 only (at most \
                     {MAX_DROPPED_DISTORTION_PX} px may be dropped): recalibrate with k3 = 0"
                ),
            ));
        }
        notes.push(format!(
            "{}{coeffs_field}: k3 and higher dropped ({px:.3} px at the corners)",
            m.prefix
        ));
    }
    let distortion = Distortion {
        k1: c(0),
        k2: c(1),
        p1: c(2),
        p2: c(3),
    };
    let (r, offset) = match extrinsic {
        Some(e) => e,
        None => {
            notes.push("no extrinsics in the file: nominal downward mount".into());
            let cam = Camera::new(k, distortion, &Mount::default());
            (cam.camera_from_body, cam.offset_b)
        }
    };
    let sensor = CameraSensor {
        comment: format!("read from a {} calibration", format.name()),
        t_bs: t_bs_of(&r, &offset),
        rate_hz,
        resolution: [k.width, k.height],
        intrinsics: [k.fx, k.fy, k.cx, k.cy],
        distortion_coefficients: [distortion.k1, distortion.k2, distortion.p1, distortion.p2],
    };
    sensor.check().map_err(|(f, reason)| DatasetError::Field {
        path: m.path.to_path_buf(),
        field: f.to_string(),
        reason,
    })?;
    Ok(Calibration {
        sensor,
        format,
        notes,
    })
}

fn intrinsics(
    m: &Map<'_>,
    field: &str,
    [w, h]: [u32; 2],
    [fx, fy, cx, cy]: [f64; 4],
) -> Result<Intrinsics, DatasetError> {
    if !(fx > 0.0 && fy > 0.0) {
        return Err(m.err(
            field,
            format!("focal lengths must be > 0, got fx {fx}, fy {fy}"),
        ));
    }
    let inside = |c: f64, n: u32| c >= -0.5 && c <= n as f64 - 0.5;
    if !(inside(cx, w) && inside(cy, h)) {
        return Err(m.err(
            field,
            format!("principal point ({cx}, {cy}) lies outside the {w}x{h} image"),
        ));
    }
    Ok(Intrinsics {
        width: w,
        height: h,
        fx,
        fy,
        cx,
        cy,
    })
}

fn kalibr(m: &Map<'_>, rate_hz: f64) -> Result<Calibration, DatasetError> {
    let model = m.get("camera_model", |v| yaml::as_str(v).map(str::to_string))?;
    if model != "pinhole" {
        return Err(m.err(
            "camera_model",
            format!("`{model}` is not supported (expected pinhole)"),
        ));
    }
    let res: [f64; 2] = m.get("resolution", yaml::as_f64_array)?;
    let size = [
        side(res[0], "width").map_err(|r| m.err("resolution", r))?,
        side(res[1], "height").map_err(|r| m.err("resolution", r))?,
    ];
    let k = intrinsics(
        m,
        "intrinsics",
        size,
        m.get("intrinsics", yaml::as_f64_array)?,
    )?;
    let dist_model = m.get("distortion_model", |v| yaml::as_str(v).map(str::to_string))?;
    let coeffs = match dist_model.as_str() {
        "radtan" => m.get("distortion_coeffs", numbers)?,
        "none" => Vec::new(),
        other => {
            return Err(m.err(
                "distortion_model",
                format!("`{other}` is not supported (expected radtan or none)"),
            ))
        }
    };
    let extrinsic = if m.has("T_cam_imu") {
        let t = m.get("T_cam_imu", kalibr_matrix4)?;
        // T_cam_imu maps IMU (body) coordinates into the camera's: p_c = R p_b + t, so the
        // optical centre in the body is -R^T t.
        let r = Matrix3::from_fn(|i, j| t[i][j]);
        let tr = Vector3::new(t[0][3], t[1][3], t[2][3]);
        let e = (r * r.transpose() - Matrix3::identity()).abs().max();
        if e > 1e-4 || (r.determinant() - 1.0).abs() > 1e-4 || t[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(m.err(
                "T_cam_imu",
                format!(
                    "not a rigid transform (|R R^T - I| = {e:.2e}, last row {:?})",
                    t[3]
                ),
            ));
        }
        Some((r, -(r.transpose() * tr)))
    } else {
        None
    };
    finish(
        m,
        CalibFormat::Kalibr,
        k,
        &coeffs,
        "distortion_coeffs",
        extrinsic,
        rate_hz,
    )
}

fn matrix_format(
    m: &Map<'_>,
    format: CalibFormat,
    rate_hz: f64,
) -> Result<Calibration, DatasetError> {
    let w = m.get("image_width", yaml::as_f64)?;
    let h = m.get("image_height", yaml::as_f64)?;
    let size = [
        side(w, "width").map_err(|r| m.err("image_width", r))?,
        side(h, "height").map_err(|r| m.err("image_height", r))?,
    ];
    let (rows, cols, kd) = m.get("camera_matrix", matrix)?;
    if (rows, cols) != (3, 3) {
        return Err(m.err("camera_matrix", format!("expected 3x3, got {rows}x{cols}")));
    }
    if kd[1] != 0.0 || kd[3] != 0.0 || kd[6] != 0.0 || kd[7] != 0.0 || kd[8] != 1.0 {
        return Err(m.err(
            "camera_matrix",
            format!("expected [fx, 0, cx; 0, fy, cy; 0, 0, 1] (no skew), got {kd:?}"),
        ));
    }
    let k = intrinsics(m, "camera_matrix", size, [kd[0], kd[4], kd[2], kd[5]])?;
    if format == CalibFormat::RosCameraInfo && m.has("distortion_model") {
        let dm = m.get("distortion_model", |v| yaml::as_str(v).map(str::to_string))?;
        if dm != "plumb_bob" && dm != "rational_polynomial" {
            return Err(m.err(
                "distortion_model",
                format!("`{dm}` is not supported (expected plumb_bob)"),
            ));
        }
    }
    let field = "distortion_coefficients";
    let coeffs = if m.has(field) {
        let (r, c, d) = m.get(field, matrix)?;
        if r != 1 && c != 1 {
            return Err(m.err(field, format!("expected a vector, got {r}x{c}")));
        }
        d
    } else {
        Vec::new()
    };
    finish(m, format, k, &coeffs, field, None, rate_hz)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROS: &str = "image_width: 640
image_height: 480
camera_name: downward
camera_matrix:
  rows: 3
  cols: 3
  data: [500.0, 0.0, 319.5, 0.0, 501.0, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.1, 0.01, 0.001, -0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
";

    const OPENCV: &str = "%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0.05, -0.01, 0., 0., 1.0e-6 ]
";

    const KALIBR: &str = "cam0:
  camera_model: pinhole
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  distortion_model: radtan
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
  T_cam_imu:
  - [0.0, 1.0, 0.0, 0.0]
  - [-1.0, 0.0, 0.0, 0.05]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
";

    fn p() -> &'static Path {
        Path::new("calib.yaml")
    }

    #[test]
    fn ros_camera_info() {
        let c = parse_calibration(ROS, p(), 30.0).unwrap();
        assert_eq!(c.format, CalibFormat::RosCameraInfo);
        assert_eq!(c.sensor.resolution, [640, 480]);
        assert_eq!(c.sensor.intrinsics, [500.0, 501.0, 319.5, 239.5]);
        assert_eq!(
            c.sensor.distortion_coefficients,
            [-0.1, 0.01, 0.001, -0.002]
        );
        // Nominal mount: the same rotation as the shipped camera's.
        let nominal = Camera::new(c.camera().k, c.camera().distortion, &Mount::default());
        assert!(
            (c.camera().camera_from_body - nominal.camera_from_body)
                .abs()
                .max()
                < 1e-12
        );
    }

    #[test]
    fn opencv_file_storage_small_k3_is_dropped_with_a_note() {
        let c = parse_calibration(OPENCV, p(), 30.0).unwrap();
        assert_eq!(c.format, CalibFormat::Opencv);
        assert_eq!(c.sensor.intrinsics, [500.0, 500.0, 320.0, 240.0]);
        assert!(c.notes.iter().any(|n| n.contains("k3")), "{:?}", c.notes);
        let big = OPENCV.replace("1.0e-6", "0.2");
        let e = parse_calibration(&big, p(), 30.0).unwrap_err().to_string();
        assert!(
            e.contains("distortion_coefficients") && e.contains("k3"),
            "{e}"
        );
    }

    #[test]
    fn kalibr_camchain_with_extrinsics() {
        let c = parse_calibration(KALIBR, p(), 20.0).unwrap();
        assert_eq!(c.format, CalibFormat::Kalibr);
        assert_eq!(c.sensor.resolution, [752, 480]);
        assert_eq!(c.sensor.rate_hz, 20.0);
        let cam = c.camera();
        // p_c = R p_b + t; the optical centre p_b = -R^T t maps to the camera origin.
        let o = cam.point_in_camera(&cam.offset_b);
        assert!(o.norm() < 1e-12);
        assert!((cam.offset_b - Vector3::new(0.05, 0.0, 0.0)).norm() < 1e-12);
        // Camera x = body y: a point to the body's right is at +x in the camera.
        let pc = cam.point_in_camera(&(cam.offset_b + Vector3::new(0.0, 1.0, 2.0)));
        assert!((pc - Vector3::new(1.0, 0.0, 2.0)).norm() < 1e-12);
    }

    #[test]
    fn euroc_sensor_yaml_round_trips() {
        let cam = Camera::ideal(Intrinsics {
            width: 320,
            height: 240,
            fx: 300.0,
            fy: 300.0,
            cx: 159.5,
            cy: 119.5,
        });
        let s = CameraSensor::from_camera(&cam, 30.0, "test");
        let text = crate::dataset::write::camera_yaml(&s);
        let c = parse_calibration(&text, p(), 99.0).unwrap();
        assert_eq!(c.format, CalibFormat::Euroc);
        assert_eq!(c.sensor, s);
    }

    #[test]
    fn errors_name_the_field() {
        let no_k = ROS.replace("camera_matrix:", "camera_matrixx:");
        let e = parse_calibration(&no_k, p(), 30.0).unwrap_err().to_string();
        assert!(e.contains("camera_matrix"), "{e}");
        let bad_rows = KALIBR.replace("resolution: [752, 480]", "resolution: [752]");
        let e = parse_calibration(&bad_rows, p(), 30.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cam0.resolution"), "{e}");
        let outside = ROS.replace("319.5, 0.0, 501.0", "919.5, 0.0, 501.0");
        let e = parse_calibration(&outside, p(), 30.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera_matrix") && e.contains("outside"), "{e}");
        let e = parse_calibration("foo: 1\n", p(), 30.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a camera calibration"), "{e}");
    }

    #[test]
    fn frame_size_is_checked() {
        let c = parse_calibration(ROS, p(), 30.0).unwrap();
        assert!(c.check_frame_size(p(), 640, 480).is_ok());
        let e = c.check_frame_size(p(), 320, 240).unwrap_err().to_string();
        assert!(e.contains("image_width") && e.contains("320x240"), "{e}");
    }
}
