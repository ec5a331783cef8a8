//! The edge offset of a small marker from a blurred-grid model of its pixels.
//!
//! Why: a half-way edge finder puts the corners of a gamma-encoded, blurred marker inside it
//! (blur happens in light, the image stores v = l^(1/γ)); the edge ruler
//! ([`super::refine::edge_bias`]) measures that offset on the marker's interior transitions,
//! but only where the cells are at least [`super::refine::RULER_MIN_CELL_PX`] wide: below, the
//! transitions of neighbouring cells overlap and no longer move like the outer edges. Those are
//! exactly the far markers (a 0.1 m marker at 3–4 m is 15–20 px, cells of 2.5–3.3 px), where a
//! third of a pixel of inward corners makes the distance 2–3 % long.
//!
//! What is fitted instead is the whole picture: the decoded marker is a known grid of black and
//! white cells with a white quiet zone around it; blurred by a Gaussian of σ px in light and
//! stored with a gamma, each pixel is
//!
//! ```text
//! v = v_w · (ℓ_b + (1 − ℓ_b) · W)^(1/γ),   ℓ_b = (v_b / v_w)^γ,
//! W = 1 − Σ_black cells (Φ((u − x₀)/s_x) − Φ((u − x₁)/s_x)) · (Φ((v − y₀)/s_y) − Φ((v − y₁)/s_y))
//! ```
//!
//! with (u, v) the pixel in the cell coordinates of the refined corners' homography, and the
//! true grid expanded from them by `d` px on every side (its lines at −δ + j·(1 + 2δ/k), δ = d
//! over the cell size). Five unknowns (v_b, v_w, σ, γ, d) from the few hundred pixels of a small
//! marker and a ring of its quiet zone, by Gauss–Newton with Levenberg damping and Huber
//! weights (clutter reaching into the quiet zone). γ and σ are told apart by the shape of the
//! transitions (a gamma-encoded edge is steep on its dark side, soft on its light one), so no
//! camera gamma is assumed. `d` is what the sides must move out.
//!
//! Written by hand: this is a five-parameter fit with analytic derivatives over a fixed-size
//! stack buffer, run for each small marker in the hot path; a general least-squares crate
//! would allocate per call and know nothing of the model's structure (only the 2–3 rows and
//! columns of cells near a pixel are summed).
//!
//! Measured on the distance table's renders (`scripts/distance_table.py --repeats 20`, one
//! marker of 15–20 px, γ 2.2, blur σ 1): see README "Gamma-encoded cameras".

use crate::image::ImageView;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Most cells per side (border included) the fit models: 8x8 data cells and their border.
pub const MAX_GRID: usize = 10;
/// Most pixels one fit reads (a marker of cells under 4 px with its quiet-zone ring: 10 cells
/// of 4 px and 0.75 cell around is 46² ≈ 2100, of which every other one is read).
const MAX_SAMPLES: usize = 1200;
/// Width (cells) of the quiet-zone ring read around the marker: enough to see the whole outer
/// transition, little enough to stay inside a one-cell quiet zone.
const MARGIN_CELLS: f32 = 0.75;
/// Gauss–Newton steps at most (a fit from the refined corners takes 3–5).
const MAX_ITERATIONS: usize = 10;
/// A step that moves no corner by more than this (cells; 0.003 px for 3 px cells) ends the fit.
const CONVERGED_CELLS: f64 = 3e-3;
/// Parameters: black and white (stored levels), blur σ (px), γ, and the four corners' moves
/// (cell units, x and y each) from the given corners.
const NP: usize = 12;
type Params = [f64; NP];
/// Largest corner move (cells) a fit may make: further, the given corners were not of this
/// marker's grid, or the model does not describe the picture.
const MAX_MOVE_CELLS: f64 = 0.5;

/// Φ, the standard normal CDF, and its density φ on [−[`PHI_RANGE`], +[`PHI_RANGE`]] in
/// [`PHI_STEPS`] steps, linearly interpolated (error ≲ 2·10⁻⁷, far below a grey level): the fit
/// evaluates both a dozen times per pixel and iteration, where `exp` and `erf` would be most of
/// its time.
const PHI_RANGE: f64 = 5.0;
const PHI_STEPS: usize = 4096;
static PHI: [[f32; 2]; PHI_STEPS + 1] = phi_table();

/// erf by its Taylor series (exact to ~1e-12 for |x| ≤ 3.6, all the table needs), in a const
/// fn so the table is built at compile time.
const fn erf_series(x: f64) -> f64 {
    let mut term = x; // x^(2n+1) (−1)^n / n!
    let mut sum = x;
    let mut n = 1;
    while n < 120 {
        term = -term * x * x / n as f64;
        sum += term / (2 * n + 1) as f64;
        n += 1;
    }
    sum * std::f64::consts::FRAC_2_SQRT_PI
}

/// e^x for x ≤ 0 of moderate size, in a const fn: the series of e^(x/32), squared five times.
const fn exp_const(x: f64) -> f64 {
    let y = x / 32.0;
    let (mut term, mut sum, mut n) = (1.0, 1.0, 1);
    while n < 30 {
        term = term * y / n as f64;
        sum += term;
        n += 1;
    }
    let mut k = 0;
    while k < 5 {
        sum *= sum;
        k += 1;
    }
    sum
}

const fn phi_table() -> [[f32; 2]; PHI_STEPS + 1] {
    let mut t = [[0f32; 2]; PHI_STEPS + 1];
    let mut i = 0;
    while i <= PHI_STEPS {
        let z = -PHI_RANGE + 2.0 * PHI_RANGE * i as f64 / PHI_STEPS as f64;
        t[i][0] = (0.5 * (1.0 + erf_series(z * std::f64::consts::FRAC_1_SQRT_2))) as f32;
        t[i][1] = (exp_const(-0.5 * z * z) * 0.398_942_280_401_432_7) as f32;
        i += 1;
    }
    t
}

/// Φ(z) and its density φ(z) (the f64 reference's; the fit reads [`phi32`]).
#[cfg(test)]
#[inline]
fn phi(z: f64) -> (f64, f64) {
    if z <= -PHI_RANGE {
        return (0.0, 0.0);
    }
    if z >= PHI_RANGE {
        return (1.0, 0.0);
    }
    let t = (z + PHI_RANGE) * (PHI_STEPS as f64 / (2.0 * PHI_RANGE));
    let i = (t as usize).min(PHI_STEPS - 1);
    let f = t - i as f64;
    let ([c0, p0], [c1, p1]) = (PHI[i], PHI[i + 1]);
    (
        c0 as f64 + f * (c1 as f64 - c0 as f64),
        p0 as f64 + f * (p1 as f64 - p0 as f64),
    )
}

/// What the fit found on one marker.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridFit {
    /// The marker's corners (image px) where the model puts them.
    pub corners: [[f32; 2]; 4],
    /// Mean outward move of the corners from the given ones (px; positive: the marker is
    /// larger than the given corners say), and the largest standard error of a corner
    /// coordinate (px).
    pub outward: f64,
    pub corner_se: f64,
    /// Blur σ (px) and gamma of the fitted model.
    pub sigma: f64,
    pub gamma: f64,
    /// Stored grey levels of black and white.
    pub black: f64,
    pub white: f64,
    /// Pixels used, and the robust RMS of their residuals (grey levels).
    pub samples: usize,
    pub rms: f64,
}

/// The cells of a marker (border included), `true` = black, row-major, `k × k`; from its
/// canonical `code` (bit `row·n + col` of the `n × n` data cells, 1 = white) and border width.
pub fn black_cells(
    code: u64,
    n: usize,
    border: usize,
) -> Option<([bool; MAX_GRID * MAX_GRID], usize)> {
    let k = n + 2 * border;
    if n == 0 || k > MAX_GRID || n * n > 64 {
        return None;
    }
    let mut b = [true; MAX_GRID * MAX_GRID];
    for r in 0..n {
        for c in 0..n {
            b[(r + border) * k + c + border] = (code >> (r * n + c)) & 1 == 0;
        }
    }
    Some((b, k))
}

/// The corners of a dark-bordered marker as the blurred-grid model puts them, if the fit
/// passes its checks (see [`fit_grid`]).
pub fn fitted_corners(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    black: &[bool],
    k: usize,
) -> Option<[[f32; 2]; 4]> {
    fit_grid(img, corners, black, k).map(|f| f.corners)
}

/// The homography from cell coordinates ([0, k]², (0, 0) at `q[0]`, x towards `q[1]`) to the
/// image.
fn grid_to_image(q: &[[f32; 2]; 4], k: f64) -> Option<Matrix3<f64>> {
    let m = super::decode::unit_square_to_quad(q)?;
    let unit = Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], 1.0);
    Some(unit * Matrix3::new(1.0 / k, 0.0, 0.0, 0.0, 1.0 / k, 0.0, 0.0, 0.0, 1.0))
}

/// One pixel: its cell coordinates, the bilinear weights of the four corners at them (what a
/// corner's move moves this pixel by, fixed while the fit runs) and its stored value.
#[derive(Clone, Copy, Default)]
struct Sample {
    u: f32,
    v: f32,
    w: [f32; 4],
    value: f32,
}

impl Sample {
    fn new(u: f32, v: f32, value: f32, k: usize) -> Self {
        let (x, y) = (u / k as f32, v / k as f32);
        Sample {
            u,
            v,
            w: [(1.0 - x) * (1.0 - y), x * (1.0 - y), x * y, (1.0 - x) * y],
            value,
        }
    }
}

/// Φ(z) and φ(z) in f32, from the same table as the reference's [`phi`].
#[inline(always)]
fn phi32(z: f32) -> (f32, f32) {
    // Clamped, not branched on: the ends of the table are within 2·10⁻⁶ of the tails' 0 and 1,
    // and lines beyond ±5 s are common enough (a cell and its kernel's reach) to mispredict.
    // A NaN (a degenerate step) reads entry 0 and stays NaN: its cost is then never accepted.
    let t = ((z + PHI_RANGE as f32) * (PHI_STEPS as f32 / (2.0 * PHI_RANGE as f32)))
        .clamp(0.0, PHI_STEPS as f32 - 1e-3);
    let i = (t as usize).min(PHI_STEPS - 1);
    let f = t - i as f32;
    let ([c0, p0], [c1, p1]) = (PHI[i], PHI[i + 1]);
    (c0 + f * (c1 - c0), p0 + f * (p1 - p0))
}

/// The marker's cells as the hot loop reads them: 1 for black, 0 for white (multiplied, not
/// branched on: the cells' colours are what a branch predictor cannot guess), and their
/// summed-area table, which tells in four reads whether the cells within reach of a pixel's
/// kernel are all of one colour.
struct Grid {
    black: [f32; MAX_GRID * MAX_GRID],
    /// `sat[r·(k+1) + c]`: black cells in rows `< r`, columns `< c`.
    sat: [u8; (MAX_GRID + 1) * (MAX_GRID + 1)],
    k: usize,
}

impl Grid {
    fn new(black: &[bool], k: usize) -> Self {
        let mut g = Grid {
            black: [0.0; MAX_GRID * MAX_GRID],
            sat: [0; (MAX_GRID + 1) * (MAX_GRID + 1)],
            k,
        };
        let k1 = k + 1;
        for r in 0..k {
            for c in 0..k {
                let b = black[r * k + c];
                g.black[r * k + c] = if b { 1.0 } else { 0.0 };
                g.sat[(r + 1) * k1 + c + 1] =
                    g.sat[r * k1 + c + 1] + g.sat[(r + 1) * k1 + c] - g.sat[r * k1 + c] + b as u8;
            }
        }
        g
    }

    /// Black cells in rows `r0..r1`, columns `c0..c1` (all ≤ k).
    #[inline(always)]
    fn count(&self, r0: usize, r1: usize, c0: usize, c1: usize) -> i32 {
        let k1 = self.k + 1;
        let s = |r: usize, c: usize| self.sat[(r * k1 + c).min(self.sat.len() - 1)] as i32;
        s(r1, c1) - s(r0, c1) - s(r1, c0) + s(r0, c0)
    }
}

/// The grid lines `lo..=hi` (cells `lo..hi`) within reach of the kernel at `t` (cells), and
/// whether the kernel stays inside the grid (no part of it on the white quiet zone).
#[inline(always)]
fn window(t: f32, reach: f32, k: usize) -> (usize, usize, bool) {
    let kf = k as f32;
    let (a, b) = ((t - reach).floor(), (t + reach).ceil());
    // `as usize` saturates (NaN to 0): never out of 0..=k.
    let lo = (a.clamp(0.0, kf) as usize).min(k);
    let hi = (b.clamp(0.0, kf) as usize).min(k);
    (lo, hi, a >= 0.0 && b <= kf)
}

/// The kernel's fractions over the cells `lo..hi` along one axis at `t`: `f` in each cell,
/// and the unscaled differences of φ·z (`fs`, times −1/σ the derivative by σ) and of φ (`fp`,
/// times 1/s the derivative by `t`); the scale factors are applied once per pixel instead.
#[inline(always)]
fn axis32(
    t: f32,
    lo: usize,
    hi: usize,
    inv_s: f32,
    f: &mut [f32; MAX_GRID],
    fs: &mut [f32; MAX_GRID],
    fp: &mut [f32; MAX_GRID],
) {
    let z = (t - lo as f32) * inv_s;
    let (mut c0, mut p0) = phi32(z);
    let mut pz0 = p0 * z;
    for j in lo + 1..=hi.min(MAX_GRID) {
        let z = (t - j as f32) * inv_s;
        let (c1, p1) = phi32(z);
        let pz1 = p1 * z;
        f[j - 1] = c0 - c1;
        fs[j - 1] = pz0 - pz1;
        fp[j - 1] = p0 - p1;
        (c0, p0, pz0) = (c1, p1, pz1);
    }
}

/// What one pixel's kernel covers: cells of one colour only (the model is flat there: the
/// value is the black or white level, and it depends on nothing else), or both.
enum Covered {
    Flat { black: bool },
    Edge,
}

/// The model at one parameter vector in f32, with what every pixel shares worked out once:
/// the fit's hot loop. f32 is ample: values are good to ~10⁻⁵ grey levels and positions to
/// ~10⁻⁶ cell, against noise of grey levels and corner errors of 10⁻² px; the normal equations
/// are solved in f64 (see [`fit_samples`]). The f64 [`Model`] is its reference (tests).
struct Fast {
    e: [f32; 8],
    /// Blur in cells along x and y (its inverse), and the kernel's reach (4 s: beyond it Φ is
    /// within 3·10⁻⁵ of 0 or 1).
    inv_s: [f32; 2],
    reach: [f32; 2],
    inv_sigma: f32,
    vb: f32,
    vw: f32,
    /// ℓ_b = (v_b/v_w)^γ, ln(v_b/v_w), 1/γ, v_w/v_b.
    lb: f32,
    ln_ratio: f32,
    inv_g: f32,
    vw_over_vb: f32,
}

impl Fast {
    fn new(p: &Params, cell: [f64; 2]) -> Self {
        let ln_ratio = (p[0] / p[1]).ln();
        let s = [p[2] / cell[0], p[2] / cell[1]];
        Fast {
            e: std::array::from_fn(|i| p[4 + i] as f32),
            inv_s: [(1.0 / s[0]) as f32, (1.0 / s[1]) as f32],
            reach: [(4.0 * s[0]) as f32, (4.0 * s[1]) as f32],
            inv_sigma: (1.0 / p[2]) as f32,
            vb: p[0] as f32,
            vw: p[1] as f32,
            lb: (p[3] * ln_ratio).exp() as f32,
            ln_ratio: ln_ratio as f32,
            inv_g: (1.0 / p[3]) as f32,
            vw_over_vb: (p[1] / p[0]) as f32,
        }
    }

    /// The model's value at one sample and its derivatives by the parameters (as the
    /// reference's [`Model::predict`]; on a flat pixel only the value, its derivatives being
    /// 1 by its own level and 0 by everything else).
    #[inline(always)]
    fn predict(&self, grid: &Grid, s: &Sample, g: &mut [f32; NP]) -> (f32, Covered) {
        let (e, w, k) = (&self.e, &s.w, grid.k);
        // The true grid's corners are the given ones moved by e_i (cell units): see
        // `Model::predict`.
        let a = s.u - (w[0] * e[0] + w[1] * e[2] + w[2] * e[4] + w[3] * e[6]);
        let b = s.v - (w[0] * e[1] + w[1] * e[3] + w[2] * e[5] + w[3] * e[7]);
        let (lx, hx, in_x) = window(a, self.reach[0], k);
        let (ly, hy, in_y) = window(b, self.reach[1], k);
        let blacks = grid.count(ly, hy, lx, hx);
        if blacks == 0 {
            return (self.vw, Covered::Flat { black: false });
        }
        if in_x && in_y && blacks as usize == (hy - ly) * (hx - lx) {
            return (self.vb, Covered::Flat { black: true });
        }
        let (mut fx, mut fxs, mut fxp) = ([0f32; MAX_GRID], [0f32; MAX_GRID], [0f32; MAX_GRID]);
        let (mut fy, mut fys, mut fyp) = ([0f32; MAX_GRID], [0f32; MAX_GRID], [0f32; MAX_GRID]);
        axis32(a, lx, hx, self.inv_s[0], &mut fx, &mut fxs, &mut fxp);
        axis32(b, ly, hy, self.inv_s[1], &mut fy, &mut fys, &mut fyp);
        // Black coverage B = Σ_rows fy·(Σ_cols black·fx) and its (unscaled) derivatives.
        let (mut cov, mut cov_s, mut cov_a, mut cov_b) = (0f32, 0f32, 0f32, 0f32);
        for r in ly..hy {
            let row = &grid.black[r * k..r * k + k];
            let (mut sum, mut sum_s, mut sum_a) = (0f32, 0f32, 0f32);
            for c in lx..hx {
                let bl = row[c];
                sum += bl * fx[c];
                sum_s += bl * fxs[c];
                sum_a += bl * fxp[c];
            }
            cov += fy[r] * sum;
            cov_s += fys[r] * sum + fy[r] * sum_s;
            cov_a += fy[r] * sum_a;
            cov_b += fyp[r] * sum;
        }
        let cov_s = -cov_s * self.inv_sigma;
        let cov_a = cov_a * self.inv_s[0];
        let cov_b = cov_b * self.inv_s[1];
        let wf = (1.0 - cov).clamp(0.0, 1.0);
        let (lb, inv_g, vw) = (self.lb, self.inv_g, self.vw);
        let l = (lb + (1.0 - lb) * wf).max(1e-12);
        let inv_l = 1.0 / l;
        let ln_l = l.ln();
        let l_pow = (ln_l * inv_g).exp();
        let value = vw * l_pow;
        let l_pow_m1 = l_pow * inv_l;
        // ∂v/∂W, and W = 1 − B.
        let g_w = vw * inv_g * l_pow_m1 * (1.0 - lb);
        let dark = (1.0 - wf) * lb;
        g[0] = l_pow_m1 * dark * self.vw_over_vb;
        g[1] = l_pow - l_pow_m1 * dark;
        g[2] = -g_w * cov_s;
        g[3] = value * (dark * self.ln_ratio * inv_g * inv_l - ln_l * inv_g * inv_g);
        let (ga, gb) = (g_w * cov_a, g_w * cov_b);
        for i in 0..4 {
            g[4 + 2 * i] = ga * w[i];
            g[5 + 2 * i] = gb * w[i];
        }
        (value, Covered::Edge)
    }
}

/// The weighted normal equations of one pass (full JᵀWJ: a fixed 12 × 12 the compiler
/// vectorises, where the triangle's rows of unequal length would not be) and the robust cost.
#[derive(Clone, Copy)]
struct Normal {
    jtj: [[f32; NP]; NP],
    jtr: [f32; NP],
    cost: f64,
}

crate::cpu::multiversion! {
    /// One pass over every `stride`-th sample at the model `m`: the robust cost (Huber at
    /// `huber` grey levels) and the weighted normal equations. `residuals`, when given,
    /// receives each sample's |residual|.
    fn pass(
        samples: &[Sample],
        stride: usize,
        grid: &Grid,
        m: &Fast,
        huber: f32,
        residuals: Option<&mut [f32]>,
    ) -> Normal {
        let mut out = Normal {
            jtj: [[0.0; NP]; NP],
            jtr: [0.0; NP],
            cost: 0.0,
        };
        let mut g = [0f32; NP];
        let mut residuals = residuals;
        for (i, s) in samples.iter().step_by(stride.max(1)).enumerate() {
            let (value, covered) = m.predict(grid, s, &mut g);
            let r = s.value - value;
            let a = r.abs();
            if let Some(res) = residuals.as_deref_mut() {
                if let Some(o) = res.get_mut(i) {
                    *o = a;
                }
            }
            let wt = if a <= huber {
                out.cost += (0.5 * r * r) as f64;
                1.0
            } else {
                out.cost += (huber * (a - 0.5 * huber)) as f64;
                huber / a
            };
            match covered {
                Covered::Flat { black } => {
                    let j = if black { 0 } else { 1 };
                    out.jtj[j][j] += wt;
                    out.jtr[j] += wt * r;
                }
                Covered::Edge => {
                    for (row, (jr, &gi)) in out.jtj.iter_mut().zip(out.jtr.iter_mut().zip(&g)) {
                        let wg = wt * gi;
                        *jr += wg * r;
                        for (o, &gj) in row.iter_mut().zip(&g) {
                            *o += wg * gj;
                        }
                    }
                }
            }
        }
        out
    }
}

/// The f64 scalar reference of [`Fast`] (tests): per-axis quantities of the model at one coordinate: the fraction of the blur kernel in each
/// cell column (row) and its derivatives by σ and by the coordinate, for the cells `lo..hi`
/// (the others hold nothing of it).
#[cfg(test)]
struct Axis {
    lo: usize,
    hi: usize,
    f: [f64; MAX_GRID],
    f_sigma: [f64; MAX_GRID],
    f_pos: [f64; MAX_GRID],
}

#[cfg(test)]
impl Axis {
    /// `t` the coordinate in the true grid (cells), `s` the blur (cells), `sigma` (px).
    fn at(t: f64, k: usize, s: f64, sigma: f64) -> Axis {
        // Beyond 4 s of a grid line Φ is within 3·10⁻⁵ of 0 or 1: only the cells within 4 s of
        // `t` hold any of the kernel.
        let reach = 4.0 * s;
        let lo = ((t - reach).floor().max(0.0) as usize).min(k);
        let hi = ((t + reach).ceil().max(0.0) as usize).min(k);
        let mut a = Axis {
            lo,
            hi,
            f: [0.0; MAX_GRID],
            f_sigma: [0.0; MAX_GRID],
            f_pos: [0.0; MAX_GRID],
        };
        // The fraction in cell j is Φ(z_j) − Φ(z_{j+1}), z_j = (t − j)/s: ∂z/∂σ = −z/σ,
        // ∂z/∂t = 1/s.
        let mut prev = (0.0, 0.0, 0.0);
        for j in lo..=hi {
            let z = (t - j as f64) / s;
            let (cdf, pdf) = phi(z);
            let cur = (cdf, -pdf * z / sigma, pdf / s);
            if j > lo {
                let c = j - 1;
                a.f[c] = prev.0 - cur.0;
                a.f_sigma[c] = prev.1 - cur.1;
                a.f_pos[c] = prev.2 - cur.2;
            }
            prev = cur;
        }
        a
    }
}

/// The model at one parameter vector in f64, with what every pixel shares worked out once:
/// the scalar reference of [`Fast`] (tests).
#[cfg(test)]
struct Model {
    p: Params,
    /// 1 for a black cell, 0 for a white one (row-major, k × k): multiplied, not branched on,
    /// since the cells' colours are what a branch predictor cannot guess.
    black: [f64; MAX_GRID * MAX_GRID],
    k: usize,
    /// Blur in cells along x and y.
    s: [f64; 2],
    /// ℓ_b = (v_b/v_w)^γ, ln(v_b/v_w), 1/γ.
    lb: f64,
    ln_ratio: f64,
    inv_g: f64,
}

#[cfg(test)]
impl Model {
    fn new(p: &Params, black: &[bool], k: usize, cell: [f64; 2]) -> Self {
        let ln_ratio = (p[0] / p[1]).ln();
        let mut b = [0.0; MAX_GRID * MAX_GRID];
        for (o, &v) in b.iter_mut().zip(&black[..k * k]) {
            *o = if v { 1.0 } else { 0.0 };
        }
        Model {
            p: *p,
            black: b,
            k,
            s: [p[2] / cell[0], p[2] / cell[1]],
            lb: (p[3] * ln_ratio).exp(),
            ln_ratio,
            inv_g: 1.0 / p[3],
        }
    }

    /// The model's value at one sample and, when `grad` is given, its derivatives by the
    /// parameters.
    #[inline]
    fn predict(&self, s: &Sample, grad: Option<&mut [f64; NP]>) -> f64 {
        let (p, black, k) = (&self.p, &self.black, self.k);
        let (vb, vw, sigma, gamma) = (p[0], p[1], p[2], p[3]);
        // The true grid's corners are the given ones moved by e_i (cell units); a point of the
        // given grid is at (u, v) − Σ w_i·e_i in the true one (bilinear weights w_i of
        // (u, v)/k; first order in e, whose neglected term is e²/k, under 0.02 cell).
        let (x, y) = (s.u as f64 / k as f64, s.v as f64 / k as f64);
        let w = [(1.0 - x) * (1.0 - y), x * (1.0 - y), x * y, (1.0 - x) * y];
        let (mut a, mut b) = (s.u as f64, s.v as f64);
        for i in 0..4 {
            a -= w[i] * p[4 + 2 * i];
            b -= w[i] * p[5 + 2 * i];
        }
        let ax = Axis::at(a, k, self.s[0], sigma);
        let ay = Axis::at(b, k, self.s[1], sigma);
        // Black coverage B = Σ_rows fy·(Σ_cols black·fx) and its derivatives.
        let (mut cov, mut cov_s, mut cov_a, mut cov_b) = (0.0, 0.0, 0.0, 0.0);
        for r in ay.lo..ay.hi {
            let row = &black[r * k..r * k + k];
            let (mut sum, mut sum_s, mut sum_a) = (0.0, 0.0, 0.0);
            let cols = ax.lo..ax.hi;
            for (((&b, &f), &fs), &fp) in row[cols.clone()]
                .iter()
                .zip(&ax.f[cols.clone()])
                .zip(&ax.f_sigma[cols.clone()])
                .zip(&ax.f_pos[cols])
            {
                sum += b * f;
                sum_s += b * fs;
                sum_a += b * fp;
            }
            cov += ay.f[r] * sum;
            cov_s += ay.f_sigma[r] * sum + ay.f[r] * sum_s;
            cov_a += ay.f[r] * sum_a;
            cov_b += ay.f_pos[r] * sum;
        }
        let wf = (1.0 - cov).clamp(0.0, 1.0);
        let (lb, inv_g) = (self.lb, self.inv_g);
        let l = (lb + (1.0 - lb) * wf).max(1e-12);
        let ln_l = l.ln();
        let l_pow = (ln_l * inv_g).exp();
        let value = vw * l_pow;
        if let Some(g) = grad {
            let l_pow_m1 = l_pow / l;
            // ∂v/∂W, and W = 1 − B.
            let g_w = vw * inv_g * l_pow_m1 * (1.0 - lb);
            g[0] = vw * l_pow_m1 * (1.0 - wf) * lb / vb;
            g[1] = l_pow - l_pow_m1 * (1.0 - wf) * lb;
            g[2] = -g_w * cov_s;
            let dl_dg = (1.0 - wf) * lb * self.ln_ratio;
            g[3] = value * (dl_dg / (gamma * l) - ln_l * inv_g * inv_g);
            // ∂a/∂e_ix = −w_i, so ∂v/∂e_ix = −g_w·∂B/∂a·(−w_i).
            for i in 0..4 {
                g[4 + 2 * i] = g_w * cov_a * w[i];
                g[5 + 2 * i] = g_w * cov_b * w[i];
            }
        }
        value
    }
}

/// Fit the blurred-grid model to a dark-bordered marker (`black`: its `k × k` cells, true =
/// black, border included; `corners` refined, in the order of `black`'s rows and columns:
/// corner 0 at cell (0, 0), corner 1 along the first row). `None` when the marker and its
/// quiet-zone ring are not wholly inside the image, it has too many pixels (cells of 4 px and
/// up: the edge ruler's case) or too few, or the fit does not converge to a plausible picture
/// (γ in [0.6, 4], σ in [0.15, 3] px, white ≥ 20 grey levels above black, no corner moved more
/// than [`MAX_MOVE_CELLS`], residuals under a sixth of the contrast).
pub fn fit_grid(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    black: &[bool],
    k: usize,
) -> Option<GridFit> {
    if !(3..=MAX_GRID).contains(&k) || black.len() < k * k {
        return None;
    }
    let kf = k as f64;
    let h = grid_to_image(corners, kf)?;
    let hi = h.try_inverse()?;
    let dist =
        |a: [f32; 2], b: [f32; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() as f64;
    let cell = [
        (dist(corners[0], corners[1]) + dist(corners[3], corners[2])) / (2.0 * kf),
        (dist(corners[0], corners[3]) + dist(corners[1], corners[2])) / (2.0 * kf),
    ];
    if !(cell[0] > 1.0 && cell[1] > 1.0) {
        return None;
    }
    // The ring's outer corners, all inside the image.
    let m = MARGIN_CELLS as f64;
    let (w, ht) = (img.width() as f64, img.height() as f64);
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (gu, gv) in [(-m, -m), (kf + m, -m), (kf + m, kf + m), (-m, kf + m)] {
        let p = h * Vector3::new(gu, gv, 1.0);
        if p.z.abs() < 1e-9 {
            return None;
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !(x0 >= 0.0 && y0 >= 0.0 && x1 <= w - 1.0 && y1 <= ht - 1.0) {
        return None;
    }
    let (xa, xb, ya, yb) = (
        x0.ceil() as usize,
        x1.floor() as usize,
        y0.ceil() as usize,
        y1.floor() as usize,
    );
    if (xb + 1 - xa) * (yb + 1 - ya) > 4 * MAX_SAMPLES {
        return None;
    }
    let mut samples = [Sample::default(); MAX_SAMPLES];
    let mut n = 0;
    let (lo, hi_lim) = (-m, kf + m);
    for y in ya..=yb {
        let row = img.row(y);
        // Every other pixel, in a checkerboard: half the time, and the corners' standard
        // error grows by √2 only (0.01–0.02 px on the distance table's 15–20 px markers,
        // against their 0.3–0.9 px bias before the fit).
        let first = xa + (xa + y) % 2;
        for (x, &value) in row.iter().enumerate().take(xb + 1).skip(first).step_by(2) {
            let g = hi * Vector3::new(x as f64, y as f64, 1.0);
            let (u, v) = (g.x / g.z, g.y / g.z);
            if u > lo && u < hi_lim && v > lo && v < hi_lim {
                if n == MAX_SAMPLES {
                    return None;
                }
                samples[n] = Sample::new(u as f32, v as f32, value as f32, k);
                n += 1;
            }
        }
    }
    let samples = &samples[..n];
    if n < 3 * k * k {
        return None;
    }
    let (p, corner_se, rms) = fit_samples(samples, black, k, cell)?;
    let q = [(0.0, 0.0), (kf, 0.0), (kf, kf), (0.0, kf)];
    let mut out = [[0f32; 2]; 4];
    let centre = corners
        .iter()
        .fold([0f32; 2], |c, p| [c[0] + 0.25 * p[0], c[1] + 0.25 * p[1]]);
    let mut outward = 0.0;
    for i in 0..4 {
        let g = h * Vector3::new(q[i].0 + p[4 + 2 * i], q[i].1 + p[5 + 2 * i], 1.0);
        out[i] = [(g.x / g.z) as f32, (g.y / g.z) as f32];
        let (rx, ry) = (corners[i][0] - centre[0], corners[i][1] - centre[1]);
        let r = (rx * rx + ry * ry).sqrt().max(1e-6);
        outward += (((out[i][0] - corners[i][0]) * rx + (out[i][1] - corners[i][1]) * ry) / r)
            as f64
            / 4.0;
    }
    Some(GridFit {
        corners: out,
        outward,
        corner_se: corner_se * cell[0].max(cell[1]),
        sigma: p[2],
        gamma: p[3],
        black: p[0],
        white: p[1],
        samples: n,
        rms,
    })
}

/// The normal equations in f64 for the solve (JᵀWJ, JᵀWr).
fn normal64(n: &Normal) -> (SMatrix<f64, NP, NP>, SVector<f64, NP>) {
    (
        SMatrix::<f64, NP, NP>::from_fn(|i, j| n.jtj[i][j] as f64),
        SVector::<f64, NP>::from_fn(|i, _| n.jtr[i] as f64),
    )
}

/// Samples (at least) that the first, coarse descent reads: enough for the twelve parameters
/// to come within a step of the full optimum; see [`fit_samples`].
const COARSE_SAMPLES: usize = 60;
/// The fine descent's first step from the coarse optimum is taken without evaluating it when
/// it moves no corner by more than this (cells): that step only corrects the coarse subset's
/// noise, well within the model's linear reach (its second-order error is ~δ²/(σ/cell), under
/// 0.01 cell); see [`descend`].
const FINE_FREE_CELLS: f64 = 0.05;
/// Most samples the coarse descent skips between two it reads.
const MAX_STRIDE: usize = 4;
/// The coarse descent ends at steps moving no corner by more than this (cells): its optimum
/// differs from the full one by the noise of its subset anyway (a few hundredths of a cell),
/// which the fine descent corrects.
const COARSE_CELLS: f64 = 3e-2;
/// The largest step (blur σ in px, γ) taken without evaluating it, with a corner move under the
/// convergence threshold (see [`descend`]).
const FREE_STEP: f64 = 0.05;

/// Where a descent is: parameters, the normal equations and robust cost there, the damping.
struct State {
    p: Params,
    normal: Normal,
    lambda: f64,
}

/// Gauss–Newton with Levenberg damping on every `stride`-th sample from `st`, until a step
/// moves no corner by more than `tol` cells. A step moving no corner by more than `free_tol`,
/// undamped (λ ≤ 10⁻²) and moving σ and γ little, is taken without a pass to evaluate it and
/// ends the descent: it is within the model's linear reach, where it does not raise the cost
/// (the pass would only have confirmed it, at the cost of a pass over all samples). Each pass evaluates the cost and the normal equations at a trial step together:
/// accepted, they are the next step's; rejected, the damping grows and the last accepted ones
/// are solved again. False if it did not converge.
#[allow(clippy::too_many_arguments)]
fn descend(
    samples: &[Sample],
    stride: usize,
    grid: &Grid,
    cell: [f64; 2],
    huber: f32,
    st: &mut State,
    tol: f64,
    free_tol: f64,
) -> bool {
    for _ in 0..MAX_ITERATIONS {
        let (mut a, b) = normal64(&st.normal);
        for i in 0..NP {
            a[(i, i)] = a[(i, i)] * (1.0 + st.lambda) + 1e-9;
        }
        let Some(step) = a.cholesky().map(|c| c.solve(&b)) else {
            st.lambda *= 10.0;
            if st.lambda > 1e4 {
                return false;
            }
            continue;
        };
        let mut q = st.p;
        for i in 0..NP {
            q[i] += step[i];
        }
        q[0] = q[0].max(0.5);
        q[1] = q[1].max(q[0] + 1.0);
        q[2] = q[2].clamp(0.1, 4.0);
        q[3] = q[3].clamp(0.4, 5.0);
        let moved = (4..NP).map(|i| step[i].abs()).fold(0.0, f64::max);
        if !moved.is_finite() {
            return false;
        }
        if moved < free_tol
            && st.lambda <= 1e-2
            && (q[2] - st.p[2]).abs() < FREE_STEP
            && (q[3] - st.p[3]).abs() < FREE_STEP
        {
            st.p = q;
            return true;
        }
        let n = pass(samples, stride, grid, &Fast::new(&q, cell), huber, None);
        if n.cost <= st.normal.cost {
            st.p = q;
            st.normal = n;
            st.lambda = (st.lambda * 0.3).max(1e-7);
            if moved < tol {
                return true;
            }
        } else {
            st.lambda *= 10.0;
            if st.lambda > 1e4 {
                // No step downhill: at the minimum, as far as the damping can tell.
                return true;
            }
        }
    }
    false
}

/// Fit the model to the samples: a Huber threshold from the residuals at the start, a coarse
/// descent on every few samples (about [`COARSE_SAMPLES`]), then a fine one on all from
/// there, which takes one or two steps. Returns the parameters, the largest standard error of
/// a corner move (cells) and the RMS residual, if the fit converged to a plausible picture.
///
/// Why two descents: the first steps from the start only need to point the right way, and
/// a quarter of the samples tell them as well as all; only the last steps need every sample.
fn fit_samples(
    samples: &[Sample],
    black: &[bool],
    k: usize,
    cell: [f64; 2],
) -> Option<(Params, f64, f64)> {
    // Start: black and white from the samples below and above the middles of the darkest and
    // lightest halves, a pixel of blur, γ 2 (between linear and sRGB), the given corners.
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut sum, n) = (0.0, samples.len() as f64);
    for s in samples {
        lo = lo.min(s.value as f64);
        hi = hi.max(s.value as f64);
        sum += s.value as f64;
    }
    let mean = sum / n;
    let (mut sl, mut nl, mut sh, mut nh) = (0.0, 0.0, 0.0, 0.0);
    for s in samples {
        let v = s.value as f64;
        if v < 0.5 * (lo + mean) {
            sl += v;
            nl += 1.0;
        } else if v > 0.5 * (hi + mean) {
            sh += v;
            nh += 1.0;
        }
    }
    if nl < 1.0 || nh < 1.0 {
        return None;
    }
    let mut p: Params = [0.0; NP];
    p[0] = (sl / nl).max(1.0);
    p[1] = sh / nh;
    p[2] = 1.0;
    p[3] = 2.0;
    if p[1] - p[0] < 20.0 {
        return None;
    }
    let grid = Grid::new(black, k);
    let stride = (samples.len() / COARSE_SAMPLES).clamp(1, MAX_STRIDE);
    let m = samples.len().div_ceil(stride);
    // The first pass without weights; its residuals set the Huber threshold (2 × 1.4826 ×
    // their median, at least 2 grey levels), and its cost is counted with it.
    let mut res = [0f32; MAX_SAMPLES];
    let res = &mut res[..m.min(MAX_SAMPLES)];
    let first = pass(
        samples,
        stride,
        &grid,
        &Fast::new(&p, cell),
        f32::INFINITY,
        Some(&mut *res),
    );
    if res.is_empty() {
        return None;
    }
    let huber = {
        let mid = res.len() / 2;
        let (_, med, _) = res.select_nth_unstable_by(mid, f32::total_cmp);
        2.0 * (1.4826 * *med).max(1.0)
    };
    let cost = res
        .iter()
        .map(|&r| {
            if r <= huber {
                0.5 * r as f64 * r as f64
            } else {
                (huber * (r - 0.5 * huber)) as f64
            }
        })
        .sum();
    let mut st = State {
        p,
        normal: Normal { cost, ..first },
        lambda: 1e-3,
    };
    if stride > 1 {
        let ok = descend(
            samples,
            stride,
            &grid,
            cell,
            huber,
            &mut st,
            COARSE_CELLS,
            COARSE_CELLS,
        );
        if !ok {
            return None;
        }
        st.normal = pass(samples, 1, &grid, &Fast::new(&st.p, cell), huber, None);
        st.lambda = st.lambda.min(1e-3);
    }
    // After a coarse descent the first step is taken without evaluating it if under
    // FINE_FREE_CELLS; from the start (few samples, no coarse descent) only the last one.
    let free = if stride > 1 {
        FINE_FREE_CELLS
    } else {
        CONVERGED_CELLS
    };
    let ok = descend(
        samples,
        1,
        &grid,
        cell,
        huber,
        &mut st,
        CONVERGED_CELLS,
        free,
    );
    if !ok {
        return None;
    }
    let p = st.p;
    // Huber cost ≈ ½ r² per sample.
    let robust = 2.0 * st.normal.cost / (n - NP as f64).max(1.0);
    let cov = normal64(&st.normal).0.try_inverse()?;
    let corner_se = (4..NP)
        .map(|i| cov[(i, i)].max(0.0))
        .fold(0.0, f64::max)
        .sqrt()
        * robust.sqrt();
    let (vb, vw, sigma, gamma) = (p[0], p[1], p[2], p[3]);
    let moved = (4..NP).map(|i| p[i].abs()).fold(0.0, f64::max);
    let plausible = (0.6..=4.0).contains(&gamma)
        && (0.15..=3.0).contains(&sigma)
        && vw - vb >= 20.0
        && moved <= MAX_MOVE_CELLS
        && robust.sqrt() <= (vw - vb) / 6.0
        && corner_se.is_finite();
    plausible.then_some((p, corner_se, robust.sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phi_table_matches_known_values() {
        for (z, want) in [
            (0.0, 0.5),
            (1.0, 0.841_344_746),
            (-2.0, 0.022_750_132),
            (3.0, 0.998_650_102),
        ] {
            let (cdf, _) = phi(z);
            assert!((cdf - want).abs() < 3e-6, "Φ({z}) = {cdf}, want {want}");
        }
        for (z, want) in [
            (0.0, 0.398_942_280),
            (1.0, 0.241_970_725),
            (-2.5, 0.017_528_300),
            (4.0, 0.000_133_830),
        ] {
            let (_, pdf) = phi(z);
            assert!((pdf - want).abs() < 3e-6, "φ({z}) = {pdf}, want {want}");
        }
    }

    /// The analytic derivatives agree with central differences.
    #[test]
    fn derivatives_match_differences() {
        let (black, k) = black_cells(0b1011_0010_1100_0101, 4, 1).unwrap();
        let p = [
            30.0, 220.0, 0.9, 2.1, 0.1, -0.05, 0.2, 0.1, -0.1, 0.15, 0.05, 0.0,
        ];
        let cell = [3.2, 3.5];
        for (u, v) in [(-0.4, 2.3), (0.2, 0.7), (3.1, 5.9), (2.5, 2.5), (6.3, 1.1)] {
            let s = Sample::new(u, v, 0.0, k);
            let mut g = [0.0; NP];
            Model::new(&p, &black, k, cell).predict(&s, Some(&mut g));
            for i in 0..NP {
                let h = 1e-5 * p[i].abs().max(1.0);
                let (mut a, mut b) = (p, p);
                a[i] += h;
                b[i] -= h;
                let (ma, mb) = (
                    Model::new(&a, &black, k, cell),
                    Model::new(&b, &black, k, cell),
                );
                let num = (ma.predict(&s, None) - mb.predict(&s, None)) / (2.0 * h);
                // The table's linear pieces have slopes within ~h·max φ'/2 ≈ 3e-4 of φ, and
                // several of them add up (a wrong factor or sign is off by far more).
                assert!(
                    (num - g[i]).abs() <= 5e-3 * num.abs() + 0.05,
                    "param {i} at ({u}, {v}): {num} vs {}",
                    g[i]
                );
            }
        }
    }

    /// The f32 model of the fit's passes ([`Fast`]) agrees with the f64 reference ([`Model`])
    /// in value and derivatives, on the pixels whose kernel sees both colours and on the flat
    /// ones it short-cuts (where the reference's own truncation of the kernel at 4 s is what
    /// differs: up to a few tenths of a grey level on the steep dark side of a high gamma).
    #[test]
    fn fast_model_matches_the_reference() {
        let mut rng = crate::rng::SplitMix64::new(11);
        let mut uni = |a: f64, b: f64| rng.range(a, b);
        let (mut flat, mut edge) = (0, 0);
        for (code, n) in [(0b1011_0010_1100_0101u64, 4), (0x1_2345_6789_u64, 6)] {
            let (black, k) = black_cells(code, n, 1).unwrap();
            let grid = Grid::new(&black[..k * k], k);
            for _ in 0..20 {
                let mut p: Params = [0.0; NP];
                p[0] = uni(20.0, 40.0);
                p[1] = uni(180.0, 240.0);
                p[2] = uni(0.4, 1.5);
                p[3] = uni(1.0, 2.6);
                for e in &mut p[4..] {
                    *e = uni(-0.3, 0.3);
                }
                let cell = [uni(2.5, 4.0), uni(2.5, 4.0)];
                let (reference, fast) = (Model::new(&p, &black, k, cell), Fast::new(&p, cell));
                let mut pts = Vec::new();
                for _ in 0..200 {
                    let (u, v) = (uni(-0.75, k as f64 + 0.75), uni(-0.75, k as f64 + 0.75));
                    let s = Sample::new(u as f32, v as f32, 0.0, k);
                    let mut gr = [0.0; NP];
                    let vr = reference.predict(&s, Some(&mut gr));
                    let mut gf = [0f32; NP];
                    let (vf, covered) = fast.predict(&grid, &s, &mut gf);
                    match covered {
                        Covered::Flat { black } => {
                            flat += 1;
                            gf = [0.0; NP];
                            gf[if black { 0 } else { 1 }] = 1.0;
                            let tol = if black { 0.5 } else { 1e-3 };
                            assert!(
                                (vf as f64 - vr).abs() < tol,
                                "flat ({u}, {v}): {vf} vs {vr}"
                            );
                        }
                        Covered::Edge => {
                            edge += 1;
                            assert!((vf as f64 - vr).abs() < 0.01, "({u}, {v}): {vf} vs {vr}");
                        }
                    }
                    pts.push((gr, gf, matches!(covered, Covered::Flat { .. })));
                }
                // Per parameter, within 10⁻³ of its own value and of its largest size here; on
                // flat pixels, whose derivatives the reference has only from the 3·10⁻⁵ tails
                // of its kernel truncated at 4 s (magnified on the dark side by the gamma),
                // within 2 % of that size.
                for i in 0..NP {
                    let scale = pts.iter().map(|(gr, ..)| gr[i].abs()).fold(0.0, f64::max);
                    for (gr, gf, flat) in &pts {
                        let d = (gf[i] as f64 - gr[i]).abs();
                        let tol = if *flat { 2e-2 } else { 1e-3 };
                        assert!(
                            d <= tol * (gr[i].abs() + scale),
                            "param {i}: {} vs {} (scale {scale})",
                            gf[i],
                            gr[i]
                        );
                    }
                }
            }
        }
        assert!(flat > 100 && edge > 1000, "flat {flat}, edge {edge}");
    }

    /// Samples drawn from the model itself (a 21 px marker, γ 2.2, σ 1 px, its corners moved
    /// by up to 0.2 cell from the given ones) give back its parameters.
    #[test]
    fn recovers_the_model_it_is_drawn_from() {
        let (black, k) = black_cells(0b1011_0010_1100_0101, 4, 1).unwrap();
        let c = 3.5;
        let cell = [c, c];
        let truth = [
            25.0, 225.0, 1.0, 2.2, 0.1, 0.12, -0.15, 0.1, -0.12, -0.2, 0.14, -0.1,
        ];
        let mut samples = Vec::new();
        let mut rng = crate::rng::SplitMix64::new(3);
        let side = k as f64 * c;
        let m = MARGIN_CELLS as f64 * c;
        let mut y = -m + 0.3;
        while y < side + m {
            let mut x = -m + 0.1;
            while x < side + m {
                let mut s = Sample::new((x / c) as f32, (y / c) as f32, 0.0, k);
                s.value = (Model::new(&truth, &black, k, cell).predict(&s, None)
                    + rng.normal() * 2.0) as f32;
                samples.push(s);
                x += 1.0;
            }
            y += 1.0;
        }
        let (p, se, _) = fit_samples(&samples, &black, k, cell).expect("fit");
        for i in 4..NP {
            assert!(
                (p[i] - truth[i]).abs() < 0.03,
                "corner move {i}: {} vs {} ({p:?})",
                p[i],
                truth[i]
            );
        }
        assert!(se < 0.03, "{se}");
        assert!(
            (p[2] - 1.0).abs() < 0.1 && (p[3] - 2.2).abs() < 0.3,
            "{p:?}"
        );
    }
}
