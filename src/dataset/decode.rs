//! Parallel, bounded-memory frame decoding ahead of a sequential consumer.
//!
//! A sliding window: a producer thread spawns one rayon task per frame, each delivering its
//! result into its own one-shot slot, and queues the slots in frame order in a channel of
//! capacity `window`. The caller's thread takes the slots in order and waits on each. So up
//! to `window` frames are decoded ahead on all cores while the consumer works, there is no
//! per-chunk barrier (a slow frame delays only itself), and at most `window + 1` decoded
//! images are alive however long the sequence is (`(window + 1) * W * H` bytes).
//!
//! Each frame is claimed once (an atomic flag): when the consumer reaches a frame that no
//! worker has started, it decodes it itself instead of sleeping until a worker gets to it.
//! On an idle machine the workers stay ahead and the consumer never decodes; on a saturated
//! one (no spare core) this keeps the pipeline as fast as plain sequential decoding, where a
//! sleeping consumer would pay a scheduler wake-up per frame.

use super::read::{Problem, Sequence};
use crossbeam_channel::{bounded, Receiver, TryRecvError};
use image::GrayImage;
use std::sync::atomic::{AtomicBool, Ordering};

type Slot = Receiver<Result<GrayImage, Problem>>;

/// Decodes every frame of `seq` in parallel and calls `consume(i, result)` for `i = 0, 1,
/// ...` in order on the calling thread. A frame that fails to decode arrives as `Err` (the
/// consumer records it and goes on). If `consume` returns `Err`, decoding stops (frames
/// already in flight finish and are dropped) and the error is returned. `window` (frames
/// decoded ahead) is clamped to at least 1; 2-4 times the core count is plenty.
pub fn for_each_frame_in_order<E, F>(seq: &Sequence, window: usize, mut consume: F) -> Result<(), E>
where
    F: FnMut(usize, Result<GrayImage, Problem>) -> Result<(), E>,
{
    let n = seq.frames.len();
    let (order_tx, order_rx) = bounded::<Slot>(window.max(1));
    let claimed: Vec<AtomicBool> = (0..n).map(|_| AtomicBool::new(false)).collect();
    let claimed = &claimed;
    let claim = move |i: usize| !claimed[i].swap(true, Ordering::AcqRel);
    std::thread::scope(|s| {
        s.spawn(move || {
            // In place: this thread queues the slots (and blocks when the window is full)
            // while the pool's workers decode; it never occupies a worker itself.
            rayon::in_place_scope(|scope| {
                for i in 0..n {
                    let (tx, rx) = bounded(1);
                    if order_tx.send(rx).is_err() {
                        return; // the consumer stopped
                    }
                    scope.spawn(move |_| {
                        if claim(i) {
                            let _ = tx.send(seq.decode(i));
                        }
                    });
                }
            });
        });
        let result = (|| {
            for (i, slot) in order_rx.iter().enumerate() {
                let r = match slot.try_recv() {
                    Ok(r) => r,
                    Err(TryRecvError::Empty) if claim(i) => seq.decode(i),
                    Err(_) => slot.recv().unwrap_or_else(|_| {
                        // Only if a decode task died (a panic inside the PNG decoder).
                        Err(Problem {
                            file: seq
                                .frames
                                .get(i)
                                .map(|f| f.file.clone())
                                .unwrap_or_default(),
                            line: None,
                            reason: "decoder task failed; frame skipped".into(),
                        })
                    }),
                };
                consume(i, r)?;
            }
            Ok(())
        })();
        drop(order_rx); // unblocks the producer if we stopped early
        result
    })
}
