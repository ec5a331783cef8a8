//! Chessboard detection (placeholder until the detector lands).
