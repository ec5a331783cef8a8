//! Candidate quads (issue 16): most markers the detector still missed had no candidate quad at
//! all (`examples/loss_stages.rs`). Three causes, each fixed in `detect::quads` and measured on
//! `scripts/bench_peers.py`'s sets: a sheared marker's Douglas–Peucker fit with a fifth vertex
//! in the middle of a side, small markers under the contour length limit at some rotations
//! though their sides were above the size limit, and corners placed at the polygon's vertices,
//! a pixel inside a blurred corner (half a cell of a small marker, which then reads wrong).
//! Rendered tag36h11 scenes at 1280x720 with small, tilted, blurred markers and exact truth:
//! the default quads must find clearly more than OpenCV's quad test (`--opencv-quads`), with
//! no wrong id and nothing on marker-free clutter.

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::synth::{random_scene, render, Effects, RandomSceneOptions};

mod scoring;
use scoring::{score, Scene};

fn scenes(markers: usize, seed0: u64) -> Vec<Scene> {
    let dict = Dictionary::predefined("DICT_APRILTAG_36h11").unwrap();
    let mut o = RandomSceneOptions::new(1280, 720, dict);
    o.markers = markers;
    o.min_px = 10.0;
    o.max_px = 40.0;
    o.max_tilt_deg = 70.0;
    o.clutter = 0.6;
    (0..10u64)
        .map(|k| {
            o.effects = Effects {
                blur_sigma: 0.12 * k as f64,
                noise_sigma: 1.5,
                light_strength: 0.05 * k as f64,
                light_dir_deg: 36.0 * k as f64,
                ..Effects::default()
            };
            render(&random_scene(seed0 + k, &o)).unwrap()
        })
        .collect()
}

#[test]
fn default_quads_find_more_small_and_tilted_markers_than_opencvs_test() {
    let dict = Dictionary::predefined("DICT_APRILTAG_36h11").unwrap();
    let set = scenes(10, 700);
    let mut new = Detector::new(vec![dict.clone()], DetectorParams::default()).unwrap();
    let opencv = DetectorParams {
        quad_max_vertices: 0,
        min_size_by_side: false,
        quad_line_corners: false,
        ..DetectorParams::default()
    };
    let mut old = Detector::new(vec![dict.clone()], opencv).unwrap();
    let (f_new, total, w_new) = score(&mut new, &set);
    let (f_old, _, w_old) = score(&mut old, &set);
    eprintln!("tag36h11 1280x720 10-40 px: default quads {f_new}/{total}, OpenCV's {f_old}/{total}, wrong {w_new}/{w_old}");
    assert!(total >= 80, "{total} markers rendered");
    assert_eq!(w_new, 0, "wrong ids or detections off any marker");
    assert_eq!(w_old, 0);
    // Measured: 83 against 81 of 100 (cargo test -- --nocapture); on bench_peers' tag36h11
    // 1280x720 set the gain is larger (90 → 95 of 100), these scenes have fewer of the
    // sheared and 10-11 px markers that gained there.
    assert!(
        f_new > f_old,
        "default {f_new} vs OpenCV's quads {f_old} of {total}"
    );
    let free = scenes(0, 950);
    let (_, _, fp) = score(&mut new, &free);
    assert_eq!(fp, 0, "detections on marker-free clutter");
}
