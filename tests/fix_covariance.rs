//! Covariance consistency of the fixes against exact truth: rendered frames of a synthetic walk
//! (the room of `synth::walk`, 16 wall and 4 floor markers of 16 cm, VGA, the held-out scenes'
//! blur 0.3–1.2 px and noise 1–5 grey levels), through the default detector, the pose solve
//! and the localiser as `run` does them, with a tilted camera mount. For every fix the
//! normalised estimation error squared NEES = eᵀ·Σ⁻¹·e against the renderer's truth, in the
//! 6 dof of the covariance and in the planar 3 (x, y, heading). A consistent covariance has a
//! mean NEES equal to the dof; the goal (issue 17) is a mean within [0.7, 1.5] × dof, asserted
//! here for single-marker fixes, map fixes with the true map, and map fixes with a map whose
//! markers are off by their stated `sigma`. The figures are printed (docs/POSE.md, "Covariance
//! of a fix": `cargo test --release --test fix_covariance -- --nocapture`).

use markerloc::detect::{Detector, DetectorParams, Marker};
use markerloc::dictionary::Dictionary;
use markerloc::fix::FixFrame;
use markerloc::geometry::camera::Camera;
use markerloc::geometry::se3::Pose;
use markerloc::locate::covariance::{planar_covariance, pose_difference};
use markerloc::locate::{
    planar, CameraMount, GroundPlane, Localiser, LocaliserKind, LocateOptions,
};
use markerloc::map::MarkerMap;
use markerloc::pose::{corner_noise_shape, estimate_poses, mean_side_px, PoseOptions};
use markerloc::rng::SplitMix64;
use markerloc::synth::walk::{Walk, WalkOptions};
use nalgebra::{Rotation3, Vector3};
use std::sync::OnceLock;

/// Frames per scenario: every STRIDE-th of the 3 600-frame walk.
const STRIDE: usize = 12;

fn walk() -> Walk {
    Walk::new(
        WalkOptions::room(17),
        Dictionary::predefined("DICT_4X4_50").unwrap(),
    )
}

/// The walk's rendered frames through the default detector, once for all tests: (frame index,
/// markers found).
fn detections() -> &'static [(usize, Vec<Marker>)] {
    static D: OnceLock<Vec<(usize, Vec<Marker>)>> = OnceLock::new();
    D.get_or_init(|| {
        let walk = walk();
        let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
        let mut detector = Detector::new(vec![dict], DetectorParams::default()).unwrap();
        (0..walk.world_from_camera.len())
            .step_by(STRIDE)
            .map(|k| {
                let img = walk.render_frame(k).expect("render");
                (k, detector.detect(img.view().unwrap()).to_vec())
            })
            .collect()
    })
}

fn camera_of(walk: &Walk) -> Camera {
    let c = walk.camera;
    let (w, h) = (walk.opts.width as u32, walk.opts.height as u32);
    Camera::new(w, h, c.fx, c.fy, c.cx, c.cy, &c.dist).unwrap()
}

/// NEES figures of one scenario.
#[derive(Default)]
struct Nees {
    n6: Vec<f64>,
    n3: Vec<f64>,
    /// Fixes whose covariance was not finite / not invertible.
    unknown: usize,
    frames: usize,
    ambiguous: usize,
}

impl Nees {
    fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }

    fn median(v: &[f64]) -> f64 {
        let mut s = v.to_vec();
        s.sort_by(|a, b| a.total_cmp(b));
        s.get(s.len() / 2).copied().unwrap_or(f64::NAN)
    }

    /// Mean NEES / dof (6 and 3).
    fn ratios(&self) -> (f64, f64) {
        (Self::mean(&self.n6) / 6.0, Self::mean(&self.n3) / 3.0)
    }

    fn report(&self, name: &str) {
        let (r6, r3) = self.ratios();
        // χ² 99 % quantiles: 16.81 (6 dof), 11.34 (3 dof).
        let over =
            |v: &[f64], q: f64| v.iter().filter(|x| **x > q).count() as f64 / v.len().max(1) as f64;
        eprintln!(
            "{name}: {} fixes of {} frames ({} ambiguous, {} without covariance): mean NEES6 {:.2} \
             ({r6:.2} × 6), median {:.2}, > χ²₆(0.99) {:.1} %; mean NEES3 {:.2} ({r3:.2} × 3), \
             median {:.2}, > χ²₃(0.99) {:.1} %",
            self.n6.len(),
            self.frames,
            self.ambiguous,
            self.unknown,
            Self::mean(&self.n6),
            Self::median(&self.n6),
            100.0 * over(&self.n6, 16.81),
            Self::mean(&self.n3),
            Self::median(&self.n3),
            100.0 * over(&self.n3, 11.34),
        );
    }
}

/// Which plane a marker's frame levels with: a floor marker faces up (z-up), a wall marker
/// hangs upright (its y up).
fn plane_of(world_from_marker: &Pose) -> GroundPlane {
    if (world_from_marker.rotation * Vector3::z()).z > 0.9 {
        GroundPlane::ZUp
    } else {
        GroundPlane::WallMarker
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// Render the walk's frames, localise each as the run loop does (no previous pose: every
/// frame on its own) and score the fixes against truth. `truth_map` is the map the truth is
/// in (the localiser may hold a perturbed one).
fn score(walk: &Walk, truth_map: &MarkerMap, kind: LocaliserKind, mount: CameraMount) -> Nees {
    let camera = camera_of(walk);
    let mut loc = Localiser::new(kind, mount, LocateOptions::default());
    let opts = loc.options().pose.clone();
    let mut observed = Vec::new();
    let mut out = Nees::default();
    let camera_from_robot = mount.robot_from_camera.inverse();
    for (k, markers) in detections() {
        let k = *k;
        out.frames += 1;
        estimate_poses(
            markers,
            &camera,
            &opts,
            |id| loc.prior(id, None),
            &mut observed,
        );
        let Some(fix) = loc.update(&observed) else {
            continue;
        };
        let world_from_robot = walk.world_from_camera[k].compose(&camera_from_robot);
        let (truth, plane) = match fix.frame {
            FixFrame::World => (world_from_robot, GroundPlane::ZUp),
            FixFrame::Marker(id) => {
                let wm = truth_map.get(id).expect("a walk marker").world_from_marker;
                (wm.inverse().compose(&world_from_robot), plane_of(&wm))
            }
        };
        out.ambiguous += fix.ambiguous as usize;
        let cov = fix.uncertainty.covariance;
        let (Some(inv6), Some(inv3)) = (
            cov.try_inverse()
                .filter(|m| m.iter().all(|v| v.is_finite())),
            planar_covariance(&fix.robot, &cov, plane)
                .try_inverse()
                .filter(|m| m.iter().all(|v| v.is_finite())),
        ) else {
            out.unknown += 1;
            continue;
        };
        let e = pose_difference(&fix.robot, &truth);
        out.n6.push((e.transpose() * inv6 * e)[(0, 0)]);
        let (pe, pt) = (planar(&fix.robot, plane), planar(&truth, plane));
        let e3 = Vector3::new(pt.x - pe.x, pt.y - pe.y, wrap(pt.heading - pe.heading));
        out.n3.push((e3.transpose() * inv3 * e3)[(0, 0)]);
    }
    out
}

/// The camera 0.1 m ahead of and 0.3 m above the robot's origin, tilted 10° down and turned 5°
/// left: a mount that is not the identity, so the propagation through it is exercised.
fn mount() -> CameraMount {
    CameraMount::forward_facing_rpy_deg([0.1, 0.0, 0.3], [0.0, 10.0, 5.0])
}

/// The walk's map with every marker moved by its `sigma` (N(0, σ²/3) per axis for position and
/// rotation, as `map build` states σ = √trace).
fn perturbed(map: &MarkerMap, sigma: [f64; 2], seed: u64) -> MarkerMap {
    let mut rng = SplitMix64::new(seed);
    let mut out = map.clone();
    let (sp, sa) = (sigma[0] / 3f64.sqrt(), sigma[1].to_radians() / 3f64.sqrt());
    for m in out.markers.values_mut() {
        let dp = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sp;
        let da = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sa;
        m.world_from_marker = Pose::new(
            Rotation3::new(da) * m.world_from_marker.rotation,
            m.world_from_marker.translation + dp,
        );
        m.sigma = Some(sigma);
    }
    out
}

/// Mean NEES / dof must lie in [0.7, 1.5]: above, the covariances are over-confident (unsafe to
/// fuse); below, needlessly pessimistic. (With one constant corner noise of 0.09 px the map walk
/// fell to NEES3 / 3 = 0.69 once the contrast-relative threshold and the candidate-quad stages
/// became the default, 2026-12-25, and the bound was lowered to 0.6 for a day; the per-size
/// corner noise of tests/corner_noise.rs and the merged-branch spread brought it back.)
fn assert_band(name: &str, n: &Nees) {
    n.report(name);
    let (r6, r3) = n.ratios();
    assert!(
        n.n6.len() >= 100,
        "{name}: only {} scored fixes",
        n.n6.len()
    );
    assert!(
        n.unknown == 0,
        "{name}: {} fixes without a covariance",
        n.unknown
    );
    assert!(
        (0.7..=1.5).contains(&r6),
        "{name}: mean NEES6 / 6 = {r6:.2}"
    );
    assert!(
        (0.7..=1.5).contains(&r3),
        "{name}: mean NEES3 / 3 = {r3:.2}"
    );
}

#[test]
fn single_marker_fixes_are_consistent() {
    let walk = walk();
    let kind = LocaliserKind::SingleMarker {
        length: walk.opts.length_m,
        lengths: Vec::new(),
        plane: GroundPlane::WallMarker,
    };
    let n = score(&walk, &walk.map, kind, mount());
    assert_band("single marker", &n);
}

#[test]
fn map_fixes_are_consistent() {
    let walk = walk();
    let true_map = LocaliserKind::Map(Box::new(walk.map.clone()));
    let n = score(&walk, &walk.map, true_map, mount());
    assert_band("map (true map)", &n);
    // A map off by its stated σ (5 mm, 0.3°: a built map's figures): the fixes must carry it.
    let off = perturbed(&walk.map, [0.005, 0.3], 99);
    let n = score(&walk, &walk.map, LocaliserKind::Map(Box::new(off)), mount());
    assert_band("map (σ 5 mm, 0.3°)", &n);
}

/// The pixel σ prior (`PoseOptions::prior_pixel_sigma`, fitted on other walks by
/// tests/corner_noise.rs) covers the detector's corner noise on these frames, size by size:
/// every detected marker against its exact projection, per side bin σ² = mean eᵀK⁻¹e / 8 (the
/// statistic the covariance uses), within 25 % of the prior. (With the opt-in blurred-grid fit
/// of small markers, `detect::edge_model`, the measured σ is 0.74–0.75 × the prior; a prior
/// fitted to that made the fixes over-confident, since the fit's corner errors are correlated
/// across the four corners, which the per-corner shape K does not model: docs/POSE.md.) Also
/// checks there is no radial corner bias left (corners pulled inside the marker make every
/// marker look farther and every covariance optimistic in depth), which no σ could absorb.
#[test]
fn pixel_sigma_prior_is_the_measured_corner_noise() {
    let walk = walk();
    let opts = PoseOptions::default();
    let edges = [12.0, 23.0, 32.0, 45.0, 64.0, 1e9];
    // Per bin: markers, Σ eᵀK⁻¹e / σ₀(side)², Σ eᵀK⁻¹e.
    let mut bins = [(0usize, 0.0, 0.0); 5];
    let (mut s2, mut n, mut radial) = (0.0, 0usize, 0.0);
    for (k, found) in detections() {
        for (id, tc) in walk.true_corners(*k, 10.0) {
            let Some(m) = found.iter().find(|m| m.id == id) else {
                continue;
            };
            let c = tc
                .iter()
                .fold([0.0, 0.0], |a, p| [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0]);
            let dc = m.corners.map(|p| [p[0] as f64, p[1] as f64]);
            let mut e = nalgebra::SVector::<f64, 8>::zeros();
            for (i, (d, t)) in dc.iter().zip(&tc).enumerate() {
                let (dx, dy) = (d[0] - t[0], d[1] - t[1]);
                let (rx, ry) = (t[0] - c[0], t[1] - c[1]);
                (e[2 * i], e[2 * i + 1]) = (dx, dy);
                s2 += dx * dx + dy * dy;
                radial += (dx * rx + dy * ry) / rx.hypot(ry);
                n += 1;
            }
            let side = mean_side_px(&dc);
            let Some(ki) = corner_noise_shape(&dc).and_then(|k| k.try_inverse()) else {
                continue;
            };
            let q = (e.transpose() * ki * e)[(0, 0)];
            if let Some(b) = edges.windows(2).position(|w| side >= w[0] && side < w[1]) {
                bins[b].0 += 1;
                bins[b].1 += q / opts.prior_pixel_sigma(side).powi(2);
                bins[b].2 += q;
            }
        }
    }
    let rms = (s2 / (2 * n) as f64).sqrt();
    let bias = radial / n as f64;
    eprintln!(
        "corners: {n}, error RMS per coordinate {rms:.4} px, mean radial offset {bias:+.4} px"
    );
    assert!(n >= 1000, "only {n} corners matched");
    let mut checked = 0;
    for (w, (m, ratio, q)) in edges.windows(2).zip(bins) {
        let (ratio, sigma) = (
            (ratio / (8.0 * m as f64)).sqrt(),
            (q / (8.0 * m as f64)).sqrt(),
        );
        eprintln!(
            "side {:.0}–{:.0} px: {m} markers, corner σ {sigma:.4} px = {ratio:.2} × the prior",
            w[0],
            w[1].min(999.0)
        );
        if m >= 50 {
            checked += 1;
            assert!(
                (ratio - 1.0).abs() < 0.25,
                "side {}–{} px: corner noise {ratio:.2} × the prior",
                w[0],
                w[1]
            );
        }
    }
    assert!(checked >= 3, "only {checked} side bins with 50 markers");
    assert!(bias.abs() < 0.05, "radial corner bias {bias:.4} px");
}
