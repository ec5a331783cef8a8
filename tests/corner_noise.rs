//! The default detector's corner error against exact truth, as a function of the marker's side
//! in pixels: the measurement behind `PoseOptions::pixel_sigma_px` and
//! `PoseOptions::pixel_sigma_side_exponent` (the per-size corner-noise prior of the pose
//! covariance, docs/POSE.md "Covariance of a fix").
//!
//! It is fitted on frames that are NOT those of `tests/fix_covariance.rs` (which checks the
//! covariances the model gives): walks of `synth::walk`'s room with other seeds (other marker
//! placements, other per-frame blur and noise), other frame offsets and other printed marker
//! sizes (10, 16 and 25 cm, so that the sides span 10–200 px), with the held-out scenes' blur
//! (0.3–1.2 px) and noise (1–5 grey levels) as in that test.
//!
//! The statistic is the one the covariance uses: per matched marker the whitened truth error
//! q = eᵀ·K⁻¹·e over its 8 corner coordinates (K = `pose::corner_noise_shape` of the detected
//! quad, as the pose solve builds it), whose expectation is 8·σ² when the model is right. The
//! fit is the Gaussian maximum likelihood of σ(s) = σ_ref·(s_ref / s)^p over all markers (s the
//! detected quad's mean side, what `MarkerPose::side_px` reports), by a grid over p with σ_ref
//! in closed form. Printed per side bin: markers, q-based σ, plain RMS per coordinate, the model,
//! and the mean radial corner offset (a bias no σ can absorb).
//!
//! `cargo test --release --test corner_noise -- --ignored --nocapture` (≈ 3 min, release).

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::pose::{corner_noise_shape, mean_side_px, PoseOptions};
use markerloc::synth::walk::{Walk, WalkOptions};
use nalgebra::SVector;

/// The reference side of the fit (px): about the walk's median marker.
const S_REF: f64 = 40.0;

/// One matched marker: detected mean side (px), q = eᵀK⁻¹e, Σ|e|² (px²), Σ radial offset (px).
struct Sample {
    side: f64,
    q: f64,
    e2: f64,
    radial: f64,
    /// Per side: the normal displacement of its start and end corner, (Σ u_s·u_e, Σ u_s² + u_e²).
    ends: (f64, f64),
}

/// Every `stride`-th frame from `offset` of a walk (seed, marker length) through the default
/// detector, each detected marker against its exact corners.
fn measure(seed: u64, length_m: f64, stride: usize, offset: usize, out: &mut Vec<Sample>) {
    let mut o = WalkOptions::room(seed);
    o.length_m = length_m;
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let walk = Walk::new(o, dict.clone());
    let mut detector = Detector::new(vec![dict], DetectorParams::default()).unwrap();
    for k in (offset..walk.world_from_camera.len()).step_by(stride) {
        let img = walk.render_frame(k).expect("render");
        let found = detector.detect(img.view().unwrap()).to_vec();
        for (id, tc) in walk.true_corners(k, 8.0) {
            let Some(m) = found.iter().find(|m| m.id == id) else {
                continue;
            };
            let dc = m.corners.map(|p| [p[0] as f64, p[1] as f64]);
            let Some(k8) = corner_noise_shape(&dc) else {
                continue;
            };
            let Some(ki) = k8.try_inverse() else {
                continue;
            };
            let mut e = SVector::<f64, 8>::zeros();
            let c = tc
                .iter()
                .fold([0.0, 0.0], |a, p| [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0]);
            let mut radial = 0.0;
            for (i, (d, t)) in dc.iter().zip(&tc).enumerate() {
                e[2 * i] = d[0] - t[0];
                e[2 * i + 1] = d[1] - t[1];
                let (rx, ry) = (t[0] - c[0], t[1] - c[1]);
                radial += (e[2 * i] * rx + e[2 * i + 1] * ry) / rx.hypot(ry);
            }
            let mut ends = (0.0, 0.0);
            for j in 0..4 {
                let (a, b) = (dc[j], dc[(j + 1) % 4]);
                let len = (b[0] - a[0]).hypot(b[1] - a[1]);
                let n = [-(b[1] - a[1]) / len, (b[0] - a[0]) / len];
                let e_at = |i: usize| n[0] * e[2 * i] + n[1] * e[2 * i + 1];
                let (us, ue) = (e_at(j), e_at((j + 1) % 4));
                ends.0 += us * ue;
                ends.1 += us * us + ue * ue;
            }
            out.push(Sample {
                ends,
                side: mean_side_px(&dc),
                q: (e.transpose() * ki * e)[(0, 0)],
                e2: e.norm_squared(),
                radial,
            });
        }
    }
}

/// Gaussian log-likelihood (up to a constant) of the q's under σ(s) = σ_ref·(S_REF/s)^p, and the
/// σ_ref that maximises it for this p.
fn fit_for(samples: &[Sample], p: f64) -> (f64, f64) {
    let f2 = |s: f64| (S_REF / s).powf(2.0 * p);
    let n = samples.len() as f64;
    let s_ref2 = samples.iter().map(|x| x.q / f2(x.side)).sum::<f64>() / (8.0 * n);
    let ll = samples
        .iter()
        .map(|x| {
            let v = s_ref2 * f2(x.side);
            -0.5 * (8.0 * v.ln() + x.q / v)
        })
        .sum::<f64>();
    (ll, s_ref2.sqrt())
}

#[test]
#[ignore = "measurement, ≈ 3 min of rendering (release): cargo test --release --test corner_noise -- --ignored --nocapture"]
fn corner_noise_by_marker_side() {
    let mut samples = Vec::new();
    // Not fix_covariance's walk (seed 17, 16 cm, frames 0, 12, 24, ...).
    for (seed, length) in [(5, 0.10), (23, 0.16), (41, 0.25)] {
        measure(seed, length, 6, 3, &mut samples);
    }
    let n = samples.len();
    assert!(n >= 1000, "only {n} markers matched");
    let best = (0..=150)
        .map(|i| i as f64 / 100.0)
        .map(|p| (p, fit_for(&samples, p)))
        .max_by(|a, b| a.1 .0.total_cmp(&b.1 .0))
        .unwrap();
    let (p, (ll, s_ref)) = best;
    let (ll0, s0) = fit_for(&samples, 0.0);
    let model = |s: f64| s_ref * (S_REF / s).powf(p);
    let opts = PoseOptions::default();
    eprintln!(
        "{n} markers; fit σ(s) = {s_ref:.4} px · ({S_REF} px / s)^{p:.2} (log-likelihood {ll:.1}); \
         constant σ {s0:.4} px (log-likelihood {ll0:.1}); PoseOptions::default(): {} px · ({} px / s)^{}",
        opts.pixel_sigma_px, opts.pixel_sigma_ref_side_px, opts.pixel_sigma_side_exponent
    );
    eprintln!("side px   | markers | σ from eᵀK⁻¹e | RMS per coord | model | mean radial offset");
    let edges = [8.0, 12.0, 16.0, 23.0, 32.0, 45.0, 64.0, 90.0, 128.0, 1e9];
    for w in edges.windows(2) {
        let b: Vec<&Sample> = samples
            .iter()
            .filter(|x| x.side >= w[0] && x.side < w[1])
            .collect();
        if b.is_empty() {
            continue;
        }
        let m = b.len() as f64;
        let sq = (b.iter().map(|x| x.q).sum::<f64>() / (8.0 * m)).sqrt();
        let rms = (b.iter().map(|x| x.e2).sum::<f64>() / (8.0 * m)).sqrt();
        let mid = (b.iter().map(|x| x.side.ln()).sum::<f64>() / m).exp();
        let radial = b.iter().map(|x| x.radial).sum::<f64>() / (4.0 * m);
        let rho =
            2.0 * b.iter().map(|x| x.ends.0).sum::<f64>() / b.iter().map(|x| x.ends.1).sum::<f64>();
        eprintln!(
            "{:>4.0}–{:<4.0} | {:>7} | {sq:>13.4} | {rms:>13.4} | {:.4} | {radial:+.4} | end correlation {rho:+.3}",
            w[0],
            w[1].min(999.0),
            b.len(),
            model(mid)
        );
    }
    let f2 = |s: f64| model(s).powi(2);
    let rho = 2.0 * samples.iter().map(|x| x.ends.0 / f2(x.side)).sum::<f64>()
        / samples.iter().map(|x| x.ends.1 / f2(x.side)).sum::<f64>();
    eprintln!("end correlation along the side normal (σ-normalised, all sides): {rho:+.3}");
    // The measurement must be able to tell: smaller markers are noisier.
    assert!(p > 0.2, "exponent {p}");
}
