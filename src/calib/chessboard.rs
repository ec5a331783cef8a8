//! Chessboard detection: the inner corners of a COLSxROWS board in OpenCV's order.

use crate::image::ImageView;

/// Inner corners of a `cols`×`rows` chessboard, row by row, or `None` ("board not found").
pub fn find_chessboard(_img: &ImageView, _cols: usize, _rows: usize) -> Option<Vec<[f32; 2]>> {
    None
}
