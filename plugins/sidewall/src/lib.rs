//! The `sidewall` analysis (under construction).
