//! Subpixel corner refinement, OpenCV's `cornerSubPix` step for step: at the true corner every
//! image gradient in the window is orthogonal to the vector from the corner to the pixel, so the
//! corner is the least-squares point q minimising Σ w·(∇I·(p − q))²; iterate from the guess.

use crate::image::ImageView;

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
