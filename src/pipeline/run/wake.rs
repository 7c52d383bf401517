//! Wake-ahead: a stage told when its next frame is due blocks until shortly before, warms
//! its caches and spins, so a frame is picked up within microseconds of its arrival.

use super::*;

/// Running mean of a duration, ns (exponential, weight 1/8 on the newest sample).
#[derive(Default)]
pub(super) struct Ewma(Option<f64>);

impl Ewma {
    pub(super) fn add(&mut self, ns: u64) {
        let x = ns as f64;
        self.0 = Some(match self.0 {
            None => x,
            Some(m) => m + (x - m) / 8.0,
        });
    }
    pub(super) fn ns(&self) -> u64 {
        self.0.unwrap_or(0.0) as u64
    }
}

pub(super) enum Waited<T> {
    Frame(T),
    /// Input closed or shutdown.
    Closed,
}

/// Wait for the next input frame, using wake-ahead hints when enabled.
/// Wake-ahead hint: predicted arrival time of the next frame and how long after it to keep
/// spinning, pipeline clock ns.
#[derive(Debug, Clone, Copy)]
pub(super) struct Prime {
    pub(super) t_pred_ns: u64,
    pub(super) late_ns: u64,
}

pub(super) fn wait_input<T>(
    rx: &Receiver<T>,
    prime_rx: &mut Receiver<Prime>,
    ctx: &WorkerCtx,
    warm: &mut dyn FnMut(),
) -> Waited<T> {
    loop {
        select! {
            recv(rx) -> m => return match m {
                Ok(f) => Waited::Frame(f),
                Err(_) => Waited::Closed,
            },
            recv(*prime_rx) -> p => match p {
                Ok(p) => {
                    if let (Some(lead), PipelineClock::Wall(wall)) = (ctx.wake, &ctx.shared.clock) {
                        if let Some(w) = spin_for(rx, wall, p, lead, &ctx.shared.stop, warm) {
                            return w;
                        }
                    }
                }
                Err(_) => *prime_rx = crossbeam_channel::never(),
            },
            recv(ctx.shutdown) -> _ => return Waited::Closed,
        }
    }
}

/// Block on `rx` until `lead` before the predicted arrival, then spin until the frame
/// arrives or `late_ns` after the prediction. `None` = not arrived in the window.
pub(super) fn spin_for<T>(
    rx: &Receiver<T>,
    wall: &MonotonicClock,
    prime: Prime,
    lead: Duration,
    stop: &AtomicBool,
    warm: &mut dyn FnMut(),
) -> Option<Waited<T>> {
    let lead_ns = duration_ns(lead);
    let t_pred_ns = prime.t_pred_ns;
    let wake_at = t_pred_ns.saturating_sub(lead_ns);
    // Warm up at once (the hint comes well before the frame), unless the frame is already
    // here: then it must not wait.
    if rx.is_empty() {
        warm();
    }
    // Blocking part, in chunks so that a shutdown is seen.
    const CHUNK_NS: u64 = 20_000_000;
    loop {
        let now = wall.now_ns();
        if now >= wake_at || stop.load(Ordering::Relaxed) {
            break;
        }
        match rx.recv_timeout(Duration::from_nanos((wake_at - now).min(CHUNK_NS))) {
            Ok(f) => return Some(Waited::Frame(f)),
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return Some(Waited::Closed),
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
        }
    }
    let give_up = t_pred_ns.max(wall.now_ns()).saturating_add(prime.late_ns);
    let mut spins = 0u32;
    loop {
        match rx.try_recv() {
            Ok(f) => return Some(Waited::Frame(f)),
            Err(crossbeam_channel::TryRecvError::Disconnected) => return Some(Waited::Closed),
            Err(crossbeam_channel::TryRecvError::Empty) => {}
        }
        if wall.now_ns() >= give_up || stop.load(Ordering::Relaxed) {
            return None;
        }
        spins = spins.wrapping_add(1);
        if spins.is_multiple_of(SPINS_PER_YIELD) {
            thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Cap on the upstream-dependent part of the wake-ahead spin window: a slow or erratic
/// upstream stage must not make the next stage spin for long.
pub(super) const MAX_EXTRA_SPIN_NS: u64 = 2_000_000;

/// Spin iterations between `yield_now` calls while waiting for a predicted frame.
pub(super) const SPINS_PER_YIELD: u32 = 32;

pub(super) fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}
