//! SIGINT and SIGTERM as a flag: long runs poll it between units of work and finish
//! cleanly (flush and close their outputs) instead of dying mid-write.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Set once SIGINT or SIGTERM arrives; long runs poll it between units of work and finish cleanly.
#[derive(Clone, Debug, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag that SIGINT and SIGTERM set (signal_hook::flag::register for both).
    pub fn on_signals() -> std::io::Result<Self> {
        let f = Self::never();
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&f.0))?;
        }
        Ok(f)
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
