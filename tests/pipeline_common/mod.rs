//! Trivial synthetic stages shared by the pipeline tests.
#![allow(dead_code)]

use std::time::Duration;
use tagloop::pipeline::{stage_fn, FnStage, StageError, Stamped};

/// The closure type of the helper stages.
pub type StageFnBox<T> = Box<dyn FnMut(Stamped<T>) -> Result<Option<T>, StageError> + Send>;

/// A stage that forwards its input unchanged.
pub fn pass<T: Send + 'static>(name: &'static str) -> FnStage<T, T, StageFnBox<T>> {
    stage_fn(name, Box::new(|f: Stamped<T>| Ok(Some(f.payload))))
}

/// A stage that sleeps `d` per frame, then forwards.
pub fn sleepy<T: Send + 'static>(name: &'static str, d: Duration) -> FnStage<T, T, StageFnBox<T>> {
    stage_fn(
        name,
        Box::new(move |f: Stamped<T>| {
            std::thread::sleep(d);
            Ok(Some(f.payload))
        }),
    )
}

/// Check that every frame 0..n has exactly one record.
pub fn assert_each_frame_once(records: &[tagloop::pipeline::FrameRecord], n: u64) {
    assert_eq!(records.len() as u64, n, "one record per produced frame");
    for (i, r) in records.iter().enumerate() {
        assert_eq!(
            r.meta.seq, i as u64,
            "records sorted by seq, no gaps, no repeats"
        );
    }
}
