//! Subpixel corner refinement, OpenCV's `cornerSubPix` step for step: at the true corner every
//! image gradient in the window is orthogonal to the vector from the corner to the pixel, so the
//! corner is the least-squares point q minimising Σ w·(∇I·(p − q))²; iterate from the guess.

use crate::image::ImageView;
use nalgebra::{Matrix6, Vector6};

/// Stop rule (OpenCV `TermCriteria(MAX_ITER | EPS, max_iter, eps)`).
#[derive(Clone, Copy, Debug)]
pub struct SubpixCriteria {
    pub max_iter: usize,
    pub eps: f64,
}

/// Refine `p` with a (2·half_win+1)² window, Gaussian-weighted as OpenCV's. Returns the guess
/// unchanged when the iteration walks further than the window from it (poor convergence),
/// exactly as OpenCV does, so a bad guess never turns into a far-away wrong corner.
pub fn corner_subpix(img: &ImageView, p: [f32; 2], half_win: usize, c: SubpixCriteria) -> [f32; 2] {
    let w = half_win.max(1) as i64;
    let win = (2 * w + 1) as usize;
    let mut mask = vec![0f32; win * win];
    for i in 0..win {
        let y = (i as i64 - w) as f32 / w as f32;
        let vy = (-y * y).exp();
        for j in 0..win {
            let x = (j as i64 - w) as f32 / w as f32;
            mask[i * win + j] = vy * (-x * x).exp();
        }
    }
    let bw = win + 2;
    let mut buf = vec![0f32; bw * bw];
    let (cols, rows) = (img.width() as f32, img.height() as f32);
    let max_iter = c.max_iter.clamp(1, 100);
    let eps2 = c.eps.max(0.0).powi(2);
    let start = p;
    let mut ci = p;
    let mut iter = 0;
    loop {
        // getRectSubPix: bilinear samples on a grid centred on ci (border replicated).
        let ox = ci[0] - (bw as f32 - 1.0) / 2.0;
        let oy = ci[1] - (bw as f32 - 1.0) / 2.0;
        for yy in 0..bw {
            for xx in 0..bw {
                buf[yy * bw + xx] = img.sample_bilinear(ox + xx as f32, oy + yy as f32);
            }
        }
        let (mut a, mut b, mut cc, mut bb1, mut bb2) = (0f64, 0f64, 0f64, 0f64, 0f64);
        for i in 0..win {
            let py = i as f64 - w as f64;
            for j in 0..win {
                let m = mask[i * win + j] as f64;
                let at = (i + 1) * bw + j + 1;
                let gx = (buf[at + 1] - buf[at - 1]) as f64;
                let gy = (buf[at + bw] - buf[at - bw]) as f64;
                let (gxx, gxy, gyy) = (gx * gx * m, gx * gy * m, gy * gy * m);
                let px = j as f64 - w as f64;
                a += gxx;
                b += gxy;
                cc += gyy;
                bb1 += gxx * px + gxy * py;
                bb2 += gxy * px + gyy * py;
            }
        }
        let det = a * cc - b * b;
        if det.abs() <= f64::EPSILON * f64::EPSILON {
            break;
        }
        let s = 1.0 / det;
        let nx = (ci[0] as f64 + cc * s * bb1 - b * s * bb2) as f32;
        let ny = (ci[1] as f64 - b * s * bb1 + a * s * bb2) as f32;
        let err = ((nx - ci[0]) as f64).powi(2) + ((ny - ci[1]) as f64).powi(2);
        ci = [nx, ny];
        if !(ci[0] >= 0.0 && ci[0] < cols && ci[1] >= 0.0 && ci[1] < rows) {
            break;
        }
        iter += 1;
        if iter >= max_iter || err <= eps2 {
            break;
        }
    }
    if !((ci[0] - start[0]).abs() <= w as f32 && (ci[1] - start[1]).abs() <= w as f32) {
        ci = start;
    }
    ci
}

/// Saddle-point refinement of a chessboard X-junction: fit I(x, y) ≈ a·x² + b·xy + c·y² + d·x +
/// e·y + f by Gaussian-weighted least squares (σ = radius/2) to a (2·radius+1)² bilinear patch
/// centred on the estimate, move to the quadratic's stationary point and repeat (up to `iters`
/// times, until the step is below 0.001 px).
///
/// Why: the quadratic's stationary point is the junction's point of symmetry, which a blurred
/// X-junction keeps under any local affine warp, whereas `cornerSubPix`'s gradient condition
/// leaves errors of several hundredths of a pixel on rendered ChArUco views (not analysed further;
/// the window clipped by the marker corners is one suspect). With radius 4 it cuts the corner
/// error vs the exact truth 2–3-fold there (figures at `CharucoDetector::saddle_radius`).
///
/// Returns `p` unchanged when the fit is not a saddle (det of the Hessian ≥ 0: no junction, or
/// flat patch) or the estimate walks further than `radius` from `p`.
pub fn saddle_refine(img: &ImageView, p: [f32; 2], radius: usize, iters: usize) -> [f32; 2] {
    let r = radius.max(1) as i64;
    let s2 = 2.0 * (r as f64 / 2.0).powi(2);
    // The design matrix depends only on the integer offsets, so its normal matrix is fixed.
    let mut m = Matrix6::<f64>::zeros();
    for y in -r..=r {
        for x in -r..=r {
            let (xf, yf) = (x as f64, y as f64);
            let a = Vector6::new(xf * xf, xf * yf, yf * yf, xf, yf, 1.0);
            m += (-(xf * xf + yf * yf) / s2).exp() * a * a.transpose();
        }
    }
    let Some(chol) = m.cholesky() else {
        return p;
    };
    let mut q = [p[0] as f64, p[1] as f64];
    for _ in 0..iters.max(1) {
        let mut v = Vector6::<f64>::zeros();
        for y in -r..=r {
            for x in -r..=r {
                let (xf, yf) = (x as f64, y as f64);
                let w = (-(xf * xf + yf * yf) / s2).exp();
                let i = img.sample_bilinear((q[0] + xf) as f32, (q[1] + yf) as f32) as f64;
                v += w * i * Vector6::new(xf * xf, xf * yf, yf * yf, xf, yf, 1.0);
            }
        }
        let c = chol.solve(&v);
        let (h11, h12, h22) = (2.0 * c[0], c[1], 2.0 * c[2]);
        let det = h11 * h22 - h12 * h12;
        // Not a saddle (or NaN): leave the corner where cornerSubPix put it.
        if det.is_nan() || det >= 0.0 {
            return p;
        }
        // H·δ = −(d, e)
        let dx = (-c[3] * h22 + c[4] * h12) / det;
        let dy = (-c[4] * h11 + c[3] * h12) / det;
        q = [q[0] + dx, q[1] + dy];
        if !((q[0] - p[0] as f64).abs() <= r as f64 && (q[1] - p[1] as f64).abs() <= r as f64) {
            return p;
        }
        if dx * dx + dy * dy < 1e-6 {
            break;
        }
    }
    [q[0] as f32, q[1] as f32]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    /// A blurred X-junction at `c` whose two edges run at 10° and 95° (an affinely warped square
    /// corner, as perspective makes it locally), 8-bit quantised.
    fn junction(c: [f64; 2]) -> GrayImage {
        let (w, h) = (41, 41);
        let n1 = [10f64.to_radians().sin(), -10f64.to_radians().cos()];
        let n2 = [95f64.to_radians().sin(), -95f64.to_radians().cos()];
        let mut data = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let d = [x as f64 - c[0], y as f64 - c[1]];
                let s1 = (n1[0] * d[0] + n1[1] * d[1]) / 0.8;
                let s2 = (n2[0] * d[0] + n2[1] * d[1]) / 0.8;
                data[y * w + x] = (128.0 + 100.0 * s1.tanh() * s2.tanh()).round() as u8;
            }
        }
        GrayImage::from_vec(w, h, data).unwrap()
    }

    #[test]
    fn saddle_step_finds_a_skewed_junction_to_a_hundredth_of_a_pixel() {
        let c = [20.3, 19.65];
        let img = junction(c);
        let v = img.view().unwrap();
        let start = [(c[0] + 0.7) as f32, (c[1] - 0.5) as f32];
        let q = saddle_refine(&v, start, 4, 3);
        let err = ((q[0] as f64 - c[0]).powi(2) + (q[1] as f64 - c[1]).powi(2)).sqrt();
        assert!(err < 0.01, "saddle error {err} px at {q:?}");
    }

    #[test]
    fn saddle_step_leaves_points_without_a_junction_alone() {
        // Flat patch: no stationary saddle.
        let flat = GrayImage::filled(21, 21, 90);
        let p = [10.2, 9.7];
        assert_eq!(saddle_refine(&flat.view().unwrap(), p, 4, 3), p);
    }
}
