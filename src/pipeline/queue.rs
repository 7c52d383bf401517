//! Bounded queues between stages with a latest-wins overflow policy.
//!
//! A [`FrameSender`] owns the sending side of a bounded crossbeam channel plus a clone of its
//! receiver. When the queue is full it pops the OLDEST queued item through that receiver
//! clone, hands it back to the caller (who counts it as dropped), and retries, so the
//! consumer always gets the newest frames and queues never grow past their capacity.

use crossbeam_channel::{bounded, Receiver, SendTimeoutError, Sender, TryRecvError, TrySendError};
use std::time::Duration;

/// How often a blocked [`Overflow::Block`] send checks for shutdown.
const BLOCK_POLL: Duration = Duration::from_millis(10);
use serde::{Deserialize, Serialize};

/// What a full queue does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Overflow {
    /// Drop the oldest queued frame (counted) and enqueue the new one: the producer never
    /// waits, latency never creeps. The default.
    #[default]
    LatestWins,
    /// Block the producer until there is room (no drops; for pure throughput runs).
    Block,
}

/// Why a send did not complete.
#[derive(Debug, PartialEq, Eq)]
pub enum SendOutcome<T> {
    /// Enqueued; `dropped` holds the frames evicted to make room (oldest first).
    Sent {
        /// The frames evicted to make room, oldest first (empty if none).
        dropped: Vec<T>,
    },
    /// The consumer is gone or shutdown was signalled; the item is returned.
    Closed(T),
}

/// Producer end of a bounded queue (see the module docs).
pub struct FrameSender<T> {
    tx: Sender<T>,
    evict: Receiver<T>,
    overflow: Overflow,
    /// Disconnects (all senders dropped) when the pipeline shuts down; unblocks `Block` sends.
    shutdown: Receiver<()>,
}

/// A bounded queue: producer and consumer ends. `capacity` is at least 1.
pub fn frame_queue<T>(
    capacity: usize,
    overflow: Overflow,
    shutdown: Receiver<()>,
) -> (FrameSender<T>, Receiver<T>) {
    let (tx, rx) = bounded(capacity.max(1));
    (
        FrameSender {
            tx,
            evict: rx.clone(),
            overflow,
            shutdown,
        },
        rx,
    )
}

impl<T> FrameSender<T> {
    /// Enqueue `item` according to the overflow policy.
    pub fn send(&self, item: T) -> SendOutcome<T> {
        match self.overflow {
            Overflow::LatestWins => self.send_latest_wins(item),
            Overflow::Block => self.send_blocking(item),
        }
    }

    fn send_blocking(&self, mut item: T) -> SendOutcome<T> {
        loop {
            match self.tx.send_timeout(item, BLOCK_POLL) {
                Ok(()) => {
                    return SendOutcome::Sent {
                        dropped: Vec::new(),
                    }
                }
                Err(SendTimeoutError::Timeout(back)) => {
                    item = back;
                    if self.shutdown_signalled() {
                        return SendOutcome::Closed(item);
                    }
                }
                Err(SendTimeoutError::Disconnected(back)) => return SendOutcome::Closed(back),
            }
        }
    }

    fn shutdown_signalled(&self) -> bool {
        matches!(self.shutdown.try_recv(), Err(TryRecvError::Disconnected))
    }

    fn send_latest_wins(&self, mut item: T) -> SendOutcome<T> {
        let mut dropped = Vec::new();
        loop {
            match self.tx.try_send(item) {
                Ok(()) => return SendOutcome::Sent { dropped },
                Err(TrySendError::Full(back)) => {
                    item = back;
                    // The consumer may have taken the oldest between our try_send and this
                    // try_recv; then there is room and the retry succeeds without a drop.
                    if let Ok(old) = self.evict.try_recv() {
                        dropped.push(old);
                    }
                }
                Err(TrySendError::Disconnected(back)) => return SendOutcome::Closed(back),
            }
        }
    }
}
