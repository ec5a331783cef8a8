//! Small markers (issue 16): tag36h11 markers of 12–20 px at 640x480 (cells of 1.5–2.5 px),
//! blurred as a real camera blurs them, rendered with exact truth. The sharpened second
//! reading of small candidates (`decode_sharpening`, as AprilTag 3's) must find clearly more of
//! them than the plain reading alone, with no wrong id and nothing on marker-free clutter.

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::synth::{random_scene, render, Effects, RandomSceneOptions};

/// (found, visible, wrong ids) over the scenes, for one detector.
fn score(
    det: &mut Detector,
    scenes: &[(markerloc::image::GrayImage, markerloc::synth::GroundTruth)],
) -> (usize, usize, usize) {
    let (mut found, mut total, mut wrong) = (0, 0, 0);
    for (img, truth) in scenes {
        let ms = det.detect(img.view().unwrap()).to_vec();
        let centre = |c: &[[f64; 2]; 4]| {
            [
                c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
            ]
        };
        for m in &ms {
            let mc = centre(&m.corners.map(|p| [p[0] as f64, p[1] as f64]));
            // A detection over a truth marker with another id is a wrong id.
            let over = truth.markers.iter().find(|t| {
                let tc = centre(&t.corners);
                (mc[0] - tc[0]).hypot(mc[1] - tc[1]) < 0.5 * t.side_px.max(8.0)
            });
            match over {
                Some(t) if t.id == m.id => {}
                _ => wrong += 1,
            }
        }
        for t in truth.markers.iter().filter(|t| t.visible) {
            total += 1;
            let tc = centre(&t.corners);
            if ms.iter().any(|m| {
                let mc = centre(&m.corners.map(|p| [p[0] as f64, p[1] as f64]));
                m.id == t.id && (mc[0] - tc[0]).hypot(mc[1] - tc[1]) < (0.5 * t.side_px).max(4.0)
            }) {
                found += 1;
            }
        }
    }
    (found, total, wrong)
}

fn scenes(
    markers: usize,
    seed0: u64,
) -> Vec<(markerloc::image::GrayImage, markerloc::synth::GroundTruth)> {
    let dict = Dictionary::predefined("DICT_APRILTAG_36h11").unwrap();
    let mut o = RandomSceneOptions::new(640, 480, dict);
    o.markers = markers;
    o.min_px = 12.0;
    o.max_px = 20.0;
    o.max_tilt_deg = 45.0;
    o.clutter = 0.5;
    (0..12u64)
        .map(|k| {
            o.effects = Effects {
                blur_sigma: 0.5 + 0.05 * k as f64,
                noise_sigma: 1.5,
                ..Effects::default()
            };
            render(&random_scene(seed0 + k, &o)).unwrap()
        })
        .collect()
}

#[test]
fn sharpened_reading_finds_more_small_tag36h11_markers() {
    let dict = Dictionary::predefined("DICT_APRILTAG_36h11").unwrap();
    let set = scenes(8, 500);
    let mut on = Detector::new(vec![dict.clone()], DetectorParams::default()).unwrap();
    let off_params = DetectorParams {
        decode_sharpening: 0.0,
        ..DetectorParams::default()
    };
    let mut off = Detector::new(vec![dict.clone()], off_params).unwrap();
    let (f_on, total, w_on) = score(&mut on, &set);
    let (f_off, _, w_off) = score(&mut off, &set);
    eprintln!(
        "small tag36h11: sharpened {f_on}/{total}, plain {f_off}/{total}, wrong {w_on}/{w_off}"
    );
    assert!(total >= 60, "{total} markers rendered");
    assert_eq!(w_on, 0, "wrong ids or detections off any marker");
    assert_eq!(w_off, 0);
    // Measured: see the message above (cargo test -- --nocapture).
    assert!(
        f_on >= f_off + total / 10,
        "sharpened {f_on} vs plain {f_off} of {total}"
    );
    // Marker-free clutter: nothing.
    let free = scenes(0, 900);
    let (_, _, fp) = score(&mut on, &free);
    assert_eq!(fp, 0, "detections on marker-free clutter");
}
