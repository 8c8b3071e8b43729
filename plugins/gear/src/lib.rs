//! The `gear` analysis (under construction).
