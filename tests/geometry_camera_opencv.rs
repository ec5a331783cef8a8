//! The camera model against OpenCV 5.1: `projectPoints` and `undistortPoints` (default 5
//! iterations, and run to convergence) on random cameras and points, from fixtures made by
//! tests/fixtures/make_camera_fixtures.py.

use markerloc::geometry::Camera;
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

impl Cam {
    fn camera(&self) -> Camera {
        Camera::new(
            self.width,
            self.height,
            self.fx,
            self.fy,
            self.cx,
            self.cy,
            &self.dist,
        )
        .unwrap()
    }
}

#[derive(Deserialize)]
struct Proj {
    camera: Cam,
    rvec: [f64; 3],
    tvec: [f64; 3],
    object_points: Vec<[f64; 3]>,
    pixels: Vec<[f64; 2]>,
}

#[derive(Deserialize)]
struct Und {
    camera: Cam,
    pixels: Vec<[f64; 2]>,
    opencv_default: Vec<[f64; 2]>,
    converged: Vec<[f64; 2]>,
}

fn fixture<T: for<'de> Deserialize<'de>>(name: &str) -> T {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn project_points_matches_opencv_to_1e6_px() {
    let cases: Vec<Proj> = fixture("camera_projection.json");
    let mut worst = 0.0f64;
    let mut n = 0;
    for c in &cases {
        let cam = c.camera.camera();
        let ours = cam.project_points(c.rvec, c.tvec, &c.object_points);
        for (a, b) in ours.iter().zip(&c.pixels) {
            worst = worst.max((a[0] - b[0]).hypot(a[1] - b[1]));
            n += 1;
        }
    }
    eprintln!("projectPoints: {n} points, worst difference {worst:.2e} px");
    assert!(n > 1000);
    assert!(worst <= 1e-6, "worst {worst}");
}

#[test]
fn undistort_matches_opencv_default_and_converged_to_1e6_px() {
    let cases: Vec<Und> = fixture("camera_undistort.json");
    let (mut worst_def, mut worst_conv, mut worst_gap, mut n) = (0.0f64, 0.0f64, 0.0f64, 0);
    for c in &cases {
        let cam = c.camera.camera();
        for ((px, d), v) in c.pixels.iter().zip(&c.opencv_default).zip(&c.converged) {
            // Compare in pixels: normalized differences scaled by the focal lengths.
            let dpx =
                |a: [f64; 2], b: &[f64; 2]| ((a[0] - b[0]) * cam.fx).hypot((a[1] - b[1]) * cam.fy);
            worst_def = worst_def.max(dpx(cam.undistort_point_opencv(*px), d));
            worst_conv = worst_conv.max(dpx(cam.undistort_point(*px), v));
            worst_gap = worst_gap.max(dpx(cam.undistort_point_opencv(*px), v));
            n += 1;
        }
    }
    eprintln!(
        "undistortPoints: {n} points; default worst {worst_def:.2e} px, converged worst {worst_conv:.2e} px; \
         OpenCV's 5 iterations are up to {worst_gap:.3} px from converged"
    );
    assert!(n > 1000);
    assert!(worst_def <= 1e-6 && worst_conv <= 1e-6);
}
