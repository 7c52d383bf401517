//! Stop requests from SIGINT and SIGTERM, polled by long runs between units of work.
//!
//! A run that sees the flag set finishes the unit it is in, finalises or discards its
//! outputs (nothing incomplete is left under a final name) and returns; the binary then
//! exits with 130 (SIGINT) or 143 (SIGTERM) conventionally.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Set once SIGINT or SIGTERM arrives; long runs poll it between units of work and finish cleanly.
#[derive(Clone, Debug, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag that SIGINT and SIGTERM set (signal_hook::flag::register for both).
    ///
    /// A second SIGINT or SIGTERM while the flag is set ends the process at once, with
    /// status 130 or 143, so a run that stops slowly can still be ended from the keyboard.
    pub fn on_signals() -> std::io::Result<Self> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let flag = Self::never();
        for (signal, status) in [(SIGINT, 130), (SIGTERM, 143)] {
            // Registered first, so it sees the flag as the previous signal left it.
            signal_hook::flag::register_conditional_shutdown(signal, status, Arc::clone(&flag.0))?;
            signal_hook::flag::register(signal, Arc::clone(&flag.0))?;
        }
        Ok(flag)
    }

    /// A flag nothing sets except `request` (library callers, tests).
    pub fn never() -> Self {
        Self::default()
    }

    /// Whether a stop was requested.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    /// Requests a stop (tests, and a second source such as --frames N).
    pub fn request(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_sets_every_clone() {
        let flag = StopFlag::never();
        let clone = flag.clone();
        assert!(!clone.is_set());
        flag.request();
        assert!(clone.is_set());
    }
}
