//! Seeded CLI fuzzing: random and mutated PNG, JPEG, CSV, YAML and TOML inputs and
//! random flag values, each run of the built binary killed after a timeout. Asserts: no
//! death by signal (segfault, abort), no run past the timeout (hang), and under `--json`
//! nothing but JSON objects on stdout. Bounded: a fixed seed and a fixed number of cases
//! per input kind (about 20 s in total on two loaded cores).

use crate::support::dataset::copy_dir;

use crate::support::hostile::{jpeg_bytes, sample, scenario_text, scratch, tagloop, Run};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::time::Duration;

const SEED: u64 = 13;
/// Every fuzzed command either refuses its input at once or runs a few seconds of work;
/// 30 s only trips on a hang (the longest case, a short `sim`, takes ~1 s).
const TIMEOUT: Duration = Duration::from_secs(30);

fn check(r: &Run, json: bool) {
    assert!(
        r.signal.is_none(),
        "killed by signal {:?}: {r:#?}",
        r.signal
    );
    assert!(!r.timed_out, "hung (> {TIMEOUT:?}): {r:#?}");
    assert!(matches!(r.code, Some(0) | Some(1) | Some(2)), "{r:#?}");
    if json {
        r.json_lines();
    }
    assert!(!r.stderr.contains("panicked"), "Rust panic: {r:#?}");
}

/// Flips, inserts, deletes or truncates a few bytes.
fn mutate(rng: &mut ChaCha8Rng, bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..rng.gen_range(1..6) {
        if b.is_empty() {
            b.push(rng.gen());
            continue;
        }
        let i = rng.gen_range(0..b.len());
        match rng.gen_range(0..5) {
            0 => b[i] ^= 1 << rng.gen_range(0..8),
            1 => b[i] = rng.gen(),
            2 => b.insert(i, rng.gen()),
            3 => {
                b.remove(i);
            }
            _ => b.truncate(i),
        }
    }
    b
}

/// A random image file: a random-size PNG (often tiny or thin), a PNG or JPEG mutated, or
/// bytes of noise.
fn image_file(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let (w, h) = match rng.gen_range(0..3) {
        0 => (rng.gen_range(1..8), rng.gen_range(1..8)),
        1 => (rng.gen_range(1..300), rng.gen_range(1..5)),
        _ => (rng.gen_range(1..120), rng.gen_range(1..120)),
    };
    let img = image::GrayImage::from_fn(w, h, |x, y| image::Luma([((x ^ y) * 37) as u8]));
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    match rng.gen_range(0..5) {
        0 | 1 => png,
        2 => mutate(rng, &png),
        3 => {
            let j = jpeg_bytes(rng.gen_range(16..96), rng.gen_range(16..96));
            mutate(rng, &j)
        }
        _ => (0..rng.gen_range(0..200)).map(|_| rng.gen()).collect(),
    }
}

#[test]
fn detect_survives_random_and_mutated_images() {
    let d = scratch("cli_fuzz", "images");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    // 16 runs of 6 files each (an invocation reads several, as users do).
    for run in 0..16 {
        let mut names = Vec::new();
        for k in 0..6 {
            let ext = ["png", "jpg", "gif"][rng.gen_range(0..3)];
            let name = format!("r{run}_{k}.{ext}");
            std::fs::write(d.join(&name), image_file(&mut rng)).unwrap();
            names.push(name);
        }
        let detector = if run % 2 == 1 && tagloop::detect::is_available("opencv") {
            "opencv"
        } else {
            "apriltag"
        };
        let decimate = ["1", "1.5", "2", "3", "4"][rng.gen_range(0..5)];
        let mut args: Vec<&str> = names.iter().map(String::as_str).collect();
        args.splice(0..0, ["detect"]);
        args.extend(["--json", "--detector", detector, "--decimate", decimate]);
        let r = tagloop(&args, &d, TIMEOUT);
        check(&r, true);
        assert_eq!(
            r.json_lines().len(),
            names.len(),
            "one line per file: {r:#?}"
        );
    }
}

/// A random number as a flag value: ordinary, zero, negative, huge, tiny, NaN, garbage.
fn number(rng: &mut ChaCha8Rng) -> String {
    match rng.gen_range(0..9) {
        0 => "0".into(),
        1 => format!("-{}", rng.gen_range(1..1000)),
        2 => "1e308".into(),
        3 => "1e-9".into(),
        4 => "nan".into(),
        5 => "18446744073709551615".into(),
        6 => "x1".into(),
        7 => format!("{}", rng.gen_range(1..5)),
        _ => format!("{:.3}", rng.gen_range(0.0..2.0)),
    }
}

#[test]
fn flags_with_random_values_fail_cleanly() {
    let d = scratch("cli_fuzz", "flags");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 1);
    // (command, flag) pairs; the other flags keep every run short.
    const SHORT_SIM: &[&str] = &[
        "sim",
        "--detector",
        "truth",
        "--no-video",
        "--duration",
        "0.5",
    ];
    let cases: &[(&[&str], &str)] = &[
        (SHORT_SIM, "--runs"),
        (SHORT_SIM, "--seed"),
        (&["sim", "--detector", "truth", "--no-video"], "--duration"),
        (
            &["bench", "latency", "--frames", "40", "--mode", "flat-out"],
            "--rate",
        ),
        (
            &["bench", "latency", "--rate", "100", "--mode", "flat-out"],
            "--frames",
        ),
        (
            &["bench", "detect", "--frames", "3", "--distinct", "2"],
            "--tag-px",
        ),
        (&["bench", "detect", "--frames", "3"], "--distinct"),
        (&["bench", "detect", "--distinct", "2"], "--frames"),
        (
            &["bench", "detect", "--frames", "3", "--distinct", "2"],
            "--decimate",
        ),
        (&["bench", "dynamics", "--steps", "1000"], "--repeats"),
        (
            &["bench", "render", "--frames", "2", "--resolution", "64x48"],
            "--altitude",
        ),
        (
            &["record", "--duration", "0.5", "--resolution", "64x48"],
            "--seed",
        ),
    ];
    for (i, (base, flag)) in cases.iter().enumerate() {
        for k in 0..2 {
            let out = format!("out{i}_{k}");
            let value = number(&mut rng);
            // `--flag=value`, so that a negative value is not taken for a flag.
            let flag_value = format!("{flag}={value}");
            let mut args: Vec<&str> = base.to_vec();
            args.extend(["--json", &flag_value]);
            // Writers get a fresh directory each; `bench detect`/`dynamics` take no --out.
            if matches!(base[0], "sim" | "record") || base[1] == "latency" {
                args.extend(["--out", &out]);
            }
            let r = tagloop(&args, &d, TIMEOUT);
            check(&r, true);
        }
    }
}

#[test]
fn scenario_toml_mutations_fail_cleanly() {
    let d = scratch("cli_fuzz", "toml");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 2);
    let base = scenario_text("hover");
    let edits = [
        ("duration_s = 20.0", "duration_s = "),
        ("start_ned_m = [0.3, -0.2, -3.3]", "start_ned_m = "),
        ("rate_hz = 30.0", "rate_hz = "),
        ("latency_s = 0.030", "latency_s = "),
        ("height_m = 3.0", "height_m = "),
    ];
    for k in 0..16 {
        let text = if k % 2 == 0 {
            let (from, key) = edits[rng.gen_range(0..edits.len())];
            let v = match rng.gen_range(0..4) {
                0 => format!("[{}, 0, -3]", number(&mut rng)),
                1 => number(&mut rng),
                2 => "\"x\"".into(),
                _ => format!("[{}, {}]", number(&mut rng), number(&mut rng)),
            };
            base.replace(from, &format!("{key}{v}"))
        } else {
            String::from_utf8_lossy(&mutate(&mut rng, base.as_bytes())).into_owned()
        };
        let name = format!("s{k}.toml");
        std::fs::write(d.join(&name), text).unwrap();
        let out = format!("o{k}");
        let r = tagloop(
            &[
                "sim",
                "--scenario",
                &name,
                "--detector",
                "truth",
                "--duration",
                "0.5",
                "--no-video",
                "--json",
                "--out",
                &out,
            ],
            &d,
            TIMEOUT,
        );
        check(&r, true);
        if r.code != Some(0) {
            assert!(r.stderr.contains(&name), "names the file: {r:#?}");
        }
    }
}

/// The sequence files mutated, one per case in turn.
const SEQUENCE_FILES: &[&str] = &[
    "mav0/imu0/data.csv",
    "mav0/cam0/data.csv",
    "mav0/cam0/sensor.yaml",
    "mav0/imu0/sensor.yaml",
    "dataset.yaml",
    "mav0/state_groundtruth_estimate0/data.csv",
];

#[test]
fn eval_survives_mutated_sequences() {
    let d = scratch("cli_fuzz", "seq");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 3);
    let original = d.join("original");
    copy_dir(&sample(), &original);
    for k in 0..12 {
        let seq = d.join(format!("s{k}"));
        copy_dir(&original, &seq);
        let rel = SEQUENCE_FILES[k % SEQUENCE_FILES.len()];
        let p = seq.join(rel);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, mutate(&mut rng, &bytes)).unwrap();
        // Every other case also damages one frame.
        if k % 2 == 1 {
            let frames: Vec<_> = std::fs::read_dir(seq.join("mav0/cam0/data"))
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            let f = &frames[rng.gen_range(0..frames.len())];
            let b = std::fs::read(f).unwrap();
            std::fs::write(f, mutate(&mut rng, &b)).unwrap();
        }
        let seq_arg = seq.to_str().unwrap().to_string();
        let out = format!("ev{k}");
        let r = tagloop(&["eval", &seq_arg, "--json", "--out", &out], &d, TIMEOUT);
        check(&r, true);
        assert!(Path::new(&seq).exists());
    }
}

/// `export` then `import` with mutated bag bytes, `mc` with random flag values and
/// `mc merge` of mutated parts: no crash, no hang, JSON only on stdout.
#[test]
fn bags_and_batches_survive_mutations() {
    let d = scratch("cli_fuzz", "bags");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 4);
    let seq = d.join("seq");
    copy_dir(&sample(), &seq);
    let r = tagloop(
        &["export", "seq", "--ros2", "bag.mcap", "--json"],
        &d,
        TIMEOUT,
    );
    check(&r, true);
    let bag = std::fs::read(d.join("bag.mcap")).unwrap_or_default();
    for k in 0..6 {
        let name = format!("b{k}.mcap");
        std::fs::write(d.join(&name), mutate(&mut rng, &bag)).unwrap();
        let out = format!("imp{k}");
        let r = tagloop(&["import", &name, "--out", &out, "--json"], &d, TIMEOUT);
        check(&r, true);
    }
    for (k, flag) in ["--image-topic", "--imu-topic"].iter().enumerate() {
        let v = ["", "/camera/image_raw", " "][rng.gen_range(0..3)];
        let flag_value = format!("{flag}={v}");
        let out = format!("exp{k}.mcap");
        let r = tagloop(
            &["export", "seq", "--ros2", &out, "--json", &flag_value],
            &d,
            TIMEOUT,
        );
        check(&r, true);
    }
    const MC: &[&str] = &["mc", "hover", "--detector", "truth", "--duration", "0.3"];
    for (k, flag) in ["--runs", "--shard", "--shard-count", "--seed"]
        .iter()
        .enumerate()
    {
        let value = if *flag == "--shard" {
            format!("{}/{}", number(&mut rng), number(&mut rng))
        } else {
            number(&mut rng)
        };
        let flag_value = format!("{flag}={value}");
        let out = format!("mc{k}");
        let mut args = MC.to_vec();
        if *flag != "--runs" {
            args.extend(["--runs", "2"]);
        }
        args.extend(["--json", "--out", &out, &flag_value]);
        check(&tagloop(&args, &d, TIMEOUT), true);
    }
    let r = tagloop(
        &[MC, &["--runs", "2", "--out", "parts", "--json"][..]].concat(),
        &d,
        TIMEOUT,
    );
    check(&r, true);
    let part = std::fs::read(d.join("parts/part-00000-of-00001.parquet")).unwrap_or_default();
    for k in 0..4 {
        let m = d.join(format!("merge{k}"));
        std::fs::create_dir_all(&m).unwrap();
        std::fs::write(
            m.join("part-00000-of-00001.parquet"),
            mutate(&mut rng, &part),
        )
        .unwrap();
        let dir = format!("merge{k}");
        check(
            &tagloop(&["mc", "merge", &dir, "--json"], &d, TIMEOUT),
            true,
        );
    }
}

/// The landing scenario's own fields given random values.
#[test]
fn landing_fields_fail_cleanly() {
    let d = scratch("cli_fuzz", "landing");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 5);
    // The scenario names its target model relative to itself.
    std::fs::write(
        d.join("target-landing.toml"),
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("models/target-landing.toml"))
            .unwrap(),
    )
    .unwrap();
    let base =
        scenario_text("land-moving").replace("../target-landing.toml", "target-landing.toml");
    let keys = [
        "settle_radius_m = 0.08",
        "descent_time_constant_s = 3.0",
        "max_descent_rate_mps = 0.5",
        "final_height_m = 0.25",
        "commit_height_m = 0.4",
        "max_attempts = 3",
        "max_vz_mps = 0.5",
        "max_tilt_rad = 0.26",
        "feet_below_cg_m = 0.12",
        "feet_half_span_m = 0.12",
    ];
    for (k, from) in keys.iter().enumerate() {
        let key = from.split(" = ").next().unwrap();
        let text = base.replace(from, &format!("{key} = {}", number(&mut rng)));
        let name = format!("l{k}.toml");
        std::fs::write(d.join(&name), text).unwrap();
        let out = format!("o{k}");
        let r = tagloop(
            &[
                "sim",
                "--scenario",
                &name,
                "--detector",
                "truth",
                "--duration",
                "0.5",
                "--no-video",
                "--json",
                "--out",
                &out,
            ],
            &d,
            TIMEOUT,
        );
        check(&r, true);
        if r.code != Some(0) {
            assert!(r.stderr.contains(&name), "names the file: {r:#?}");
        }
    }
}
