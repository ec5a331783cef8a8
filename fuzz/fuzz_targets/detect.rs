//! Fuzz `Detector::detect`: the first bytes choose the size, stride and options, the rest are
//! pixels. It must never panic and every corner must be finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use markerloc::detect::{CornerRefinement, Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::image::ImageView;

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let w = 1 + data[0] as usize % 96;
    let pad = data[1] as usize % 5;
    let flags = data[2];
    let px = &data[4..];
    let stride = w + pad;
    let h = (px.len() / stride).max(1);
    if px.len() < stride * (h - 1) + w {
        return;
    }
    let params = DetectorParams {
        detect_inverted_marker: flags & 1 != 0,
        corner_refinement: if flags & 2 != 0 {
            CornerRefinement::None
        } else {
            CornerRefinement::Lines
        },
        min_distance_to_border: (flags >> 2) as usize % 4,
        min_marker_perimeter_rate: if flags & 16 != 0 { 0.0 } else { 0.03 },
        ..Default::default()
    };
    let dicts = vec![Dictionary::predefined("DICT_4X4_50").unwrap()];
    let mut det = Detector::new(dicts, params).unwrap();
    let Ok(view) = ImageView::new(px, w, h, stride) else {
        return;
    };
    for m in det.detect(view) {
        assert!(m.corners.iter().flatten().all(|v| v.is_finite()));
    }
});
