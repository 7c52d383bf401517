//! The sequence format: file paths, CSV headers and the plain record types shared by the
//! writer and the reader. `datasets/README.md` is the field-by-field description; the
//! constants here are its single source of truth in code.
//!
//! Conventions: world frame NED (`R` in EuRoC's names), body frame Beard's (x nose, y right,
//! z belly; `S` in EuRoC's names for the ground truth, `B` in `T_BS`), quaternions
//! body-to-world with the scalar first (`w, x, y, z`, EuRoC's order), timestamps integer
//! nanoseconds, pixels in OpenCV's convention (`(0, 0)` = centre of the top-left pixel).

use crate::camera::{Camera, Distortion, Intrinsics};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// `format_version` written to `dataset.yaml`; the reader accepts versions up to this one.
pub const FORMAT_VERSION: u32 = 1;

/// File paths relative to the sequence root.
pub mod paths {
    /// The sequence description (`DatasetMeta`).
    pub const DATASET_YAML: &str = "dataset.yaml";
    /// Camera frame index: timestamp and image file name per frame.
    pub const CAM0_CSV: &str = "mav0/cam0/data.csv";
    /// Directory of the camera images.
    pub const CAM0_DATA: &str = "mav0/cam0/data";
    /// Camera description (`CameraSensor`).
    pub const CAM0_SENSOR: &str = "mav0/cam0/sensor.yaml";
    /// Renderer's per-frame tag truth (`TagTruthRecord` rows).
    pub const CAM0_TAGS: &str = "mav0/cam0/tags.csv";
    /// IMU samples (`ImuRecord` rows).
    pub const IMU0_CSV: &str = "mav0/imu0/data.csv";
    /// IMU description (`ImuSensor`).
    pub const IMU0_SENSOR: &str = "mav0/imu0/sensor.yaml";
    /// Altimeter samples (`AltimeterRecord` rows).
    pub const ALTIMETER0_CSV: &str = "mav0/altimeter0/data.csv";
    /// Ground-truth body state (`GroundTruthRecord` rows).
    pub const GROUND_TRUTH_CSV: &str = "mav0/state_groundtruth_estimate0/data.csv";
    /// Ground-robot state (`TargetRecord` rows).
    pub const TARGET0_CSV: &str = "mav0/target0/data.csv";
}

/// CSV header lines as written (EuRoC spelling; the ground-truth header has spaces after the
/// commas, exactly as in the EuRoC files, the others do not).
pub mod headers {
    /// Header of `cam0/data.csv`.
    pub const CAM0: &str = "#timestamp [ns],filename";
    /// Header of `imu0/data.csv`.
    pub const IMU0: &str = "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]";
    /// Header of `altimeter0/data.csv`.
    pub const ALTIMETER0: &str = "#timestamp [ns],range [m]";
    /// Header of `state_groundtruth_estimate0/data.csv` (spaces after the commas, as in EuRoC).
    pub const GROUND_TRUTH: &str = "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]";
    /// Header of `target0/data.csv`.
    pub const TARGET0: &str =
        "#timestamp [ns],p_n [m],p_e [m],p_d [m],psi [rad],v [m s^-1],u1 [m s^-2],u2 [rad s^-1]";
    /// Header of `cam0/tags.csv`.
    pub const TAGS: &str = "#timestamp [ns],id,c0_x,c0_y,c1_x,c1_y,c2_x,c2_y,c3_x,c3_y,center_x,center_y,size_px,heading_rad,visible";
}

/// Column names of a header line, normalised for comparison: leading `#` dropped, each name
/// trimmed, its `[unit]` suffix removed, lower-cased. So `#timestamp [ns]`, `#timestamp` and
/// `# Timestamp` all read as `timestamp`.
pub(crate) fn header_names(header: &str) -> Vec<String> {
    let h = header.trim().trim_start_matches('#');
    h.split(',')
        .map(|c| {
            let name = match c.find('[') {
                Some(i) => &c[..i],
                None => c,
            };
            name.trim().to_ascii_lowercase()
        })
        .collect()
}

/// Seconds to integer nanoseconds (rounded to the nearest). `None` for negative, non-finite or
/// out-of-range times.
pub fn ns_from_s(t_s: f64) -> Option<u64> {
    let ns = (t_s * 1e9).round();
    (ns.is_finite() && ns >= 0.0 && ns < u64::MAX as f64).then_some(ns as u64)
}

/// Integer nanoseconds to seconds.
pub(crate) fn s_from_ns(t_ns: u64) -> f64 {
    t_ns as f64 * 1e-9
}

/// Formats a float so that parsing it back gives the same bits: Rust's shortest round-trip
/// representation, in positional notation for ordinary magnitudes and in exponent notation
/// for very small or large ones (Rust's `Display` never uses an exponent).
pub fn fmt_f64(x: f64) -> String {
    let a = x.abs();
    if x == 0.0 || !x.is_finite() || (1e-5..1e15).contains(&a) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// `dataset.yaml`: what a tagloop sequence records about itself. Absent from third-party
/// (EuRoC) sequences, where the caller must supply the tag geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Format version of the sequence's files (at most `FORMAT_VERSION`).
    pub format_version: u32,
    /// Always `NED` for tagloop sequences.
    pub world_frame: String,
    /// AprilTag family of the tag on the plate, e.g. `tag36h11`.
    pub tag_family: String,
    /// Id of the main tag on the plate.
    pub tag_id: u32,
    /// Edge of the tag's black border, m.
    pub tag_size_m: f64,
    /// Height of the robot's top plate (the tag plane) above the ground, m.
    pub plate_height_m: f64,
    /// Gravity of the simulation that generated the sequence, m/s^2.
    pub gravity_mps2: f64,
    /// The plate's other tags (a landing pad's nested tag): written as `extra_tags`, one
    /// `[id, size_m, forward_m, right_m]` per tag; empty for a plate with one tag.
    pub extra_tags: Vec<crate::camera::PlateTag>,
    /// Free text: generator, scenario, seed.
    pub comment: String,
}

impl DatasetMeta {
    /// Every tag on the plate, the main one (centred) first.
    pub fn plate_tags(&self) -> Vec<crate::camera::PlateTag> {
        std::iter::once(crate::camera::PlateTag {
            id: self.tag_id,
            size_m: self.tag_size_m,
            offset_m: [0.0, 0.0],
        })
        .chain(self.extra_tags.iter().copied())
        .collect()
    }
}

/// `mav0/cam0/sensor.yaml` (EuRoC's camera fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraSensor {
    /// Free text (EuRoC's `comment` field).
    pub comment: String,
    /// `T_BS`: sensor (camera) to body, row-major 4x4: `p_B = R_BS p_S + t_BS`.
    pub t_bs: [[f64; 4]; 4],
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// `[W, H]`, pixels.
    pub resolution: [u32; 2],
    /// `[fu, fv, cu, cv]`, pixels (OpenCV pixel convention, as Kalibr writes them).
    pub intrinsics: [f64; 4],
    /// Radial-tangential `[k1, k2, p1, p2]`.
    pub distortion_coefficients: [f64; 4],
}

impl CameraSensor {
    /// The sensor description of a tagloop camera: `R_BS = (R_b^c)^T`, `t_BS = offset_b`.
    pub fn from_camera(cam: &Camera, rate_hz: f64, comment: &str) -> Self {
        let r_bs = cam.camera_from_body.transpose();
        let mut t_bs = [[0.0; 4]; 4];
        for (i, row) in t_bs.iter_mut().enumerate().take(3) {
            for (j, v) in row.iter_mut().enumerate().take(3) {
                *v = r_bs[(i, j)];
            }
            row[3] = cam.offset_b[i];
        }
        t_bs[3][3] = 1.0;
        let d = cam.distortion;
        Self {
            comment: comment.to_string(),
            t_bs,
            rate_hz,
            resolution: [cam.k.width, cam.k.height],
            intrinsics: [cam.k.fx, cam.k.fy, cam.k.cx, cam.k.cy],
            distortion_coefficients: [d.k1, d.k2, d.p1, d.p2],
        }
    }

    /// The camera this sensor describes (inverse of [`CameraSensor::from_camera`]). The
    /// rotation block of `T_BS` is used as given; [`CameraSensor::check`] has verified it is
    /// a rotation.
    pub fn camera(&self) -> Camera {
        let r_bs = Matrix3::from_fn(|i, j| self.t_bs[i][j]);
        let [fx, fy, cx, cy] = self.intrinsics;
        let [k1, k2, p1, p2] = self.distortion_coefficients;
        Camera {
            k: Intrinsics {
                width: self.resolution[0],
                height: self.resolution[1],
                fx,
                fy,
                cx,
                cy,
            },
            distortion: Distortion { k1, k2, p1, p2 },
            camera_from_body: r_bs.transpose(),
            offset_b: Vector3::new(self.t_bs[0][3], self.t_bs[1][3], self.t_bs[2][3]),
        }
    }

    /// Physical plausibility: `(field, reason)` of the first problem.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        check_t_bs(&self.t_bs).map_err(|r| ("T_BS", r))?;
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(("rate_hz", format!("must be > 0, got {}", self.rate_hz)));
        }
        let [w, h] = self.resolution;
        let max = crate::limits::MAX_IMAGE_SIDE_PX;
        if !(1..=max).contains(&w) || !(1..=max).contains(&h) {
            return Err((
                "resolution",
                format!("{w}x{h}: each side must be in [1, {max}]"),
            ));
        }
        if w as u64 * h as u64 > crate::limits::MAX_IMAGE_PIXELS {
            return Err((
                "resolution",
                format!(
                    "{w}x{h} is over the {}-pixel limit (8192 x 8192)",
                    crate::limits::MAX_IMAGE_PIXELS
                ),
            ));
        }
        let [fu, fv, cu, cv] = self.intrinsics;
        // Plausible pinhole: focal length and principal point offset within 0.05 to 100
        // image sizes (fields of view from ~180 deg down to ~0.6 deg); catches a garbage
        // calibration (1e300) and one given in metres or for another camera's units.
        let side = w.max(h) as f64;
        let (f_lo, f_hi) = (0.05 * side, 100.0 * side);
        let f_ok = |f: f64| f.is_finite() && (f_lo..=f_hi).contains(&f);
        if !(f_ok(fu) && f_ok(fv)) {
            return Err((
                "intrinsics",
                format!(
                    "fu, fv must be in [{f_lo}, {f_hi}] px for a {w}x{h} image (0.05 to 100 \
                     image sizes), got {fu}, {fv}"
                ),
            ));
        }
        let c_ok = |c: f64| c.is_finite() && c.abs() <= f_hi;
        if !(c_ok(cu) && c_ok(cv)) {
            return Err((
                "intrinsics",
                format!("cu, cv must be within +-{f_hi} px (100 image sizes), got {cu}, {cv}"),
            ));
        }
        if let Some(k) = self.distortion_coefficients.iter().find(|k| !k.is_finite()) {
            return Err((
                "distortion_coefficients",
                format!("must be finite, got {k}"),
            ));
        }
        Ok(())
    }
}

/// `mav0/imu0/sensor.yaml`. Noise densities are continuous-time (EuRoC / Kalibr units:
/// `rad s^-1 Hz^-1/2`, `m s^-2 Hz^-1/2`, random walks per `s^-1/2` more); optional on read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImuSensor {
    /// Free text (EuRoC's `comment` field).
    pub comment: String,
    /// `T_BS`: IMU to body. Identity for tagloop (the IMU defines the body frame).
    pub t_bs: [[f64; 4]; 4],
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Gyro white-noise density, rad s^-1 Hz^-1/2; `None` when the file omits it.
    pub gyroscope_noise_density: Option<f64>,
    /// Gyro bias random walk, rad s^-2 Hz^-1/2; `None` when the file omits it.
    pub gyroscope_random_walk: Option<f64>,
    /// Accelerometer white-noise density, m s^-2 Hz^-1/2; `None` when the file omits it.
    pub accelerometer_noise_density: Option<f64>,
    /// Accelerometer bias random walk, m s^-3 Hz^-1/2; `None` when the file omits it.
    pub accelerometer_random_walk: Option<f64>,
}

impl ImuSensor {
    /// The description of tagloop's simulated IMU: its noise and bias random-walk densities
    /// (the largest axis), in the same units as `models/sensors.toml`.
    pub fn from_params(p: &crate::sensors::SensorParams, comment: &str) -> Self {
        let max = |v: &[f64; 3]| v.iter().cloned().fold(0.0, f64::max);
        Self {
            comment: comment.to_string(),
            t_bs: IDENTITY4,
            rate_hz: p.gyro.rate_hz,
            gyroscope_noise_density: Some(max(&p.gyro.noise_density_radps_per_sqrt_hz)),
            gyroscope_random_walk: Some(max(&p.gyro.bias_random_walk_radps2_per_sqrt_hz)),
            accelerometer_noise_density: Some(max(&p.accel.noise_density_mps2_per_sqrt_hz)),
            accelerometer_random_walk: Some(max(&p.accel.bias_random_walk_mps3_per_sqrt_hz)),
        }
    }

    /// Physical plausibility (`T_BS` a rigid transform, positive rate, non-negative densities):
    /// `(field, reason)` of the first problem.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        check_t_bs(&self.t_bs).map_err(|r| ("T_BS", r))?;
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(("rate_hz", format!("must be > 0, got {}", self.rate_hz)));
        }
        for (name, v) in [
            ("gyroscope_noise_density", self.gyroscope_noise_density),
            ("gyroscope_random_walk", self.gyroscope_random_walk),
            (
                "accelerometer_noise_density",
                self.accelerometer_noise_density,
            ),
            ("accelerometer_random_walk", self.accelerometer_random_walk),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    return Err((name, format!("must be >= 0, got {v}")));
                }
            }
        }
        Ok(())
    }
}

/// The 4x4 identity.
pub const IDENTITY4: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// A homogeneous transform: finite, last row `0 0 0 1`, rotation block orthonormal with
/// determinant +1 to 1e-4 (EuRoC's calibrations are printed to ~12 digits; 1e-4 still catches
/// a transposed-by-row-count or garbage matrix).
fn check_t_bs(t: &[[f64; 4]; 4]) -> Result<(), String> {
    if t.iter().flatten().any(|v| !v.is_finite()) {
        return Err("entries must be finite".into());
    }
    if t[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("last row must be [0, 0, 0, 1], got {:?}", t[3]));
    }
    let r = Matrix3::from_fn(|i, j| t[i][j]);
    let e = (r * r.transpose() - Matrix3::identity()).abs().max();
    if e > 1e-4 || (r.determinant() - 1.0).abs() > 1e-4 {
        return Err(format!(
            "rotation block is not a rotation (|R R^T - I| = {e:.2e}, det = {:.6})",
            r.determinant()
        ));
    }
    Ok(())
}

/// One `imu0` row.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuRecord {
    /// Timestamp, ns.
    pub t_ns: u64,
    /// `w_RS_S`: body rates, body frame, rad/s.
    pub gyro_radps: [f64; 3],
    /// `a_RS_S`: specific force, body frame, m/s^2 (reads `-g` on z at rest, NED body).
    pub accel_mps2: [f64; 3],
}

/// One `altimeter0` row: range along body z to the ground, m. The writer omits samples
/// without an echo, so every row is a finite range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AltimeterRecord {
    /// Timestamp, ns.
    pub t_ns: u64,
    /// Range along body z to the ground, m.
    pub range_m: f64,
}

/// One `state_groundtruth_estimate0` row (EuRoC's 17 columns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthRecord {
    /// Timestamp, ns.
    pub t_ns: u64,
    /// `p_RS_R`: body position in the world (NED), m.
    pub position_m: [f64; 3],
    /// `q_RS`: body-to-world rotation, `[w, x, y, z]`, unit norm.
    pub q_wxyz: [f64; 4],
    /// `v_RS_R`: velocity in the world (NED) frame, m/s.
    pub velocity_mps: [f64; 3],
    /// `b_w_RS_S`: gyro bias, rad/s.
    pub gyro_bias_radps: [f64; 3],
    /// `b_a_RS_S`: accelerometer bias, m/s^2.
    pub accel_bias_mps2: [f64; 3],
}

impl GroundTruthRecord {
    /// A record from Beard's Euler angles (3-2-1): `q` is the rotation `R_b^v =
    /// (R_v^b(phi, theta, psi))^T` (section 1.2.5), body to world.
    pub fn from_euler(
        t_ns: u64,
        position_ned_m: [f64; 3],
        euler_rad: [f64; 3],
        velocity_ned_mps: [f64; 3],
    ) -> Self {
        Self {
            t_ns,
            position_m: position_ned_m,
            q_wxyz: quat_wxyz_from_euler(euler_rad[0], euler_rad[1], euler_rad[2]),
            velocity_mps: velocity_ned_mps,
            gyro_bias_radps: [0.0; 3],
            accel_bias_mps2: [0.0; 3],
        }
    }

    /// `[phi, theta, psi]` of the quaternion (3-2-1, psi in (-pi, pi]).
    pub fn euler_rad(&self) -> [f64; 3] {
        euler_from_quat_wxyz(self.q_wxyz)
    }
}

impl ImuRecord {
    /// From the simulator's sample; `None` if its time is negative or not finite.
    pub fn from_sample(s: &crate::sensors::ImuSample) -> Option<Self> {
        Some(Self {
            t_ns: ns_from_s(s.t_s)?,
            gyro_radps: s.gyro_radps.into(),
            accel_mps2: s.accel_mps2.into(),
        })
    }
}

impl GroundTruthRecord {
    /// From the truth state: NED position, the Euler angles as a quaternion, eq. (16)'s NED
    /// velocity, and the sensors' true (constant) biases.
    pub fn from_quad_state(
        t_ns: u64,
        s: &crate::dynamics::QuadState,
        gyro_bias_radps: [f64; 3],
        accel_bias_mps2: [f64; 3],
    ) -> Self {
        let mut r = Self::from_euler(
            t_ns,
            s.position_ned().into(),
            s.euler().into(),
            s.velocity_ned().into(),
        );
        r.gyro_bias_radps = gyro_bias_radps;
        r.accel_bias_mps2 = accel_bias_mps2;
        r
    }
}

impl TargetRecord {
    /// From the robot: the tag centre sits on the plate, `p_d = -plate_height_m`.
    pub fn from_robot(
        t_ns: u64,
        s: &crate::dynamics::RobotState,
        u: &crate::dynamics::RobotInput,
        plate_height_m: f64,
    ) -> Self {
        Self {
            t_ns,
            position_ned_m: [s.north_m, s.east_m, -plate_height_m],
            psi_rad: s.heading_rad,
            speed_mps: s.speed_mps,
            u1_mps2: u.u1,
            u2_radps: u.u2,
        }
    }
}

pub use crate::frames::{euler_from_quat_wxyz, quat_wxyz_from_euler};

/// One `target0` row: the ground robot (section 7.6 unicycle). The position is the tag
/// centre, on the top plate (`p_d = -plate_height_m`), NED.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TargetRecord {
    /// Timestamp, ns.
    pub t_ns: u64,
    /// Tag centre (on the top plate), NED, m.
    pub position_ned_m: [f64; 3],
    /// Heading `psi_t`, rad.
    pub psi_rad: f64,
    /// Forward speed `v`, m/s.
    pub speed_mps: f64,
    /// Acceleration input `u1`, m/s^2.
    pub u1_mps2: f64,
    /// Turn-rate input `u2`, rad/s.
    pub u2_radps: f64,
}

/// One `tags.csv` row: the renderer's analytic truth of one tag in one frame (the frame with
/// the same timestamp in `cam0/data.csv`). Corners in the AprilTag library's order, OpenCV
/// pixel convention; `size_px` = sqrt(area of the corner quad); `heading_rad` the image
/// heading (crate convention). Rows with `visible = false` may carry NaN geometry (a tag
/// behind the camera has no projection).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TagTruthRecord {
    /// Timestamp of the frame, ns.
    pub t_ns: u64,
    /// Tag id.
    pub id: u32,
    /// Corners in the AprilTag library's order, px.
    pub corners_px: [[f64; 2]; 4],
    /// Tag centre, px.
    pub center_px: [f64; 2],
    /// Square root of the corner quad's area, px.
    pub size_px: f64,
    /// Image heading (crate convention), rad.
    pub heading_rad: f64,
    /// The whole tag lies inside the image (a detector could see it).
    pub visible: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_variants_normalise_alike() {
        assert_eq!(
            header_names("#timestamp [ns],filename"),
            vec!["timestamp", "filename"]
        );
        assert_eq!(header_names("#timestamp, p_RS_R_x [m]")[1], "p_rs_r_x");
        assert_eq!(header_names("# Timestamp")[0], "timestamp");
    }

    #[test]
    fn floats_round_trip_exactly() {
        for x in [
            0.0,
            -0.0,
            1.0 / 3.0,
            1e-20,
            -2.5e300,
            123456.789,
            f64::MIN_POSITIVE,
        ] {
            let s = fmt_f64(x);
            assert_eq!(s.parse::<f64>().unwrap().to_bits(), x.to_bits(), "{s}");
        }
        assert_eq!(fmt_f64(0.25), "0.25");
    }

    #[test]
    fn quaternion_matches_beard_rotation() {
        let (phi, theta, psi) = (0.3, -0.2, 2.9);
        let q = quat_wxyz_from_euler(phi, theta, psi);
        let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[0], q[1], q[2], q[3],
        ));
        let r = uq.to_rotation_matrix().into_inner();
        assert!(
            (r - crate::frames::vehicle_from_body(phi, theta, psi))
                .abs()
                .max()
                < 1e-12
        );
        let e = euler_from_quat_wxyz(q);
        assert!((e[0] - phi).abs() < 1e-12 && (e[1] - theta).abs() < 1e-12);
        assert!((e[2] - psi).abs() < 1e-12);
    }

    #[test]
    fn adapters_from_simulator_types() {
        let mut q = crate::dynamics::QuadState::at_rest(Vector3::new(1.0, 2.0, -3.0), 0.7, 0.5);
        q.x[crate::dynamics::U] = 2.0;
        let g = GroundTruthRecord::from_quad_state(5, &q, [0.01, 0.0, 0.0], [0.0; 3]);
        assert_eq!(g.position_m, [1.0, 2.0, -3.0]);
        // Level, yaw 0.7: body-forward 2 m/s is (2 cos 0.7, 2 sin 0.7, 0) in NED.
        assert!((g.velocity_mps[0] - 2.0 * 0.7f64.cos()).abs() < 1e-12);
        assert!((g.velocity_mps[1] - 2.0 * 0.7f64.sin()).abs() < 1e-12);
        assert!((g.euler_rad()[2] - 0.7).abs() < 1e-12);
        assert_eq!(g.gyro_bias_radps, [0.01, 0.0, 0.0]);
        let r = crate::dynamics::RobotState {
            north_m: 4.0,
            east_m: -1.0,
            speed_mps: 1.5,
            heading_rad: 0.2,
        };
        let u = crate::dynamics::RobotInput { u1: 0.1, u2: -0.3 };
        let t = TargetRecord::from_robot(5, &r, &u, 0.3);
        assert_eq!(t.position_ned_m, [4.0, -1.0, -0.3]);
        assert_eq!(
            (t.psi_rad, t.speed_mps, t.u1_mps2, t.u2_radps),
            (0.2, 1.5, 0.1, -0.3)
        );
        let s = crate::sensors::ImuSample {
            t_s: 1.5,
            gyro_radps: Vector3::new(0.1, 0.2, 0.3),
            accel_mps2: Vector3::new(0.0, 0.0, -9.81),
        };
        let i = ImuRecord::from_sample(&s).unwrap();
        assert_eq!(i.t_ns, 1_500_000_000);
        assert_eq!(i.gyro_radps, [0.1, 0.2, 0.3]);
        assert!(ImuRecord::from_sample(&crate::sensors::ImuSample { t_s: -1.0, ..s }).is_none());
    }

    #[test]
    fn camera_sensor_round_trip() {
        let k = crate::camera::IntrinsicsSpec {
            width: 320,
            height: 240,
            hfov_deg: Some(80.0),
            fx: None,
            fy: None,
            cx: None,
            cy: None,
        }
        .resolve()
        .unwrap();
        let mount = crate::camera::Mount {
            offset_m: [0.05, 0.0, 0.02],
            tilt_deg: [2.0, -1.0, 0.5],
        };
        let cam = Camera::new(k, Distortion::default(), &mount);
        let s = CameraSensor::from_camera(&cam, 30.0, "test");
        assert!(s.check().is_ok());
        let back = s.camera();
        assert!((back.camera_from_body - cam.camera_from_body).abs().max() < 1e-15);
        assert_eq!(back.offset_b, cam.offset_b);
        assert_eq!(back.k, cam.k);
    }
}
