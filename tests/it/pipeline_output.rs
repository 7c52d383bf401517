//! Report JSON shape, per-frame CSV and histogram PNG.

use crate::support::pipeline::{pass, sleepy};
use std::time::Duration;
use tagloop::pipeline::{
    plot_latency_histograms, plot_latency_histograms_unlabelled, source_fn, stage_fn,
    write_frames_csv, write_frames_csv_to, FrameRequest, Mode, NullSink, Pipeline, PipelineConfig,
    RunSummary, Stage, StageError, StageSummary, Stamped,
};

/// A detector that reports an ROI hit rate.
struct RoiDetect;
impl Stage for RoiDetect {
    type In = u64;
    type Out = u64;
    fn name(&self) -> &'static str {
        "roi-detect"
    }
    fn process(&mut self, f: Stamped<u64>) -> Result<Option<u64>, StageError> {
        Ok(Some(f.payload))
    }
    fn summary(&self) -> StageSummary {
        StageSummary {
            roi_hit_rate: Some(0.75),
        }
    }
}

fn run_small() -> RunSummary {
    // 500 Hz: a 2 ms period leaves room for the 50 us estimator even when the tests of this
    // file share the 2 cores. Frames can still be evicted under a scheduling stall, but the
    // last frame (seq 59, not filtered) is never evicted, so at least one command comes out.
    let config = PipelineConfig::new(Mode::Paced { rate_hz: 500.0 }).with_max_frames(60);
    Pipeline::new(
        source_fn::<u64, u64, _>("counter", |r: FrameRequest| Ok(Some(r.seq))),
        RoiDetect,
        sleepy::<u64>("estimate", Duration::from_micros(50)),
        stage_fn("control", |f: Stamped<u64>| {
            Ok((f.seq % 10 != 4).then_some(f.payload))
        }),
        NullSink::default(),
        config,
    )
    .run()
    .expect("run")
    .summary
}

#[test]
fn report_json_has_exactly_the_documented_keys() {
    let s = run_small();
    let v = serde_json::to_value(s.report).expect("json");
    let keys = |v: &serde_json::Value| {
        let mut k: Vec<String> = v.as_object().expect("object").keys().cloned().collect();
        k.sort();
        k
    };
    assert_eq!(
        keys(&v),
        [
            "dropped",
            "e2e_us",
            "frames",
            "roi_hit_rate",
            "stages",
            "throughput_fps",
            "warmup_frames"
        ]
    );
    let pct = ["max", "min", "p50", "p90", "p99", "p999"];
    assert_eq!(keys(&v["e2e_us"]), pct);
    assert_eq!(
        keys(&v["stages"]),
        ["control_us", "detect_us", "estimate_us", "queue_us"]
    );
    for st in ["control_us", "detect_us", "estimate_us", "queue_us"] {
        assert_eq!(keys(&v["stages"][st]), pct);
    }
    assert_eq!(v["roi_hit_rate"], 0.75);
    assert_eq!(v["frames"], 60);
    // 6 of 60 frames are filtered by the controller.
    assert!(v["dropped"].as_u64().is_some_and(|d| d >= 6));
    let e = s.report.e2e_us;
    assert!(
        e.min <= e.p50 && e.p50 <= e.p90 && e.p90 <= e.p99 && e.p99 <= e.p999 && e.p999 <= e.max
    );
    assert!(
        s.counters.completed >= 1,
        "the last frame always completes: {:?}",
        s.counters
    );
    // The estimator sleeps 50 us, so e2e is at least that (3-digit HDR rounding aside).
    assert!(e.min >= 49.9, "{e:?}");
    // Round trip.
    let back: tagloop::pipeline::LatencyReport = serde_json::from_value(v).expect("parse");
    assert_eq!(back, s.report);
}

#[test]
fn csv_has_one_row_per_frame() {
    let s = run_small();
    let mut buf = Vec::new();
    write_frames_csv_to(&mut buf, &s.records).expect("csv");
    let text = String::from_utf8(buf).expect("utf8");
    let mut rd = csv::Reader::from_reader(text.as_bytes());
    let headers = rd.headers().expect("headers").clone();
    assert_eq!(headers.get(0), Some("seq"));
    assert_eq!(headers.get(1), Some("fate"));
    assert!(headers.iter().any(|h| h == "e2e_us"));
    let rows: Vec<csv::StringRecord> = rd.records().map(|r| r.expect("row")).collect();
    assert_eq!(rows.len(), 60);
    let e2e_col = headers.iter().position(|h| h == "e2e_us").expect("col");
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r.get(0), Some(i.to_string().as_str()));
        let completed = r.get(1) == Some("completed");
        assert_eq!(completed, !r.get(e2e_col).unwrap_or("").is_empty(), "{r:?}");
        if i % 10 == 4 {
            // Filtered by the controller, or dropped earlier.
            assert!(!completed);
        }
    }
    let dir = std::env::temp_dir().join(format!("tagloop-csv-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("frames.csv");
    write_frames_csv(&path, &s.records).expect("file");
    assert_eq!(std::fs::read_to_string(&path).expect("read"), text);
    let bad = dir.join("no-such-dir").join("frames.csv");
    let err = write_frames_csv(&bad, &s.records).expect_err("missing directory");
    assert!(err.to_string().contains("no-such-dir"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn histogram_png_is_written_with_and_without_labels() {
    let s = run_small();
    let dir = std::env::temp_dir().join(format!("tagloop-png-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let a = dir.join("labelled.png");
    let info = plot_latency_histograms(&a, &s.histograms, (800, 900)).expect("plot");
    let b = dir.join("plain.png");
    plot_latency_histograms_unlabelled(&b, &s.histograms, (400, 500)).expect("plot");
    let ia = image::open(&a).expect("decodes");
    let ib = image::open(&b).expect("decodes");
    assert_eq!((ia.width(), ia.height()), (800, 900));
    assert_eq!((ib.width(), ib.height()), (400, 500));
    // Something was drawn: not all pixels are white.
    let rgb = ib.to_rgb8();
    assert!(rgb.pixels().any(|p| p.0 != [255, 255, 255]));
    if info.font.is_some() {
        assert_ne!(std::fs::read(&a).ok(), None);
    }
    let _ = std::fs::remove_dir_all(&dir);
    let _ = pass::<u64>("unused");
}

#[test]
fn warmup_frames_are_counted_but_not_timed() {
    let mut config = PipelineConfig::new(Mode::Paced { rate_hz: 500.0 }).with_max_frames(60);
    config.warmup_frames = 20;
    let s = Pipeline::new(
        source_fn::<u64, u64, _>("counter", |r: FrameRequest| Ok(Some(r.seq))),
        pass::<u64>("detect"),
        pass::<u64>("estimate"),
        pass::<u64>("control"),
        NullSink::default(),
        config,
    )
    .run()
    .expect("run")
    .summary;
    assert!(s.counters.is_conserved());
    assert_eq!(s.report.frames, 60);
    assert_eq!(s.report.warmup_frames, 20);
    let timed = s
        .records
        .iter()
        .filter(|r| r.meta.seq >= 20 && r.e2e_ns().is_some())
        .count() as u64;
    assert!(timed >= 1, "the last frame always completes");
    assert_eq!(s.histograms.e2e.len(), timed);
    assert_eq!(s.histograms.stages[0].len(), timed);
}
