//! Recall under hard light and faint prints (issue 16, item 5), on renders with exact truth:
//! cast shadows across the markers, glare, and prints with less than 40 grey levels between ink
//! and paper. Every condition runs the defaults (local-level decoding, the contrast-relative
//! threshold constant); each must find at least the floor below, which the detector before them
//! (fixed constant, one threshold per candidate) does not reach, with no more detections that
//! are not markers. The truth is the render's own (ids and corners), not another detector.

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::synth::hard_light::HardLight;
use markerloc::synth::{random_scene, render, Effects, RandomSceneOptions};

/// (markers found, visible markers, detections that match no marker).
fn score(p: &DetectorParams, scene: impl Fn(u64) -> RandomSceneOptions) -> (usize, usize, usize) {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let mut det = Detector::new(vec![dict], p.clone()).unwrap();
    let (mut found, mut visible, mut false_) = (0, 0, 0);
    for seed in 0..16u64 {
        let (img, truth) = render(&random_scene(500 + seed, &scene(seed))).unwrap();
        let got = det.detect(img.view().unwrap()).to_vec();
        let centre = |c: &[[f64; 2]; 4]| {
            (
                c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
            )
        };
        let matches = |m: &markerloc::detect::Marker, t: &markerloc::synth::MarkerTruth| {
            let (tx, ty) = centre(&t.corners);
            let c = m.corners.map(|p| [p[0] as f64, p[1] as f64]);
            let (mx, my) = centre(&c);
            m.id == t.id && (mx - tx).hypot(my - ty) < 0.5 * t.side_px
        };
        for t in truth.markers.iter().filter(|t| t.visible) {
            visible += 1;
            found += got.iter().any(|m| matches(m, t)) as usize;
        }
        false_ += got
            .iter()
            .filter(|m| !truth.markers.iter().any(|t| matches(m, t)))
            .count();
    }
    (found, visible, false_)
}

fn options(seed: u64, hard: HardLight, levels: [u8; 2]) -> RandomSceneOptions {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let mut o = RandomSceneOptions::new(640, 480, dict);
    o.markers = 5;
    o.min_px = 20.0;
    o.max_px = 200.0;
    o.clutter = 0.5;
    o.marker_levels = levels;
    o.effects = Effects {
        blur_sigma: 0.4 + 0.04 * seed as f64,
        noise_sigma: 2.0,
        light_dir_deg: 0.0,
        seed,
        hard_light: hard,
        ..Effects::default()
    };
    o
}

/// The detector as it was: fixed constant, one threshold per candidate, OpenCV's quad test.
fn before() -> DetectorParams {
    DetectorParams {
        adaptive_thresh_contrast_rate: 0.0,
        local_levels_min_clearance: 0.0,
        local_levels_directional: false,
        dark_hole_candidates: false,
        quad_max_vertices: 0,
        min_size_by_side: false,
        quad_line_corners: false,
        ..DetectorParams::default()
    }
}

fn check(
    name: &str,
    floor: f64,
    now: DetectorParams,
    scene: impl Fn(u64) -> RandomSceneOptions + Copy,
) {
    let (old, n, old_false) = score(&before(), scene);
    let (new, n2, new_false) = score(&now, scene);
    assert_eq!(n, n2);
    assert!(n >= 60, "{name}: only {n} visible markers");
    let (old_r, new_r) = (old as f64 / n as f64, new as f64 / n as f64);
    println!("{name}: recall before {old_r:.3} ({old_false} false), now {new_r:.3} ({new_false} false), {n} markers");
    assert!(
        old_r < floor,
        "{name}: the old detector already reaches {old_r:.3}"
    );
    assert!(new_r >= floor, "{name}: recall {new_r:.3} < {floor}");
    assert!(
        new_false <= old_false,
        "{name}: {new_false} false detections"
    );
}

#[test]
fn faint_prints() {
    assert!(DetectorParams::default().adaptive_thresh_contrast_rate > 0.0);
    // 25–45 levels between ink and paper.
    check("faint", FAINT_FLOOR, DetectorParams::default(), |s| {
        let ink = 180 + (s % 4) as u8 * 5;
        options(s, HardLight::default(), [ink, 225])
    });
}

#[test]
fn cast_shadows() {
    check("shadows", SHADOW_FLOOR, DetectorParams::default(), |s| {
        let hard = HardLight {
            shadow_depth: 0.5 + 0.02 * s as f64,
            glare: 0.0,
        };
        options(s, hard, [20, 235])
    });
}

#[test]
fn glare() {
    check("glare", GLARE_FLOOR, DetectorParams::default(), |s| {
        let hard = HardLight {
            shadow_depth: 0.0,
            glare: 0.6 + 0.04 * s as f64,
        };
        options(s, hard, [20, 235])
    });
}

// Measured (16 scenes each, 80 markers; `cargo test --release --test detect_hard_light --
// --nocapture`, 2026-12-25, the contrast-relative constant on by default): faint 0.700 before,
// 0.963 now; shadows 0.700, 0.713; glare 0.887, 0.950; no false detection either way. With the
// hole candidates and the directional reading (branch `shadow`, same day): shadows 0.812
// (65 markers, 57 without those two stages), glare 0.963, faint 0.963, no false detection.
const FAINT_FLOOR: f64 = 0.95;
const SHADOW_FLOOR: f64 = 0.78;
const GLARE_FLOOR: f64 = 0.9;

/// The shadow stages of 2026-12-25 on their own: hole borders as candidates
/// (`dark_hole_candidates`) and the directional local-level reading
/// (`local_levels_directional`), against the defaults without them, on the shadow scenes.
#[test]
fn cast_shadows_holes_and_directional_levels() {
    let scene = |s: u64| {
        let hard = HardLight {
            shadow_depth: 0.5 + 0.02 * s as f64,
            glare: 0.0,
        };
        options(s, hard, [20, 235])
    };
    let without = DetectorParams {
        dark_hole_candidates: false,
        local_levels_directional: false,
        ..DetectorParams::default()
    };
    let (old, n, old_false) = score(&without, scene);
    let (new, _, new_false) = score(&DetectorParams::default(), scene);
    println!("shadow stages: {old} → {new} of {n} markers, false {old_false} → {new_false}");
    assert!(
        new >= old + SHADOW_STAGES_GAIN,
        "{old} → {new} of {n} markers"
    );
    assert!(new_false <= old_false, "{new_false} false detections");
}
/// Markers the two shadow stages must add on the 80 of [`cast_shadows_holes_and_directional_levels`]
/// (measured: 8).
const SHADOW_STAGES_GAIN: usize = 6;
