//! One chain for the sim and `eval`: a sequence recorded from the moving-robot landing (the
//! landing pad's nested tag included) and evaluated gives the estimate the sim flew on, row
//! for row. The recording is lossless (PNG frames, round-trip floats), so the only difference
//! left is the clock: the sim's `k * dt` seconds against the recording's integer nanoseconds,
//! which moves an event time by at most one ulp (~1e-17 s at 20 s) — far below the 1e-9
//! tolerance, which a different event order, a missed tag switch or a different search
//! window would exceed by orders of magnitude (the innovations are centimetres).

use tagloop::dataset::eval::{evaluate, EvalOptions};
use tagloop::dataset::record::{record_observed, RecordOptions};
use tagloop::dataset::Sequence;
use tagloop::sim::{LogRow, Scenario, SimObserver};

#[derive(Default)]
struct Log(Vec<LogRow>);

impl SimObserver for Log {
    fn log(&mut self, row: &LogRow) {
        self.0.push(*row);
    }
}

#[test]
fn eval_of_the_landing_recording_is_the_sims_estimate() {
    let out = crate::support::hostile::scratch("chain", "land-moving");
    let scenario = Scenario::resolve("land-moving").expect("embedded scenario");
    let latency_s = scenario.camera.latency_s;
    assert!(
        scenario.camera.delayed_fusion,
        "eval fuses at the capture time"
    );
    let mut log = Log::default();
    record_observed(scenario, &out, &RecordOptions::default(), &mut log).expect("record");

    let seq = Sequence::open(&out).expect("open the recording");
    let meta = seq.meta.as_ref().expect("dataset.yaml");
    assert_eq!(meta.extra_tags.len(), 1, "the nested tag is recorded");
    let opts = EvalOptions {
        latency_s,
        ..EvalOptions::default()
    };
    let res = evaluate(&seq, &opts).expect("eval");

    // The sim switched to the nested tag, so the comparison covers the plate's tags.
    // (Below ~0.76 m the tracker follows the nested tag: the big one overflows the image.)
    let lowest_m = log
        .0
        .iter()
        .map(|r| -r.truth_x[2])
        .fold(f64::INFINITY, f64::min);
    assert!(lowest_m < 0.5, "the run descends to {lowest_m} m only");

    let rows: Vec<&LogRow> = log.0.iter().filter(|r| r.est_initialized).collect();
    assert_eq!(
        rows.len(),
        res.samples.len(),
        "one estimate per IMU sample once initialised, in both"
    );
    let mut worst = 0.0f64;
    for (row, s) in rows.iter().zip(&res.samples) {
        let t_ns = (row.t_s * 1e9).round() as u64;
        assert_eq!(t_ns, s.t_ns, "same IMU instants");
        for k in 0..9 {
            let d = (row.est_x[k] - s.est_x[k]).abs();
            worst = worst.max(d);
            assert!(
                d <= 1e-9,
                "t = {} s, state {k}: sim {} vs eval {}",
                row.t_s,
                row.est_x[k],
                s.est_x[k]
            );
        }
    }
    eprintln!(
        "eval vs sim: {} rows, largest state difference {worst:e}",
        rows.len()
    );
}
