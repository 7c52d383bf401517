//! Helpers shared by the integration tests.

#[cfg(any(feature = "mcap", feature = "parquet"))]
pub mod checkers;
pub mod dataset;
pub mod estimate;
pub mod golden;
pub mod hostile;
pub mod pipeline;
