//! From tag pixels to relative position and height: eqs. (42)-(43) (section 5.3) and
//! Fig. 18's `h = f S / eps_s` (section 7.1), each beside its exact counterpart built on the
//! camera model ([`crate::camera::model::Camera`]), which is the reference they are tested
//! against.
//!
//! Sign convention (crate level): `p = R_v^v1(psi) (p_quad - p_tag)`, the quadrotor relative to
//! the tag in the vehicle-1 frame, so `p_z < 0` above the tag and the height above it is
//! `-p_z`. Beard's printed (42)-(43) give the *target relative to the quadrotor* laterally
//! while using `p_z < 0` (errata, "Relative position"); in the crate's convention both
//! lateral equations change sign. Errata item 7: each image axis has its own field of view
//! and pixel count (`eta_x / M_x` for `eps_x`, `eta_y / M_y` for `eps_y`).
//!
//! `eps_x = u - cx`, `eps_y = v - cy` (OpenCV pixel convention, see `camera::model`).

use crate::camera::model::{Camera, Intrinsics};
use crate::frames;
use nalgebra::Vector3;

/// Field of view and pixel count per image axis (the `eta`, `M` of eqs. 42-43).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFov {
    /// Horizontal field of view `eta_x`, rad, over `m_x` pixels (image x = body right).
    pub eta_x_rad: f64,
    /// Pixel count `M_x` along image x.
    pub m_x: f64,
    /// Vertical field of view `eta_y`, rad, over `m_y` pixels (image y = body back).
    pub eta_y_rad: f64,
    /// Pixel count `M_y` along image y.
    pub m_y: f64,
}

impl AxisFov {
    /// The full fields of view of a pinhole camera: `eta = 2 atan(M / (2 f))`.
    pub fn from_intrinsics(k: &Intrinsics) -> Self {
        let (w, h) = (k.width as f64, k.height as f64);
        Self {
            eta_x_rad: 2.0 * (w / (2.0 * k.fx)).atan(),
            m_x: w,
            eta_y_rad: 2.0 * (h / (2.0 * k.fy)).atan(),
            m_y: h,
        }
    }
}

/// Eq. (42) in the crate's sign convention: lateral position of the quadrotor relative to the
/// tag, `p_y = -p_z tan(phi - eps_x eta_x / M_x)` (printed: `p_y = p_z tan(...)`, the target
/// relative to the quadrotor). Linear angle-per-pixel model; exact only on the optical axis.
pub fn eq42_p_y(p_z_m: f64, phi_rad: f64, eps_x_px: f64, fov: &AxisFov) -> f64 {
    -p_z_m * (phi_rad - eps_x_px * fov.eta_x_rad / fov.m_x).tan()
}

/// Eq. (43) in the crate's sign convention: longitudinal position of the quadrotor relative to
/// the tag, `p_x = p_z tan(theta - eps_y eta_y / M_y)` (printed: `p_x = -p_z tan(...)`).
pub fn eq43_p_x(p_z_m: f64, theta_rad: f64, eps_y_px: f64, fov: &AxisFov) -> f64 {
    p_z_m * (theta_rad - eps_y_px * fov.eta_y_rad / fov.m_y).tan()
}

/// Fig. 18, similar triangles: height above the tag `-p_z = f S / eps_s` for a tag of edge
/// `S` (m) seen `eps_s` px wide by a camera of focal length `f` (px) looking straight down.
/// `None` unless all inputs are finite and positive.
pub fn height_from_size(f_px: f64, tag_size_m: f64, eps_s_px: f64) -> Option<f64> {
    (f_px > 0.0 && tag_size_m > 0.0 && eps_s_px > 0.0 && (f_px * tag_size_m / eps_s_px).is_finite())
        .then(|| f_px * tag_size_m / eps_s_px)
}

/// Unit vector of the tag plane's normal (vehicle-1 down, `e3`) in camera coordinates.
fn ground_normal_camera(camera: &Camera, phi_rad: f64, theta_rad: f64) -> Vector3<f64> {
    camera.camera_from_body * frames::body_from_vehicle1(phi_rad, theta_rad) * Vector3::z()
}

/// Height of the camera above the tag from the tag's pixel size, for any attitude and tag
/// position: a small planar patch of area `S^2` whose normal makes angle `beta` with the ray
/// (`cos beta = n.r`) and whose ray makes angle `alpha` with the optical axis
/// (`cos alpha = r_z`) covers `eps_s^2 = f^2 S^2 cos^3(beta) / (h^2 cos^3(alpha))` pixels, `h`
/// being the camera's perpendicular distance to the tag plane. So
/// `h = (f S / eps_s) (cos beta / cos alpha)^(3/2)`, which reduces to Fig. 18 looking straight
/// down. First order in the tag's angular size (the quad's area is that of the tangent
/// patch); `f = sqrt(fx fy)`. Returns the camera's height above the tag plane, m.
pub fn height_from_size_exact(
    camera: &Camera,
    center_px: [f64; 2],
    eps_s_px: f64,
    tag_size_m: f64,
    phi_rad: f64,
    theta_rad: f64,
) -> Option<f64> {
    let f = (camera.k.fx * camera.k.fy).sqrt();
    let h0 = height_from_size(f, tag_size_m, eps_s_px)?;
    let r = camera.ray_camera(center_px[0], center_px[1]);
    let n = ground_normal_camera(camera, phi_rad, theta_rad);
    let (cos_beta, cos_alpha) = (n.dot(&r), r.z);
    if !(cos_beta > 1e-6 && cos_alpha > 1e-6) {
        return None;
    }
    Some(h0 * (cos_beta / cos_alpha).powf(1.5))
}

/// Smallest downward component (vehicle-1 `z`) of a unit ray that is cut with the tag plane:
/// a ray closer to the horizon (89.94 deg from vertical) would put the tag a thousand heights
/// away, which no detection in the camera's field of view means.
pub const MIN_RAY_DOWN: f64 = 1e-3;

/// The camera's optical centre relative to the vehicle's centre and the unit ray through
/// `pixel`, both in vehicle-1 (`R_b^v1 offset_b`, `R_b^v1 R_c^b r_c`). `None` for a
/// non-finite pixel or a ray that does not point down towards the tag plane
/// ([`MIN_RAY_DOWN`]).
fn camera_ray_v1(
    camera: &Camera,
    pixel: [f64; 2],
    phi_rad: f64,
    theta_rad: f64,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if !pixel.iter().all(|v| v.is_finite()) {
        return None;
    }
    let v1_from_body = frames::body_from_vehicle1(phi_rad, theta_rad).transpose();
    let ray_v1 = v1_from_body
        * (camera.camera_from_body.transpose() * camera.ray_camera(pixel[0], pixel[1]));
    // `>` so that a NaN attitude is refused too.
    (ray_v1.z > MIN_RAY_DOWN).then(|| (v1_from_body * camera.offset_b, ray_v1))
}

/// Exact inverse of the camera model: the quadrotor's position relative to the tag,
/// `p = (p_x, p_y, p_z)` in vehicle-1 (crate convention), from the tag centre's pixel, the
/// roll and pitch, and the height of the vehicle's centre above the tag `-p_z` (m). The ray
/// through the pixel is rotated into vehicle-1 (`R_b^v1 R_c^b`), started at the camera's
/// optical centre (`offset_b`) and cut with the tag plane. `None` when the ray does not reach
/// the plane.
pub fn relative_position_from_pixel(
    camera: &Camera,
    pixel: [f64; 2],
    phi_rad: f64,
    theta_rad: f64,
    height_m: f64,
) -> Option<Vector3<f64>> {
    let (cam_v1, ray_v1) = camera_ray_v1(camera, pixel, phi_rad, theta_rad)?;
    cut_tag_plane(cam_v1, ray_v1, height_m - cam_v1.z)
}

/// As [`relative_position_from_pixel`], from the height of the camera's optical centre above
/// the tag plane (m) — what the tag's size gives (Fig. 18, [`crate::pixels::height_from_size`]).
/// The result is still the vehicle's centre relative to the tag: the mount offset is added.
pub(crate) fn relative_position_from_camera_height(
    camera: &Camera,
    pixel: [f64; 2],
    phi_rad: f64,
    theta_rad: f64,
    camera_height_m: f64,
) -> Option<Vector3<f64>> {
    let (cam_v1, ray_v1) = camera_ray_v1(camera, pixel, phi_rad, theta_rad)?;
    cut_tag_plane(cam_v1, ray_v1, camera_height_m)
}

/// The vehicle's centre relative to the tag, from the camera's optical centre `cam_v1`
/// (relative to the vehicle's centre) and the ray `ray_v1` through the tag's pixel (both
/// vehicle-1), with the optical centre `camera_height_m` above the tag plane.
fn cut_tag_plane(
    cam_v1: Vector3<f64>,
    ray_v1: Vector3<f64>,
    camera_height_m: f64,
) -> Option<Vector3<f64>> {
    let t = camera_height_m / ray_v1.z;
    if !(t > 0.0 && t.is_finite()) {
        return None;
    }
    // The tag relative to the quadrotor, then negated.
    Some(-(cam_v1 + ray_v1 * t))
}

/// The camera model forwards: pixel of the tag centre for the quadrotor at `p` relative to
/// the tag (vehicle-1, crate convention) with roll `phi` and pitch `theta`.
pub fn pixel_from_relative_position(
    camera: &Camera,
    p: &Vector3<f64>,
    phi_rad: f64,
    theta_rad: f64,
) -> Option<[f64; 2]> {
    camera.project_body(&(frames::body_from_vehicle1(phi_rad, theta_rad) * (-p)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::model::IntrinsicsSpec;

    fn cam() -> Camera {
        Camera::ideal(
            IntrinsicsSpec {
                width: 640,
                height: 480,
                hfov_deg: Some(80.0),
                fx: None,
                fy: None,
                cx: None,
                cy: None,
            }
            .resolve()
            .unwrap(),
        )
    }

    #[test]
    fn exact_inverse_round_trips() {
        let c = cam();
        for &(px, py, pz, phi, theta) in &[
            (0.3, -0.5, -3.0, 0.1, -0.15),
            (-1.0, 0.4, -6.0, -0.3, 0.2),
            (0.0, 0.0, -1.5, 0.0, 0.0),
        ] {
            let p = Vector3::new(px, py, pz);
            let pix = pixel_from_relative_position(&c, &p, phi, theta).unwrap();
            let back = relative_position_from_pixel(&c, pix, phi, theta, -pz).unwrap();
            assert!((back - p).norm() < 1e-9, "{back} vs {p}");
        }
    }

    fn narrow_cam(hfov_deg: f64) -> Camera {
        Camera::ideal(
            IntrinsicsSpec {
                width: 640,
                height: 480,
                hfov_deg: Some(hfov_deg),
                fx: None,
                fy: None,
                cx: None,
                cy: None,
            }
            .resolve()
            .unwrap(),
        )
    }

    #[test]
    fn eq42_43_signs_match_the_camera_model() {
        // Tag to the right of and ahead of the quadrotor: the quadrotor is left of and behind
        // the tag, so p_y < 0 and p_x < 0.
        let p = Vector3::new(-0.2, -0.3, -4.0);
        // Narrow lens (10 deg): eta / M equals 1 / f to (eta/2)^2 / 3 = 0.25 %, so (42)-(43)
        // match the exact model to 1 %.
        let c = narrow_cam(10.0);
        let fov = AxisFov::from_intrinsics(&c.k);
        let p = Vector3::new(p.x * 0.1, p.y * 0.1, p.z);
        let pix = pixel_from_relative_position(&c, &p, 0.0, 0.0).unwrap();
        let (ex, ey) = (pix[0] - c.k.cx, pix[1] - c.k.cy);
        assert!(ex > 0.0 && ey < 0.0);
        let py = eq42_p_y(p.z, 0.0, ex, &fov);
        let px = eq43_p_x(p.z, 0.0, ey, &fov);
        assert!((py / p.y - 1.0).abs() < 0.01, "{py} vs {}", p.y);
        assert!((px / p.x - 1.0).abs() < 0.01, "{px} vs {}", p.x);
        // Pure roll with the tag on the image x axis: (42) is then exact up to the same
        // angle-per-pixel error, and the roll enters with the right sign.
        let phi = 0.05;
        let p = Vector3::new(0.0, -0.1, -4.0);
        let pix = pixel_from_relative_position(&c, &p, phi, 0.0).unwrap();
        assert!((pix[1] - c.k.cy).abs() < 1e-9);
        let py = eq42_p_y(p.z, phi, pix[0] - c.k.cx, &fov);
        assert!((py - p.y).abs() < 0.01 * 4.0 * phi, "{py} vs {}", p.y);
        // Pure pitch with the tag on the image y axis, likewise for (43).
        let theta = -0.04;
        let p = Vector3::new(0.15, 0.0, -4.0);
        let pix = pixel_from_relative_position(&c, &p, 0.0, theta).unwrap();
        assert!((pix[0] - c.k.cx).abs() < 1e-9);
        let px = eq43_p_x(p.z, theta, pix[1] - c.k.cy, &fov);
        assert!(
            (px - p.x).abs() < 0.01 * 4.0 * theta.abs(),
            "{px} vs {}",
            p.x
        );
    }

    #[test]
    fn eq42_underestimates_with_a_wide_lens() {
        // 80 deg lens: the field's mean angle per pixel eta / M is (eta / M) f = 0.83 of the
        // central 1 / f, so near the axis (42) reports 0.83 of the true offset: a property of
        // the printed model, which the exact inverse does not have.
        let c = cam();
        let fov = AxisFov::from_intrinsics(&c.k);
        let ratio = fov.eta_x_rad / fov.m_x * c.k.fx;
        assert!((ratio - 0.833).abs() < 0.001, "{ratio}");
        let p = Vector3::new(0.0, -0.3, -4.0);
        let pix = pixel_from_relative_position(&c, &p, 0.0, 0.0).unwrap();
        let py = eq42_p_y(p.z, 0.0, pix[0] - c.k.cx, &fov);
        assert!((py / p.y - ratio).abs() < 0.01, "{py} vs {}", p.y);
        let exact = relative_position_from_pixel(&c, pix, 0.0, 0.0, 4.0).unwrap();
        assert!((exact - p).norm() < 1e-9);
    }

    #[test]
    fn camera_height_inverse_starts_the_ray_at_the_mount_offset() {
        // Camera 10 cm ahead, 5 cm left and 8 cm below the vehicle's centre (body FRD).
        let mut c = cam();
        c.offset_b = Vector3::new(0.1, -0.05, 0.08);
        let (phi, theta) = (0.08, -0.12);
        let p = Vector3::new(0.4, -0.3, -3.0);
        let pix = pixel_from_relative_position(&c, &p, phi, theta).unwrap();
        let v1_from_body = frames::body_from_vehicle1(phi, theta).transpose();
        let cam_v1 = v1_from_body * c.offset_b;
        // What the tag's size gives: the camera's height above the tag plane.
        let camera_height_m = -p.z - cam_v1.z;
        let back = relative_position_from_camera_height(&c, pix, phi, theta, camera_height_m);
        assert!((back.unwrap() - p).norm() < 1e-9, "{back:?} vs {p}");
        // The ray from the vehicle's centre instead (the offset ignored) is off by about the
        // offset itself: far more than the 1e-9 above.
        let ray_v1 = v1_from_body * (c.camera_from_body.transpose() * c.ray_camera(pix[0], pix[1]));
        let ignored = -ray_v1 * (camera_height_m / ray_v1.z);
        assert!((ignored - p).norm() > 0.05, "{ignored} vs {p}");
        // A ray that cannot reach the plane, a non-finite pixel or height: no position.
        assert!(
            relative_position_from_camera_height(&c, [f64::NAN, 1.0], phi, theta, 3.0).is_none()
        );
        assert!(relative_position_from_camera_height(&c, pix, phi, theta, f64::NAN).is_none());
        assert!(relative_position_from_camera_height(&c, pix, phi, theta, -1.0).is_none());
    }

    #[test]
    fn fig18_straight_down() {
        assert_eq!(height_from_size(400.0, 0.5, 50.0), Some(4.0));
        assert!(height_from_size(400.0, 0.5, 0.0).is_none());
        assert!(height_from_size(f64::NAN, 0.5, 10.0).is_none());
    }
}
