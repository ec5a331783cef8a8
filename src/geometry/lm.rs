//! Levenberg–Marquardt refinement of a 6-DoF pose by reprojection error in pixels, through the
//! full distortion model (the IPPE start is computed on undistorted normalized points, which
//! weights the corners wrongly when distortion is strong; refining in pixels fixes that).
//!
//! Parameterisation: `R ← exp([δω]×)·R`, `t ← t + δt`, so the Jacobian of a camera-frame point
//! `p = R·X + t` is `[−[R·X]× | I]` — no singularities, and cheap (analytic, no finite differences).

use super::camera::Camera;
use super::se3::Pose;
use nalgebra::{Matrix6, Rotation3, Vector3, Vector6};

/// Outcome of a refinement.
#[derive(Clone, Copy, Debug)]
pub struct Refined {
    pub pose: Pose,
    /// Root mean square of the per-corner reprojection distance, pixels.
    pub rms_px: f64,
    pub iterations: usize,
}

/// Sum of squared pixel residuals; infinite when a point is not in front of the camera.
pub fn reprojection_cost(
    camera: &Camera,
    pose: &Pose,
    object: &[Vector3<f64>],
    pixels: &[[f64; 2]],
) -> f64 {
    let mut s = 0.0;
    for (x, px) in object.iter().zip(pixels) {
        let p = pose.transform_point(x);
        if p.z <= 1e-12 {
            return f64::INFINITY;
        }
        let q = camera.project(&p);
        s += (q[0] - px[0]).powi(2) + (q[1] - px[1]).powi(2);
    }
    s
}

/// RMS reprojection distance in pixels.
pub fn reprojection_rms(
    camera: &Camera,
    pose: &Pose,
    object: &[Vector3<f64>],
    pixels: &[[f64; 2]],
) -> f64 {
    (reprojection_cost(camera, pose, object, pixels) / object.len().max(1) as f64).sqrt()
}

/// Minimise the pixel reprojection error starting from `init`. Stops when a step changes the
/// cost by less than 1e-12 relative (or after `max_iterations` accepted/rejected steps).
pub fn refine_pose(
    camera: &Camera,
    object: &[Vector3<f64>],
    pixels: &[[f64; 2]],
    init: &Pose,
    max_iterations: usize,
) -> Refined {
    let mut pose = *init;
    let mut cost = reprojection_cost(camera, &pose, object, pixels);
    let n = object.len().max(1) as f64;
    if !cost.is_finite() {
        return Refined {
            pose,
            rms_px: f64::INFINITY,
            iterations: 0,
        };
    }
    let mut lambda = 1e-3;
    let mut it = 0;
    while it < max_iterations && cost > 0.0 {
        it += 1;
        let mut jtj = Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for (x, px) in object.iter().zip(pixels) {
            let rx = pose.rotation * x;
            let p = rx + pose.translation;
            let (q, jp) = camera.project_with_jacobian(&p);
            let r = [q[0] - px[0], q[1] - px[1]];
            for k in 0..2 {
                // Row k of jp·[−[rx]× | I]: a·(−[rx]×) = (rx × a)ᵀ, then a itself.
                let a = Vector3::new(jp[(k, 0)], jp[(k, 1)], jp[(k, 2)]);
                let w = rx.cross(&a);
                let row = Vector6::new(w.x, w.y, w.z, a.x, a.y, a.z);
                jtj.syger(1.0, &row, &row, 1.0);
                jtr.axpy(r[k], &row, 1.0);
            }
        }
        // syger fills the lower triangle only.
        jtj.fill_upper_triangle_with_lower_triangle();
        let mut improved = false;
        // Try increasing damping until the cost goes down (or damping is absurd).
        while lambda < 1e12 {
            let mut a = jtj;
            for i in 0..6 {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-9);
            }
            let Some(ch) = a.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let d = ch.solve(&(-jtr));
            let cand = Pose {
                rotation: Rotation3::new(Vector3::new(d[0], d[1], d[2])) * pose.rotation,
                translation: pose.translation + Vector3::new(d[3], d[4], d[5]),
            };
            let c = reprojection_cost(camera, &cand, object, pixels);
            if c < cost {
                let rel = (cost - c) / cost;
                pose = cand;
                cost = c;
                lambda = (lambda * 0.1).max(1e-9);
                // Converged when the cost no longer moves or the step is at rounding level.
                let tiny = d.fixed_rows::<3>(0).norm() < 1e-12
                    && d.fixed_rows::<3>(3).norm() < 1e-12 * (1.0 + pose.translation.norm());
                improved = rel > 1e-12 && !tiny;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Refined {
        pose,
        rms_px: (cost / n).sqrt(),
        iterations: it,
    }
}
