//! Single-marker pose against OpenCV 5.1's `solvePnP(SOLVEPNP_IPPE_SQUARE)` on the same noisy
//! corners (tests/fixtures/make_pose_fixtures.py: distances 0.2–3 m, tilts 0–70°, sides
//! 15–300 px, noise σ ∈ {0, 0.1, 0.2, 0.5} px), both compared with the true pose.

use markerloc::geometry::{Camera, Pose};
use markerloc::pose::{estimate_marker_pose, PoseOptions};
use serde::Deserialize;

#[derive(Deserialize)]
struct Cam {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    dist: Vec<f64>,
}

#[derive(Deserialize)]
struct Case {
    camera: usize,
    length: f64,
    sigma: f64,
    corners: [[f64; 2]; 4],
    true_rvec: [f64; 3],
    true_tvec: [f64; 3],
    opencv_rvec: [f64; 3],
    opencv_tvec: [f64; 3],
}

#[derive(Deserialize)]
struct Fixture {
    cameras: Vec<Cam>,
    cases: Vec<Case>,
}

fn load() -> (Vec<Camera>, Vec<Case>) {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/pose_ippe_square.json");
    let f: Fixture = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
    let cams = f
        .cameras
        .iter()
        .map(|c| Camera::new(c.width, c.height, c.fx, c.fy, c.cx, c.cy, &c.dist).unwrap())
        .collect();
    (cams, f.cases)
}

/// (rotation error in degrees, translation error in % of the true distance).
fn errors(est: &Pose, truth: &Pose) -> (f64, f64) {
    let t = (est.translation - truth.translation).norm() / truth.translation.norm() * 100.0;
    (truth.rotation_angle_to_deg(est), t)
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

const FLIP_DEG: f64 = 30.0;

#[test]
fn no_worse_than_opencv_ippe_square() {
    let (cams, cases) = load();
    let opts = PoseOptions::default();
    let (mut ours_r, mut ours_t, mut cv_r, mut cv_t) = (vec![], vec![], vec![], vec![]);
    let (mut ours_flip, mut cv_flip, mut n) = (0, 0, 0);
    let start = std::time::Instant::now();
    for c in cases.iter().filter(|c| c.sigma > 0.0) {
        let corners = c.corners.map(|p| [p[0] as f32, p[1] as f32]);
        let mp =
            estimate_marker_pose(&corners, c.length, &cams[c.camera], &opts, None).expect("pose");
        let truth = Pose::from_rvec_tvec(c.true_rvec, c.true_tvec);
        let (r, t) = errors(&mp.pose(), &truth);
        let (rc, tc) = errors(&Pose::from_rvec_tvec(c.opencv_rvec, c.opencv_tvec), &truth);
        ours_flip += (r > FLIP_DEG) as usize;
        cv_flip += (rc > FLIP_DEG) as usize;
        ours_r.push(r);
        ours_t.push(t);
        cv_r.push(rc);
        cv_t.push(tc);
        n += 1;
    }
    let per_pose_us = start.elapsed().as_secs_f64() * 1e6 / n as f64;
    let (omr, o95r, omt, o95t) = (
        pct(&mut ours_r, 0.5),
        pct(&mut ours_r, 0.95),
        pct(&mut ours_t, 0.5),
        pct(&mut ours_t, 0.95),
    );
    let (cmr, c95r, cmt, c95t) = (
        pct(&mut cv_r, 0.5),
        pct(&mut cv_r, 0.95),
        pct(&mut cv_t, 0.5),
        pct(&mut cv_t, 0.95),
    );
    eprintln!("{n} noisy cases ({per_pose_us:.1} µs per pose in this test build)");
    eprintln!(
        "rotation°   median ours {omr:.3} opencv {cmr:.3}   p95 ours {o95r:.3} opencv {c95r:.3}"
    );
    eprintln!(
        "translation% median ours {omt:.3} opencv {cmt:.3}   p95 ours {o95t:.3} opencv {c95t:.3}"
    );
    eprintln!("flips (> {FLIP_DEG}°): ours {ours_flip} opencv {cv_flip}");
    assert!(n >= 1000);
    assert!(
        omr <= cmr && o95r <= c95r,
        "rotation error worse than OpenCV"
    );
    assert!(
        omt <= cmt && o95t <= c95t,
        "translation error worse than OpenCV"
    );
    assert!(ours_flip <= cv_flip, "more flips than OpenCV");
}

#[test]
fn exact_corners_recover_the_pose() {
    let (cams, cases) = load();
    let opts = PoseOptions::default();
    let mut worst = (0.0f64, 0.0f64);
    let mut n = 0;
    for c in cases.iter().filter(|c| c.sigma == 0.0) {
        // The fixture rounds corners to f32; re-project exactly in f64 instead.
        let truth = Pose::from_rvec_tvec(c.true_rvec, c.true_tvec);
        let cam = &cams[c.camera];
        let obj = markerloc::pose::marker_object_points(c.length);
        let px = cam.project_points(c.true_rvec, c.true_tvec, &obj);
        let corners = [px[0], px[1], px[2], px[3]];
        let mp = markerloc::pose::estimate_marker_pose_f64(&corners, c.length, cam, &opts, None)
            .expect("pose");
        let (r, t) = errors(&mp.pose(), &truth);
        worst = (worst.0.max(r), worst.1.max(t));
        assert!(mp.reproj_px < 1e-6 && !mp.flagged);
        n += 1;
    }
    eprintln!(
        "{n} exact cases: worst rotation {:.2e}°, translation {:.2e}%",
        worst.0, worst.1
    );
    assert!(n > 100);
    assert!(worst.0 < 1e-7 && worst.1 < 1e-7, "{worst:?}");
}
