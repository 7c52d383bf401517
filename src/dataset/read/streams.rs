//! The per-stream CSV parsers (`cam0`, `imu0`, `altimeter0`, ground truth, `target0`,
//! `tags.csv`): each row checked and typed, bad rows reported as [`Problem`]s.

use super::*;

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
        let max = crate::limits::MAX_ALTIMETER_RANGE_M;
        if range_m < 0.0 {
            return Err(format!(
                "range {} m is negative",
                crate::limits::readable(range_m)
            ));
        }
        if range_m > max {
            return Err(format!(
                "range {} m is beyond the plausible {max} m",
                crate::limits::readable(range_m)
            ));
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
