//! Golden identity of Beard's 9-state filter: with `model = "beard9"` and the reference's
//! sensor figures (`tests/golden/`), the closed loop reproduces, bit for bit, the log of the
//! dedicated 9-state implementation that the filter generic over its state layout replaces,
//! on the reference's drag-free airframe.
//!
//! The expected hashes are FNV-1a 64 of that implementation's `log.csv` (git commit 34eaf95,
//! `tagloop sim --scenario NAME --duration 4 --no-video --out DIR`); two short scenarios keep
//! the test cheap.

use std::path::Path;
use tagloop::sim::{self, output, Scenario, SimOptions};

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn golden(name: &str, expected: u64) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let mut s = Scenario::resolve(name).expect("embedded scenario");
    s.duration_s = 4.0;
    s.settle_s = s.settle_s.min(2.0);
    s.models.sensors = Some(dir.join("sensors_seed.toml"));
    s.models.estimator = Some(dir.join("estimator_beard9.toml"));
    s.models.airframe = Some(crate::support::golden::reference_airframe());
    let res = sim::run(s, SimOptions::default()).expect("sim");
    let tmp =
        std::env::temp_dir().join(format!("tagloop_golden_{}_{name}.csv", std::process::id()));
    output::write_csv(&tmp, &res.log).expect("write log");
    let bytes = std::fs::read(&tmp).expect("read log");
    let _ = std::fs::remove_file(&tmp);
    assert_eq!(
        fnv1a(&bytes),
        expected,
        "{name}: beard9 log differs from the pinned log ({} bytes)",
        bytes.len()
    );
}

#[test]
fn beard9_reproduces_main_on_gust() {
    golden("gust", 0x586c_8a10_db40_f55f);
}

#[test]
fn beard9_reproduces_main_on_gyro_bias() {
    golden("gyro-bias", 0x1fa4_6f37_8eb8_5643);
}
