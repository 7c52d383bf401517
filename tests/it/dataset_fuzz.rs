//! Fuzzing the CSV / YAML / PNG readers with proptest: arbitrary bytes and near-valid text
//! never panic, what is accepted obeys the reader's invariants, and valid rows round-trip.

use crate::support::dataset::*;
use proptest::prelude::*;
use std::fs;
use std::path::Path;
use tagloop::dataset::format::{fmt_f64, headers, paths};
use tagloop::dataset::read::{self, ProblemSink};
use tagloop::dataset::tum::parse_tum;
use tagloop::dataset::yaml;
use tagloop::dataset::*;

fn sink() -> ProblemSink {
    ProblemSink::new("f.csv", usize::MAX)
}

/// Every CSV parser on the same input; checks ordering and that problem lines exist.
fn all_csv_parsers(bytes: &[u8]) -> Result<(), TestCaseError> {
    let n_lines = bytes.split(|&b| b == b'\n').count();
    let mut s = sink();
    let cam = read::parse_cam0_csv(bytes, &mut s);
    prop_assert!(cam.windows(2).all(|w| w[0].1 .0 < w[1].1 .0));
    let imu = read::parse_imu_csv(bytes, &mut s);
    prop_assert!(imu.windows(2).all(|w| w[0].1.t_ns < w[1].1.t_ns));
    prop_assert!(imu.iter().all(|(_, r)| r
        .gyro_radps
        .iter()
        .chain(&r.accel_mps2)
        .all(|x| x.is_finite())));
    let alt = read::parse_altimeter_csv(bytes, &mut s);
    prop_assert!(alt
        .iter()
        .all(|(_, r)| r.range_m.is_finite() && r.range_m >= 0.0));
    let gt = read::parse_ground_truth_csv(bytes, &mut s);
    let unit =
        |r: &GroundTruthRecord| (r.q_wxyz.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() < 1e-12;
    prop_assert!(gt.iter().all(|(_, r)| unit(r)));
    let tg = read::parse_target_csv(bytes, &mut s);
    prop_assert!(tg.windows(2).all(|w| w[0].1.t_ns < w[1].1.t_ns));
    let tags = read::parse_tags_csv(bytes, &mut s);
    prop_assert!(tags
        .windows(2)
        .all(|w| (w[0].1.t_ns, w[0].1.id) < (w[1].1.t_ns, w[1].1.id)));
    prop_assert!(tags
        .iter()
        .all(|(_, r)| !r.visible || r.corners_px.iter().flatten().all(|x| x.is_finite())));
    for p in s.finish() {
        if let Some(l) = p.line {
            prop_assert!(l >= 1 && l <= n_lines, "line {l} of {n_lines}");
        }
    }
    Ok(())
}

/// CSV-ish text: fields from a vocabulary of near-valid tokens.
fn csv_like() -> impl Strategy<Value = String> {
    let field = prop_oneof![
        "[0-9]{1,20}",
        "-?[0-9]{0,3}\\.[0-9]{0,4}(e-?[0-9]{1,3})?",
        Just("nan".to_string()),
        Just("NaN".to_string()),
        Just("inf".to_string()),
        Just(String::new()),
        Just(" ".to_string()),
        Just("0".to_string()),
        Just("1".to_string()),
        Just("#timestamp [ns]".to_string()),
        Just("12.png".to_string()),
        Just("../x.png".to_string()),
        "\\PC{0,6}",
    ];
    let line = prop::collection::vec(field, 0..18).prop_map(|f| f.join(","));
    (
        prop::collection::vec(line, 0..12),
        prop::bool::ANY,
        prop::bool::ANY,
    )
        .prop_map(|(lines, crlf, trailing)| {
            let sep = if crlf { "\r\n" } else { "\n" };
            let mut s = lines.join(sep);
            if trailing {
                s.push_str(sep);
            }
            s
        })
}

/// YAML-ish text: tokens of the sensor.yaml grammar in random order.
fn yaml_like() -> impl Strategy<Value = String> {
    let tok = prop_oneof![
        Just("sensor_type: camera"),
        Just("sensor_type: imu"),
        Just("T_BS:"),
        Just("T_BS: !!opencv-matrix"),
        Just("  cols: 4"),
        Just("  rows: 4"),
        Just("  data: ["),
        Just("1.0, 0.0, 0.0, 0.0,"),
        Just("0, 0, 0, 1]"),
        Just("rate_hz: 20"),
        Just("resolution: [64, 48]"),
        Just("camera_model: pinhole"),
        Just("intrinsics: [1, 2, 3, 4]"),
        Just("distortion_model: radtan"),
        Just("distortion_coefficients: [0, 0, 0, 0]"),
        Just("- "),
        Just("["),
        Just("]"),
        Just("{"),
        Just("}"),
        Just(","),
        Just(":"),
        Just("#"),
        Just("'"),
        Just("\""),
        Just("    "),
        Just("\t"),
        Just("\n"),
        Just("\n"),
        Just("\n"),
        Just("%YAML:1.0"),
        Just("---"),
        Just("&a"),
        Just("*a"),
        Just("|"),
        Just("x: {a: [1, {b: 2}]}"),
    ];
    prop::collection::vec(tok, 0..40).prop_map(|t| t.concat())
}

fn yaml_parsers(text: &str) {
    let _ = yaml::parse(text);
    let p = Path::new("f.yaml");
    let _ = read::parse_camera_sensor(text, p);
    let _ = read::parse_imu_sensor(text, p);
    let _ = read::parse_dataset_meta(text, p);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn csv_readers_never_panic_on_bytes(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        all_csv_parsers(&bytes)?;
        let _ = parse_tum(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn csv_readers_never_panic_on_near_valid_text(text in csv_like()) {
        all_csv_parsers(text.as_bytes())?;
        let _ = parse_tum(&text.replace(',', " "));
    }

    #[test]
    fn yaml_readers_never_panic_on_text(text in "\\PC{0,300}") {
        yaml_parsers(&text);
    }

    #[test]
    fn yaml_readers_never_panic_on_near_valid_yaml(text in yaml_like()) {
        yaml_parsers(&text);
    }

    /// Valid IMU rows with arbitrary finite values within the plausible ranges (and
    /// arbitrary increasing timestamps) come back bit-exact, whatever the line endings.
    #[test]
    fn valid_imu_rows_round_trip(
        steps in prop::collection::vec(1u64..10_000_000_000, 1..30),
        values in prop::collection::vec(prop::array::uniform6(prop::num::f64::NORMAL | prop::num::f64::ZERO | prop::num::f64::SUBNORMAL), 30),
        crlf in prop::bool::ANY,
    ) {
        let mut t = 0u64;
        let mut text = format!("{}\n", headers::IMU0);
        let mut want = Vec::new();
        for (k, dt) in steps.iter().enumerate() {
            t += dt;
            // Scaled by powers of two (exact) into +-100, within both plausibility limits.
            let v = values[k].map(|x| {
                let mut x = x;
                while x.abs() > read::MAX_IMU_GYRO_RADPS {
                    x *= 0.5f64.powi(64);
                }
                x
            });
            let fields: Vec<String> = v.iter().map(|x| fmt_f64(*x)).collect();
            text.push_str(&format!("{t},{}{}", fields.join(","), if crlf { "\r\n" } else { "\n" }));
            want.push(ImuRecord { t_ns: t, gyro_radps: [v[0], v[1], v[2]], accel_mps2: [v[3], v[4], v[5]] });
        }
        let mut s = sink();
        let got: Vec<ImuRecord> = read::parse_imu_csv(text.as_bytes(), &mut s).into_iter().map(|r| r.1).collect();
        prop_assert!(s.finish().is_empty());
        prop_assert_eq!(got, want);
    }
}

#[test]
fn deep_nesting_is_an_error_not_a_stack_overflow() {
    let flow = format!("a: {}", "[".repeat(100_000));
    assert!(yaml::parse(&flow).is_err());
    let closed = format!("a: {}{}", "[".repeat(5_000), "]".repeat(5_000));
    assert!(yaml::parse(&closed).is_err());
    let block: String = (0..5_000)
        .map(|i| format!("{}k{i}:\n", " ".repeat(i)))
        .collect();
    assert!(yaml::parse(&block).is_err());
}

/// Which file a mutation hits.
const TARGETS: [&str; 9] = [
    paths::DATASET_YAML,
    paths::CAM0_SENSOR,
    paths::IMU0_SENSOR,
    paths::CAM0_CSV,
    paths::IMU0_CSV,
    paths::GROUND_TRUTH_CSV,
    paths::TARGET0_CSV,
    paths::CAM0_TAGS,
    paths::ALTIMETER0_CSV,
];

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match m {
        Mutation::Truncate(i) => bytes.truncate(i % n),
        Mutation::Flip(i, x) => {
            if !bytes.is_empty() {
                let k = i % bytes.len();
                bytes[k] ^= x | 1;
            }
        }
        Mutation::Insert(i, ins) => {
            let k = i % n;
            let k = k.min(bytes.len());
            bytes.splice(k..k, ins.iter().cloned());
        }
    }
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), any::<u8>()).prop_map(|(i, x)| Mutation::Flip(i, x)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..12))
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// A whole sequence with one to three files damaged (including a PNG): `open` returns a
    /// result, every decode returns a result, and whatever is accepted is ordered.
    #[test]
    fn damaged_sequences_never_panic(
        hits in prop::collection::vec((0usize..TARGETS.len() + 1, mutation()), 1..4),
    ) {
        let dir = fresh_dir("fuzz_damaged");
        let w = write_sequence(&dir, 3);
        for (which, m) in &hits {
            let path = if *which == TARGETS.len() {
                dir.join(paths::CAM0_DATA).join(format!("{}.png", w.frames[1]))
            } else {
                dir.join(TARGETS[*which])
            };
            let mut bytes = fs::read(&path).unwrap();
            apply(&mut bytes, m);
            fs::write(&path, bytes).unwrap();
        }
        if let Ok(seq) = Sequence::open(&dir) {
            prop_assert!(!seq.frames.is_empty() && !seq.imu.is_empty());
            prop_assert!(seq.frames.windows(2).all(|w| w[0].t_ns < w[1].t_ns));
            for i in 0..seq.frames.len() {
                let _ = seq.decode(i);
            }
            let _ = seq.ground_truth_at(w.frames[1]);
            let _ = seq.target_at(w.frames[1]);
        }
    }
}
