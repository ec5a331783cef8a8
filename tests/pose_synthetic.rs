//! End to end on rendered images with exact ground truth (no OpenCV): `synth` renders scenes
//! (0.2–3 m, tilts up to 70°, markers 15–300 px, mild blur and noise), the default `Detector`
//! finds the markers, `estimate_marker_pose` turns their corners into poses, and the poses are
//! scored against the renderer's truth — which is computed from the scene description, not by
//! any of the code under test.
//!
//! Bounds: median rotation error < 1° and median translation error < 1 % of the distance are
//! the targets (docs/POSE.md measures 0.09° and 0.016 % on 479 markers of the same
//! kind). A flip (rotation error > 30°) is the planar mirror ambiguity, which only small,
//! face-on markers can suffer. docs/POSE.md measures 0 flips in 479 markers for markerloc
//! (95 % upper bound on the rate ≈ 0.6 %) and 1.3 % for OpenCV's unrefined IPPE_SQUARE on the
//! same images (6.5 % below 30 px). The bound here, < 3 %, tolerates one or two flips in this
//! sample of ≈ 75 markers but fails if the choice between the two solutions degrades to
//! OpenCV's level on small markers, is made at random (tens of percent) or IPPE's sign
//! convention breaks (≈ 100 %). Flips on markers > 100 px (clear perspective) fail outright.

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::geometry::{Camera, Pose};
use markerloc::pose::{estimate_marker_pose, PoseOptions};
use markerloc::synth::{random_scene, render, Effects, RandomSceneOptions};

/// Scored marker: (side in px, rotation error in degrees, translation error in % of distance).
type Score = (f64, f64, f64);

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn centroid<T: Copy + Into<f64>>(c: &[[T; 2]; 4]) -> [f64; 2] {
    let s = c.iter().fold([0.0, 0.0], |a, p| {
        [a[0] + p[0].into() / 4.0, a[1] + p[1].into() / 4.0]
    });
    s
}

/// Render `scenes` scenes and score every detected marker matched to a visible truth marker.
/// Returns the scores and the number of visible truth markers.
fn run_scenes(scenes: u64) -> (Vec<Score>, usize) {
    let dict = Dictionary::predefined("DICT_4X4_50").expect("predefined dictionary");
    let mut detector = Detector::new(vec![dict.clone()], DetectorParams::default()).unwrap();
    let opts = PoseOptions::default();
    let mut scores = Vec::new();
    let mut visible = 0;
    for k in 0..scenes {
        let mut o = RandomSceneOptions::new(640, 480, dict.clone());
        o.markers = 4;
        o.clutter = 0.4;
        o.effects = Effects {
            blur_sigma: 0.3 + 0.1 * (k % 5) as f64,
            noise_sigma: 2.0,
            ..Effects::default()
        };
        let spec = random_scene(1000 + k, &o);
        let (img, truth) = render(&spec).expect("render");
        let sc = truth.camera;
        let camera = Camera::new(640, 480, sc.fx, sc.fy, sc.cx, sc.cy, &sc.dist).unwrap();
        let found = detector.detect(img.view().unwrap()).to_vec();
        for t in truth.markers.iter().filter(|t| t.visible) {
            visible += 1;
            let tc = centroid(&t.corners);
            let Some(m) = found.iter().find(|m| {
                let c = centroid(&m.corners);
                m.id == t.id && (c[0] - tc[0]).hypot(c[1] - tc[1]) < 0.3 * t.side_px
            }) else {
                continue;
            };
            let p = estimate_marker_pose(&m.corners, t.length_m, &camera, &opts, None)
                .expect("a pose for a detected marker");
            let true_pose = Pose::from_rvec_tvec(t.rvec, t.tvec);
            let rot = p.pose().rotation_angle_to_deg(&true_pose);
            let dist = true_pose.translation.norm();
            let trans = (p.pose().translation - true_pose.translation).norm() / dist * 100.0;
            scores.push((t.side_px, rot, trans));
        }
    }
    (scores, visible)
}

#[test]
fn poses_from_rendered_images_match_the_truth() {
    let (scores, visible) = run_scenes(20);
    let n = scores.len();
    // The detector must find most markers, or the pose figures below would describe only the
    // easy ones (15 px markers under blur are legitimately missed now and then).
    assert!(
        n as f64 >= 0.8 * visible as f64 && n >= 50,
        "only {n} of {visible} visible markers detected"
    );
    let flips: Vec<&Score> = scores.iter().filter(|s| s.1 > 30.0).collect();
    let mut rot: Vec<f64> = scores.iter().map(|s| s.1).collect();
    let mut trans: Vec<f64> = scores.iter().map(|s| s.2).collect();
    let (mrot, mtrans) = (median(&mut rot), median(&mut trans));
    let flip_rate = flips.len() as f64 / n as f64;
    eprintln!(
        "{n} markers (of {visible} visible): median rotation {mrot:.3}°, median translation \
         {mtrans:.3} %, flips {} ({:.1} %) at sides {:?} px",
        flips.len(),
        100.0 * flip_rate,
        flips.iter().map(|s| s.0.round()).collect::<Vec<_>>()
    );
    assert!(mrot < 1.0, "median rotation error {mrot}°");
    assert!(mtrans < 1.0, "median translation error {mtrans} %");
    assert!(flip_rate < 0.03, "flip rate {flip_rate}");
    // Flips are an ambiguity of small markers: a large marker (> 100 px) has enough perspective
    // to tell its two solutions apart, so a flip there is a bug, not bad luck.
    assert!(
        flips.iter().all(|s| s.0 < 100.0),
        "flip on a marker larger than 100 px: {flips:?}"
    );
}
