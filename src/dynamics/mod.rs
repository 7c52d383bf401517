//! Truth dynamics (in progress).
