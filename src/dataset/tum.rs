//! TUM trajectory files (`timestamp tx ty tz qx qy qz qw`, seconds, one pose per line, `#`
//! comments) of the **relative pose** the EKF estimates, so `evo_ape tum gt.tum est.tum`
//! compares tagloop's estimate with the truth.
//!
//! ## The relative pose (what the numbers mean)
//! - Translation `(tx, ty, tz)` = the EKF's relative position `p = R_v^v1(psi) (p_quad -
//!   p_tag)`: the quadrotor relative to the tag centre, in the vehicle-1 frame (NED yawed by
//!   the quadrotor's heading `psi`), metres; `tz < 0` above the tag.
//! - Rotation `(qx, qy, qz, qw)` = the body attitude relative to the target: the body-to-
//!   reference rotation of the 3-2-1 Euler angles `(phi, theta, psi_rel)` with `psi_rel =
//!   psi - psi_t` (section 7.5's relative heading), i.e. `R = R_v^b(phi, theta, psi_rel)^T`;
//!   the reference is the level frame whose x axis points along the robot's heading. TUM
//!   stores the scalar last (unlike EuRoC's `w, x, y, z`).
//! - The two parts use different yaw references (vehicle-1 for the position, the target's
//!   heading for the attitude) because those are the EKF's states; evo's default
//!   `evo_ape tum gt.tum est.tum` (`-r trans_part`, no alignment) compares the positions, so
//!   its RMSE equals tagloop's position RMSE; `-r angle_deg` compares the attitudes.
//! - Timestamps are written as exact decimal seconds (`ns / 1e9` to 9 digits), so estimate
//!   and truth of the same frame share the same stamp and evo associates them one to one.

use super::format::{fmt_f64, GroundTruthRecord, TargetRecord};
use super::write::write_atomic;
use super::DatasetError;
use crate::estimate as est_idx;
use crate::frames::quat_wxyz_from_euler;
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::Path;

/// One TUM line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TumPose {
    /// Timestamp, ns (written as seconds).
    pub t_ns: u64,
    /// Translation `[tx, ty, tz]`, m.
    pub position_m: [f64; 3],
    /// `[qx, qy, qz, qw]`, TUM's order.
    pub q_xyzw: [f64; 4],
}

/// The relative pose of the quadrotor with respect to the target (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativePose {
    /// Timestamp, ns.
    pub t_ns: u64,
    /// `p`, vehicle-1 frame, m.
    pub p_m: [f64; 3],
    /// Roll `phi`, rad.
    pub phi_rad: f64,
    /// Pitch `theta`, rad.
    pub theta_rad: f64,
    /// `psi - psi_t`, wrapped to (-pi, pi].
    pub psi_rel_rad: f64,
}

impl RelativePose {
    /// The true relative pose from ground truth and the target state at the same time (the
    /// pose part of [`relative_truth`]).
    pub fn from_truth(gt: &GroundTruthRecord, target: &TargetRecord) -> Self {
        let x = relative_truth(gt, target);
        Self {
            t_ns: gt.t_ns,
            p_m: [x[est_idx::PX], x[est_idx::PY], x[est_idx::PZ]],
            phi_rad: x[est_idx::PHI],
            theta_rad: x[est_idx::THETA],
            psi_rel_rad: x[est_idx::PSI],
        }
    }

    /// The TUM line of this pose: `p` and the rotation of `(phi, theta, psi_rel)` (module docs).
    pub fn to_tum(&self) -> TumPose {
        let [w, x, y, z] = quat_wxyz_from_euler(self.phi_rad, self.theta_rad, self.psi_rel_rad);
        TumPose {
            t_ns: self.t_ns,
            position_m: self.p_m,
            q_xyzw: [x, y, z, w],
        }
    }
}

/// The truth relative state (filter layout, [`crate::chain::relative_truth`]) from a ground
/// truth record and the target record at the same time.
pub fn relative_truth(
    gt: &GroundTruthRecord,
    target: &TargetRecord,
) -> nalgebra::SVector<f64, { est_idx::NX }> {
    crate::chain::relative_truth(
        Vector3::from(gt.position_m),
        Vector3::from(gt.velocity_mps),
        gt.euler_rad(),
        Vector3::from(target.position_ned_m),
        target.speed_mps,
        target.psi_rad,
    )
}

/// Exact decimal seconds of a nanosecond timestamp.
pub fn seconds_str(t_ns: u64) -> String {
    format!("{}.{:09}", t_ns / 1_000_000_000, t_ns % 1_000_000_000)
}

/// One TUM line (without newline).
pub(crate) fn tum_line(p: &TumPose) -> String {
    let mut s = seconds_str(p.t_ns);
    for v in p.position_m.iter().chain(p.q_xyzw.iter()) {
        let _ = write!(s, " {}", fmt_f64(*v));
    }
    s
}

/// Writes a TUM file atomically (temp + rename). Non-finite poses are refused: evo would
/// silently propagate them into its statistics.
pub fn write_tum(path: &Path, poses: &[TumPose]) -> Result<(), DatasetError> {
    let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n");
    let mut last: Option<u64> = None;
    for p in poses {
        let name = path.display().to_string();
        if p.position_m.iter().chain(&p.q_xyzw).any(|v| !v.is_finite()) {
            return Err(DatasetError::Invalid {
                file: name,
                reason: format!("non-finite pose at {} ns", p.t_ns),
            });
        }
        if last.is_some_and(|l| p.t_ns <= l) {
            return Err(DatasetError::Invalid {
                file: name,
                reason: format!("timestamp {} ns does not increase", p.t_ns),
            });
        }
        last = Some(p.t_ns);
        text.push_str(&tum_line(p));
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())
}

/// Parses TUM text; errors give the 1-based line. Timestamps are read as decimal seconds
/// exactly (no float round trip) when they have at most 9 decimals.
pub fn parse_tum(text: &str) -> Result<Vec<TumPose>, (usize, String)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 8 {
            return Err((i + 1, format!("expected 8 fields, found {}", f.len())));
        }
        let t_ns = parse_seconds(f[0]).ok_or((i + 1, format!("bad timestamp `{}`", f[0])))?;
        let mut v = [0.0; 7];
        for (k, x) in v.iter_mut().enumerate() {
            *x = f[k + 1]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or((i + 1, format!("bad number `{}`", f[k + 1])))?;
        }
        out.push(TumPose {
            t_ns,
            position_m: [v[0], v[1], v[2]],
            q_xyzw: [v[3], v[4], v[5], v[6]],
        });
    }
    Ok(out)
}

/// `"12.000000001"` -> 12_000_000_001 ns.
fn parse_seconds(s: &str) -> Option<u64> {
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if frac.len() > 9 || !frac.chars().all(|c| c.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = int.parse().ok()?;
    let frac_ns: u64 = if frac.is_empty() {
        0
    } else {
        frac.parse::<u64>().ok()? * 10u64.pow(9 - frac.len() as u32)
    };
    secs.checked_mul(1_000_000_000)?.checked_add(frac_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_are_exact() {
        assert_eq!(
            seconds_str(1_403_636_579_763_555_584),
            "1403636579.763555584"
        );
        assert_eq!(seconds_str(5), "0.000000005");
        assert_eq!(
            parse_seconds("1403636579.763555584"),
            Some(1_403_636_579_763_555_584)
        );
        assert_eq!(parse_seconds("2.5"), Some(2_500_000_000));
        assert_eq!(parse_seconds("-1.0"), None);
    }

    #[test]
    fn relative_pose_of_a_known_geometry() {
        // Quadrotor 3 m above and 1 m north of the tag, yawed 90 deg (facing east): in its
        // vehicle-1 frame the tag offset north is to its left, so p = (0, -1, -3).
        let gt = GroundTruthRecord::from_euler(
            7,
            [11.0, 5.0, -3.3],
            [0.0, 0.0, std::f64::consts::FRAC_PI_2],
            [0.0; 3],
        );
        let tg = TargetRecord {
            t_ns: 7,
            position_ned_m: [10.0, 5.0, -0.3],
            psi_rad: 0.5,
            speed_mps: 1.0,
            u1_mps2: 0.0,
            u2_radps: 0.0,
        };
        let r = RelativePose::from_truth(&gt, &tg);
        let want = [0.0, -1.0, -3.0];
        for (got, want) in r.p_m.iter().zip(want) {
            assert!((got - want).abs() < 1e-12, "{:?}", r.p_m);
        }
        assert!((r.psi_rel_rad - (std::f64::consts::FRAC_PI_2 - 0.5)).abs() < 1e-12);
        let t = r.to_tum();
        // Pure yaw psi_rel: q = (0, 0, sin(psi_rel/2), cos(psi_rel/2)).
        assert!((t.q_xyzw[2] - (r.psi_rel_rad / 2.0).sin()).abs() < 1e-12);
        assert!((t.q_xyzw[3] - (r.psi_rel_rad / 2.0).cos()).abs() < 1e-12);
    }
}
