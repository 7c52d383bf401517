//! Results do not depend on when the flight happened: the shipped sample with every stamp
//! moved to a Unix-epoch date (+1,766,390,000 s, a December 2025 flight; ROS 2 and EuRoC
//! recordings carry such stamps) evaluates to the same numbers, bit for bit, as the sample
//! with stamps from zero — through the EuRoC folder and through a ROS 2 bag. An `f64` of
//! seconds at 1.77e9 s resolves 0.24 us; without the run's epoch subtracted once, the
//! filter's time steps would carry that rounding.

use crate::support::dataset::copy_dir;
use crate::support::hostile::scratch;
use std::path::{Path, PathBuf};
use tagloop::dataset::eval::{evaluate, EvalOptions, EvalResult};
use tagloop::dataset::Sequence;

const SHIFT_NS: u64 = 1_766_390_000 * 1_000_000_000;

fn sample_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/sample")
}

/// Adds `SHIFT_NS` to the first column of every data line of a CSV stream.
fn shift_csv(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap();
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            if l.starts_with('#') || l.is_empty() {
                return l.to_string();
            }
            let (t, rest) = l.split_once(',').unwrap();
            let t: u64 = t.parse().unwrap();
            format!("{},{rest}", t + SHIFT_NS)
        })
        .collect();
    std::fs::write(path, out.join("\n") + "\n").unwrap();
}

/// The sample, its stamps shifted (frame file names stay: `data.csv` lists them).
fn shifted_sample(name: &str) -> PathBuf {
    let dir = scratch("epoch", name).join("seq");
    copy_dir(&sample_dir(), &dir);
    for f in [
        "imu0/data.csv",
        "cam0/data.csv",
        "cam0/tags.csv",
        "altimeter0/data.csv",
        "state_groundtruth_estimate0/data.csv",
        "target0/data.csv",
    ] {
        shift_csv(&dir.join("mav0").join(f));
    }
    dir
}

fn assert_same(a: &EvalResult, b: &EvalResult) {
    assert_eq!(a.samples.len(), b.samples.len());
    assert!(!a.samples.is_empty());
    for (x, y) in a.samples.iter().zip(&b.samples) {
        assert_eq!(x.t_ns + SHIFT_NS, y.t_ns);
        for k in 0..9 {
            assert_eq!(
                x.est_x[k].to_bits(),
                y.est_x[k].to_bits(),
                "t = {} ns, state {k}: {} vs {}",
                x.t_ns,
                x.est_x[k],
                y.est_x[k]
            );
            assert_eq!(x.est_sigma[k].to_bits(), y.est_sigma[k].to_bits());
        }
    }
    let (ra, rb) = (&a.report, &b.report);
    for (name, x, y) in [
        ("pos_rmse_m", ra.pos_rmse_m, rb.pos_rmse_m),
        ("pos_rmse_xy_m", ra.pos_rmse_xy_m, rb.pos_rmse_xy_m),
        ("pos_rmse_z_m", ra.pos_rmse_z_m, rb.pos_rmse_z_m),
        ("att_rmse_rad", ra.att_rmse_rad, rb.att_rmse_rad),
    ] {
        let (x, y) = (x.expect(name), y.expect(name));
        assert_eq!(x.to_bits(), y.to_bits(), "{name}: {x} vs {y}");
    }
    assert_eq!(ra.detections, rb.detections);
}

#[test]
fn shifted_stamps_give_the_same_eval_through_euroc() {
    let base = evaluate(
        &Sequence::open(sample_dir()).unwrap(),
        &EvalOptions::default(),
    )
    .unwrap();
    let shifted_dir = shifted_sample("euroc");
    let shifted = Sequence::open(&shifted_dir).unwrap();
    assert_eq!(shifted.clock().epoch_ns(), SHIFT_NS);
    let moved = evaluate(&shifted, &EvalOptions::default()).unwrap();
    assert_same(&base, &moved);
}

#[cfg(feature = "mcap")]
#[test]
fn shifted_stamps_give_the_same_eval_through_a_ros2_bag() {
    use tagloop::dataset::eval::NoEvalObserver;
    use tagloop::rosbag::export::{export, ExportOptions};
    use tagloop::rosbag::import::{evaluate_bag, ImportOptions};
    let dir = scratch("epoch", "bag");
    let bag_of = |seq_dir: &Path, name: &str| {
        let out = dir.join(name);
        export(
            &Sequence::open(seq_dir).unwrap(),
            &out,
            &ExportOptions::default(),
        )
        .unwrap();
        let (res, _) = evaluate_bag(
            &out,
            &ImportOptions::default(),
            &EvalOptions::default(),
            &mut NoEvalObserver,
        )
        .unwrap();
        res
    };
    let base = bag_of(&sample_dir(), "base.mcap");
    let moved = bag_of(&shifted_sample("bag-seq"), "shifted.mcap");
    assert_same(&base, &moved);
}
