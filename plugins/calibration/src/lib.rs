//! The `calibration` analysis (under construction).
