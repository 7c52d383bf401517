//! Closed-loop vision simulation (not built yet).
