//! Geometry helpers (eqs. 42-43, Fig. 18) on rendered frames: the renderer draws the tag from a
//! known pose, the apriltag backend measures it, and the helpers must return the pose.

use nalgebra::Vector3;
use tagloop::camera::{CameraParams, QuadPose, Renderer, TargetParams, TargetPose};
use tagloop::detect::geometry::{self, AxisFov};
use tagloop::detect::{self, Detection, DetectorConfig, GrayView};
use tagloop::frames;

struct Rig {
    r: Renderer,
    det: Box<dyn detect::Detector>,
    target: TargetParams,
}

impl Rig {
    fn new(hfov_deg: f64) -> Self {
        let mut camera: CameraParams = CameraParams::default();
        camera.intrinsics.hfov_deg = Some(hfov_deg);
        let camera = camera.without_noise();
        let target: TargetParams = TargetParams::default();
        Self {
            r: Renderer::new(&camera, &target, 3).unwrap(),
            det: detect::create("apriltag", &DetectorConfig::embedded().unwrap()).unwrap(),
            target,
        }
    }

    /// Renders and detects; returns the detection and the true relative position
    /// `p = R_v^v1(psi) (p_quad - p_tag_centre)`.
    fn shoot(&mut self, quad: &QuadPose, tag: &TargetPose) -> (Detection, Vector3<f64>) {
        let (img, truth) = self.r.render(quad, tag, 0).unwrap();
        assert!(truth.visible);
        let d = self.det.detect(&GrayView::from_gray(&img), None).unwrap();
        assert_eq!(d.len(), 1);
        let tag_ned = Vector3::new(tag.north_m, tag.east_m, -self.target.plate_height_m);
        let p = frames::vehicle1_from_vehicle(quad.euler_rad[2]) * (quad.position_ned_m - tag_ned);
        (d[0].clone(), p)
    }
}

#[test]
fn fig18_height_from_size_straight_down() {
    let mut rig = Rig::new(80.0);
    let f = rig.r.camera().k.fx;
    let s = rig.target.tag_size_m;
    for &alt in &[1.5, 3.0, 5.0, 7.0] {
        let quad = QuadPose::level(0.0, 0.0, alt, 0.3);
        let (d, p) = rig.shoot(&quad, &TargetPose::at(0.0, 0.0, 1.0));
        let h = geometry::height_from_size(f, s, d.size_px).unwrap();
        // eps_s is measured to ~0.05 % (accuracy sweep); a centred tag seen straight down is
        // exactly f S / h only for a vanishing tag: its finite angular size makes the
        // projected square slightly larger than the tangent patch (second order, (S/2h)^2 / 2
        // < 0.4 % at 1.2 m), hence 0.5 %.
        assert!(
            (h / -p.z - 1.0).abs() < 0.005,
            "alt {alt}: h {h} vs {}",
            -p.z
        );
    }
}

#[test]
fn exact_height_and_position_with_tilt_and_offset() {
    let mut rig = Rig::new(80.0);
    let s = rig.target.tag_size_m;
    let cases = [
        (4.0, 0.15, -0.1, 1.0, 0.8, -0.6),
        (2.5, -0.2, 0.05, -2.0, -0.4, 0.3),
        (6.0, 0.0, 0.25, 0.5, 1.5, 1.0),
    ];
    for &(alt, phi, theta, psi, dn, de) in &cases {
        let mut quad = QuadPose::level(0.0, 0.0, alt, psi);
        quad.euler_rad = [phi, theta, psi];
        let (d, p) = rig.shoot(&quad, &TargetPose::at(dn, de, 0.7));
        let cam = *rig.r.camera();
        // Height: first-order patch model, tag tilted up to 25 deg off the axis: 1 %.
        let h = geometry::height_from_size_exact(&cam, d.center, d.size_px, s, phi, theta).unwrap();
        assert!((h / -p.z - 1.0).abs() < 0.01, "h {h} vs {}", -p.z);
        // Position from the measured centre and the true height: the centre is good to
        // ~0.03 px, i.e. ~0.5 mm at 6 m; 5 mm leaves room.
        let est = geometry::relative_position_from_pixel(&cam, d.center, phi, theta, -p.z).unwrap();
        assert!((est - p).norm() < 5e-3, "{est} vs {p}");
    }
}

#[test]
fn eqs42_43_with_a_narrow_lens() {
    // The printed linear pixel-to-angle model is accurate for a narrow lens (20 deg: eta / M
    // is 1 / f to 1 %); roll and pitch enter (42) and (43) separately.
    let mut rig = Rig::new(20.0);
    let fov = AxisFov::from_intrinsics(&rig.r.camera().k);
    let k = rig.r.camera().k;
    for &(phi, theta, dn, de) in &[
        (0.0, 0.0, 0.3, -0.2),
        (0.05, 0.0, 0.0, 0.25),
        (0.0, -0.04, -0.3, 0.0),
    ] {
        let mut quad = QuadPose::level(0.0, 0.0, 6.0, 0.0);
        quad.euler_rad = [phi, theta, 0.0];
        let (d, p) = rig.shoot(&quad, &TargetPose::at(dn, de, 0.0));
        let (ex, ey) = (d.center[0] - k.cx, d.center[1] - k.cy);
        let py = geometry::eq42_p_y(p.z, phi, ex, &fov);
        let px = geometry::eq43_p_x(p.z, theta, ey, &fov);
        // 1.5 % of the angle (linear model) times the 5.7 m range, plus 5 mm for the
        // coupling of roll and pitch that the separate equations ignore.
        let tol = |v: f64| 0.015 * v.abs() + 5e-3;
        assert!((py - p.y).abs() < tol(p.y), "p_y {py} vs {}", p.y);
        assert!((px - p.x).abs() < tol(p.x), "p_x {px} vs {}", p.x);
    }
}
