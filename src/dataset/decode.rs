//! Parallel, bounded-memory frame decoding ahead of a sequential consumer.
//!
//! A producer thread decodes chunks of `chunk` consecutive frames with rayon (all cores)
//! and hands each finished chunk through a channel of capacity one to the caller's thread,
//! which consumes the frames strictly in order. At most three chunks are alive at once (one
//! being consumed, one queued, one being decoded), so memory is bounded by
//! `3 * chunk * W * H` bytes however long the sequence is, and decoding of chunk `k + 1`
//! overlaps the consumer's work on chunk `k`.

use super::read::{Problem, Sequence};
use crossbeam_channel::bounded;
use image::GrayImage;
use rayon::prelude::*;

/// Decodes every frame of `seq` in parallel and calls `consume(i, result)` for `i = 0, 1,
/// ...` in order on the calling thread. A frame that fails to decode arrives as `Err` (the
/// consumer records it and goes on). If `consume` returns `Err`, decoding stops and the error
/// is returned. `chunk` is clamped to at least 1; 2-4 times the core count is plenty.
pub fn for_each_frame_in_order<E, F>(seq: &Sequence, chunk: usize, mut consume: F) -> Result<(), E>
where
    F: FnMut(usize, Result<GrayImage, Problem>) -> Result<(), E>,
{
    let n = seq.frames.len();
    let chunk = chunk.max(1);
    let (tx, rx) = bounded::<(usize, Vec<Result<GrayImage, Problem>>)>(1);
    std::thread::scope(|s| {
        s.spawn(move || {
            let mut start = 0;
            while start < n {
                let end = (start + chunk).min(n);
                let decoded: Vec<_> = (start..end)
                    .into_par_iter()
                    .map(|i| seq.decode(i))
                    .collect();
                if tx.send((start, decoded)).is_err() {
                    return; // the consumer stopped
                }
                start = end;
            }
        });
        let result = (|| {
            for (start, frames) in rx.iter() {
                for (k, r) in frames.into_iter().enumerate() {
                    consume(start + k, r)?;
                }
            }
            Ok(())
        })();
        drop(rx); // unblocks the producer if we stopped early
        result
    })
}
