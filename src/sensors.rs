//! Sensors (in progress).
