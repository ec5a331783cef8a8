//! Scoring rendered scenes against their exact truth, shared by the detector tests that count
//! markers found (tests/detect_quads.rs, tests/detect_small.rs).

use markerloc::detect::Detector;
use markerloc::synth::GroundTruth;

pub type Scene = (markerloc::image::GrayImage, GroundTruth);

/// (found, visible, wrong ids or detections off every marker) over the scenes.
pub fn score(det: &mut Detector, scenes: &[Scene]) -> (usize, usize, usize) {
    let (mut found, mut total, mut wrong) = (0, 0, 0);
    let centre = |c: &[[f64; 2]; 4]| {
        [
            c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
            c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
        ]
    };
    for (img, truth) in scenes {
        let ms = det.detect(img.view().unwrap()).to_vec();
        let mcs: Vec<[f64; 2]> = ms
            .iter()
            .map(|m| centre(&m.corners.map(|p| [p[0] as f64, p[1] as f64])))
            .collect();
        for (m, mc) in ms.iter().zip(&mcs) {
            let over = truth.markers.iter().find(|t| {
                let tc = centre(&t.corners);
                (mc[0] - tc[0]).hypot(mc[1] - tc[1]) < 0.5 * t.side_px.max(8.0)
            });
            if over.is_none_or(|t| t.id != m.id) {
                wrong += 1;
            }
        }
        for t in truth.markers.iter().filter(|t| t.visible) {
            total += 1;
            let tc = centre(&t.corners);
            if ms.iter().zip(&mcs).any(|(m, mc)| {
                m.id == t.id && (mc[0] - tc[0]).hypot(mc[1] - tc[1]) < (0.5 * t.side_px).max(4.0)
            }) {
                found += 1;
            }
        }
    }
    (found, total, wrong)
}
