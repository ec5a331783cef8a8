//! Small markers (issue 16): tag36h11 markers of 12–20 px at 640x480 (cells of 1.5–2.5 px),
//! blurred as a real camera blurs them, rendered with exact truth. The sharpened second
//! reading of small candidates (`decode_sharpening`, as AprilTag 3's) must find clearly more of
//! them than the plain reading alone, with no wrong id and nothing on marker-free clutter.

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::synth::{random_scene, render, Effects, RandomSceneOptions};

mod scoring;
use scoring::{score, Scene};

fn scenes(markers: usize, seed0: u64) -> Vec<Scene> {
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
