//! MCAP run files.
