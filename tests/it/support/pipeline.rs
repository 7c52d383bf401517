//! Trivial synthetic stages shared by the pipeline tests.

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

/// Runs `f` on its own thread and returns its result; panics if it has not returned after
/// [`WATCHDOG`], so that a run which can only end through a failure shows a hang as a test
/// failure instead of a stuck suite.
pub fn watchdog<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = crossbeam_channel::bounded(1);
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(WATCHDOG) {
        Ok(v) => v,
        Err(e) => panic!("no result after {WATCHDOG:?} ({e}): the run hangs"),
    }
}

/// How long [`watchdog`] waits: a hang detector, not a performance bound. The runs it guards
/// fail after a few frames (tens of milliseconds); two minutes is thousands of times that, so
/// no load on the machine reaches it while a real hang always does.
pub const WATCHDOG: Duration = Duration::from_secs(120);
