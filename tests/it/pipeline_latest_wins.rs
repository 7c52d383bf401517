//! Latest-wins: with a slow stage the age of the frame being processed stays bounded, it does
//! not grow with the length of the run.

use crate::support::pipeline::pass;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tagloop::pipeline::{
    frame_queue, source_fn, stage_fn, FrameRequest, Mode, NullSink, Overflow, Pipeline,
    PipelineConfig, SendOutcome, Stamped,
};

/// Runs `n` frames from a 1 kHz source through a 3 ms detector with input queues of
/// `capacity`; returns, for every frame the detector started, its age in frames (newest seq
/// the source has made minus the frame's seq).
fn ages_in_frames(n: u64, capacity: usize) -> Vec<u64> {
    let newest = Arc::new(AtomicU64::new(0));
    let ages = Arc::new(Mutex::new(Vec::new()));
    let (n1, n2, a2) = (newest.clone(), newest.clone(), ages.clone());
    let source = source_fn::<u64, u64, _>("counter", move |r: FrameRequest| {
        n1.store(r.seq, Ordering::SeqCst);
        Ok(Some(r.seq))
    });
    let detect = stage_fn("slow-detect", move |f: Stamped<u64>| {
        let age = n2.load(Ordering::SeqCst).saturating_sub(f.seq);
        a2.lock()
            .map_err(|_| tagloop::pipeline::StageError::new("poisoned"))?
            .push(age);
        std::thread::sleep(Duration::from_millis(3));
        Ok(Some(f.payload))
    });
    let mut config = PipelineConfig::new(Mode::Paced { rate_hz: 1000.0 }).with_max_frames(n);
    config.queue_capacity = capacity;
    let out = Pipeline::new(
        source,
        detect,
        pass::<u64>("estimate"),
        pass::<u64>("control"),
        NullSink::default(),
        config,
    )
    .run()
    .expect("run succeeds");
    assert!(out.summary.counters.is_conserved());
    let v = ages.lock().expect("not poisoned").clone();
    v
}

fn median(v: &[u64]) -> u64 {
    let mut s = v.to_vec();
    s.sort_unstable();
    s.get(s.len() / 2).copied().unwrap_or(0)
}

#[test]
fn frame_age_does_not_grow_with_run_length() {
    // The detector takes 3 ms per frame, frames arrive every 1 ms. With latest-wins and
    // capacity 1 it always takes the newest frame: age 0-1 frames (the source announces a
    // frame just before releasing it), whatever the run length. Medians allow for a few
    // frames delayed by scheduling stalls; the max bound (40 frames = a 40 ms stall) is
    // still far below the FIFO's growth checked at the end.
    const MEDIAN_BOUND: u64 = 3;
    const MAX_BOUND: u64 = 40;
    let short = ages_in_frames(100, 1);
    let long = ages_in_frames(400, 1);
    assert!(long.len() > short.len());
    assert!(median(&short) <= MEDIAN_BOUND, "short run ages {short:?}");
    assert!(median(&long) <= MEDIAN_BOUND, "long run ages {long:?}");
    let tail = &long[long.len() * 3 / 4..];
    assert!(median(tail) <= MEDIAN_BOUND, "tail ages {tail:?}");
    assert!(
        long.iter().all(|&a| a <= MAX_BOUND),
        "long run ages {long:?}"
    );

    // Control: a queue too long to ever fill behaves as a FIFO, and there the age does grow
    // with the run (about 2 frames per processed frame: ~130 when the source stops after
    // 200 frames, then it drains), so the assertions above are not vacuous.
    let fifo = ages_in_frames(200, 1024);
    let fifo_max = fifo.iter().copied().max().unwrap_or(0);
    assert!(fifo_max > 2 * MAX_BOUND, "FIFO ages {fifo:?}");
}

#[test]
fn full_queue_evicts_the_oldest() {
    let (_shutdown_tx, shutdown_rx) = crossbeam_channel::bounded::<()>(0);
    let (tx, rx) = frame_queue::<u32>(2, Overflow::LatestWins, shutdown_rx);
    assert_eq!(tx.send(1), SendOutcome::Sent { dropped: vec![] });
    assert_eq!(tx.send(2), SendOutcome::Sent { dropped: vec![] });
    assert_eq!(tx.send(3), SendOutcome::Sent { dropped: vec![1] });
    assert_eq!(tx.send(4), SendOutcome::Sent { dropped: vec![2] });
    assert_eq!(rx.try_recv(), Ok(3));
    assert_eq!(rx.try_recv(), Ok(4));
    assert!(rx.try_recv().is_err());
}

#[test]
fn concurrent_queue_conserves_items() {
    // A producer that never waits and a consumer that is slower: every item is either
    // received (in increasing order) or handed back as dropped, exactly once.
    const M: u32 = 20_000;
    let (_shutdown_tx, shutdown_rx) = crossbeam_channel::bounded::<()>(0);
    let (tx, rx) = frame_queue::<u32>(1, Overflow::LatestWins, shutdown_rx);
    let consumer = std::thread::spawn(move || {
        let mut got = Vec::new();
        while let Ok(x) = rx.recv() {
            got.push(x);
            for _ in 0..200 {
                std::hint::spin_loop();
            }
        }
        got
    });
    let mut dropped = Vec::new();
    for i in 0..M {
        match tx.send(i) {
            SendOutcome::Sent { dropped: d } => dropped.extend(d),
            SendOutcome::Closed(_) => panic!("consumer alive"),
        }
    }
    drop(tx);
    let got = consumer.join().expect("consumer");
    assert!(got.windows(2).all(|w| w[0] < w[1]));
    let mut all: Vec<u32> = got.iter().chain(dropped.iter()).copied().collect();
    all.sort_unstable();
    assert_eq!(all, (0..M).collect::<Vec<_>>());
    assert_eq!(
        got.last(),
        Some(&(M - 1)),
        "the newest item is never dropped"
    );
}

#[test]
fn blocking_queue_unblocks_on_shutdown() {
    let (shutdown_tx, shutdown_rx) = crossbeam_channel::bounded::<()>(0);
    let (tx, _rx) = frame_queue::<u32>(1, Overflow::Block, shutdown_rx);
    assert_eq!(tx.send(1), SendOutcome::Sent { dropped: vec![] });
    let t = std::thread::spawn(move || tx.send(2));
    std::thread::sleep(Duration::from_millis(30));
    drop(shutdown_tx);
    assert_eq!(t.join().expect("sender"), SendOutcome::Closed(2));
}
