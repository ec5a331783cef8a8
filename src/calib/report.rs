//! Calibration summary (placeholder).
