//! The `defects` analysis (under construction).
