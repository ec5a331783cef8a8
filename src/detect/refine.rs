//! Sub-pixel corners: a straight line is fitted to sub-pixel edge points along each side of the
//! marker, and each corner is the intersection of its two sides.
//!
//! Each edge point is where the intensity profile across the side crosses the level half way
//! between the dark and the light plateau. That is exact for a step blurred by any symmetric
//! kernel, but only in *light*: lens blur and the sensor's pixel area average light, and cameras
//! then store v = l^(1/γ) (γ ≈ 2.2 for sRGB-like curves). In stored values the blurred step is
//! lopsided and the half-way level sits on the dark side, so corners came out inside the marker
//! (0.65 σ for a blur of σ px at γ 2.2) and markers looked smaller, hence farther. So the
//! profiles are read in light: every pixel goes through a table 255·(v/255)^γ before the
//! bilinear interpolation. γ is a detector parameter (`edge_gamma`, default 1 = the stored
//! values are light, right for linear images and the older renders). Estimating γ per marker
//! from the shape of its edges was tried and dropped: once the crossing is made self-consistent
//! (see `crossing`) the remaining asymmetry is a few hundredths of a pixel, below the noise,
//! and neither its squared nor its signed form told γ 1 from γ 2.2 reliably.
//!
//! What is estimated instead is the bias itself, not γ: the marker is its own ruler
//! ([`edge_bias`], on by default, `edge_ruler`). Every black↔white transition of the marker moves
//! by the same amount towards its dark side, and the true cell grid is regular, so the interior
//! transitions measured against the grid of the refined corners tell how far the outer edges
//! are off (blur + gamma, and ink spread too); the sides are then moved back
//! ([`move_sides`]). With `edge_gamma` given, the edges are read in light and the ruler removes
//! what is left (measured: both together are unbiased at blur σ 0.5–1.5, tests/detect_gamma.rs).
//!
//! Points near the corners are skipped, because there the other side's edge bends the profile;
//! that is also why this beats a corner-window method like `cornerSubPix` on blurred images.
//! Two rounds are run (the second with the normals of the first lines and a narrower profile),
//! three when the first moved a corner by more than half a cell (a far-off start: the wide
//! round is repeated); a corner that would move implausibly far keeps its previous position.

use crate::image::ImageView;
use std::sync::OnceLock;

/// Largest number of edge points per side.
const MAX_POINTS: usize = 32;
/// Largest number of edge points per side in the first round, which only has to bring the
/// lines within a fraction of a pixel for the second. Measured: 12 instead of 32 gives the same
/// recall and corners on the rendered sets (RMS 0.118 px at 640x480, 0.150 → 0.151 px at
/// 1280x720) and on the tutorial photos, in 0.64 of the refinement time; but 8 let an occluding
/// finger pull a corner of the occluded tutorial photo 2 px off (too few points for the outlier
/// rejection), and on the hardest frame of the synthetic `run` test the position error was
/// 0.0995 m with 32, 0.1004 m with 12 and 0.098 m with 16: 16 keeps a margin.
const FIRST_ROUND_POINTS: usize = 16;
/// Largest half-width of a profile in samples.
const MAX_STEPS: usize = 12;
/// Samples kept per side: `points × (2·steps + 1)` is at most 16 × 25 in the first round and
/// 32 × 13 in the second (whose half-width is at most 1.5 px, 6 samples).
const MAX_TAPS: usize = 32 * 13;

/// Gammas of the light tables: 1.0, 1.1, …, 3.0.
const GAMMA_TABLES: usize = 21;

/// The light tables, built once (no heap: a static array).
fn light_tables() -> &'static [[f32; 256]; GAMMA_TABLES] {
    static TABLES: OnceLock<[[f32; 256]; GAMMA_TABLES]> = OnceLock::new();
    TABLES.get_or_init(|| {
        let mut t = [[0f32; 256]; GAMMA_TABLES];
        for (i, row) in t.iter_mut().enumerate() {
            let g = 1.0 + 0.1 * i as f64;
            for (v, out) in row.iter_mut().enumerate() {
                // Table 0 holds the stored values exactly (γ 1 reads the image as it is).
                *out = if i == 0 {
                    v as f32
                } else {
                    (255.0 * (v as f64 / 255.0).powf(g)) as f32
                };
            }
        }
        t
    })
}

/// The light table for `gamma`, or `None` for γ 1, whose table is the identity: the profiles
/// are then the stored values, read once (bit for bit what the table gives).
fn light_table(gamma: f32) -> Option<&'static [f32; 256]> {
    let i = table_index(gamma);
    (i > 0).then(|| &light_tables()[i])
}

fn table_index(g: f32) -> usize {
    if !g.is_finite() {
        return 0;
    }
    (((g - 1.0) / 0.1).round().max(0.0) as usize).min(GAMMA_TABLES - 1)
}

/// Refine `corners` (clockwise on screen, on the marker's outer edge to within about a pixel).
/// `cells` is the number of cells per side (data + border), which bounds how far to search
/// without reaching the data cells. `dark_inside` is false for inverted markers. `gamma` is the
/// gamma the image was stored with (1 = linear; clamped to 1..=3 and rounded to 0.1).
pub fn refine_corners(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    cells: usize,
    dark_inside: bool,
    gamma: f32,
) -> [[f32; 2]; 4] {
    refine_rounds(img, corners, cells, dark_inside, gamma, false)
}

/// [`refine_corners`]' first (wide) round only, about a third of its work: close enough to
/// read the cells of a candidate whose corners were half a cell off (the detector's second
/// reading, `DetectorParams::decode_refined_retry`), which the full refinement then finishes
/// if it decodes.
pub fn refine_corners_coarse(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    cells: usize,
    dark_inside: bool,
    gamma: f32,
) -> [[f32; 2]; 4] {
    refine_rounds(img, corners, cells, dark_inside, gamma, true)
}

fn refine_rounds(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    cells: usize,
    dark_inside: bool,
    gamma: f32,
    coarse: bool,
) -> [[f32; 2]; 4] {
    let lut = light_table(gamma);
    // The self-consistent crossing (see `crossing`) goes with reading in light: on linear
    // images it moved the worst frame of the synthetic `run` test from 0.098 m to 0.110 m
    // (tests/run_pipeline.rs bounds it at 0.10 m), so linear images keep the mid-level crossing.
    let self_consistent = table_index(gamma) > 0;
    let mut c = *corners;
    let mut sides: [Side; 4] = std::array::from_fn(|_| Side::default());
    // Rounds: wide, then narrow. A corner that moved further than half a cell in the wide round
    // started far off (see `move_limit`), so its lines were fitted to profiles laid along the
    // wrong sides: the wide round is run once more from where it ended.
    let mut rounds = [0usize, 1, 1];
    let mut n_rounds = if coarse { 1 } else { 2 };
    let mut k = 0;
    while k < n_rounds {
        let round = rounds[k];
        let side = (0..4)
            .map(|i| dist(c[i], c[(i + 1) % 4]))
            .fold(f32::INFINITY, f32::min);
        let cell = side / cells.max(1) as f32;
        let center = centroid(&c);
        for (i, s) in sides.iter_mut().enumerate() {
            s.gather(img, c[i], c[(i + 1) % 4], center, cell, dark_inside, round);
        }
        let lines: [Option<Line>; 4] = std::array::from_fn(|i| {
            sides[i].fit(&img, lut, dark_inside, self_consistent && round == 0)
        });
        let mut next = c;
        let mut far = false;
        for i in 0..4 {
            // Corner i is where side i-1 (ending at it) meets side i (starting at it).
            if let (Some(a), Some(b)) = (lines[(i + 3) % 4], lines[i]) {
                if let Some(p) = intersect(a, b) {
                    if dist(p, corners[i]) <= move_limit(cell, side, a, b) {
                        far |= dist(p, c[i]) > near_limit(cell);
                        next[i] = p;
                    }
                }
            }
        }
        c = next;
        if k == 0 && far && !coarse {
            rounds = [0, 0, 1];
            n_rounds = 3;
        }
        k += 1;
    }
    c
}

/// Half a cell, 1.5–4 px: how far a corner may always move (see [`move_limit`]).
fn near_limit(cell: f32) -> f32 {
    (0.5 * cell).clamp(1.5, 4.0)
}

/// How far (px) a corner may move from where the refinement started. Within half a cell (1.5–4
/// px) always: a line pulled by an occluder or the clutter next to the marker must not drag a
/// corner further. Further, up to an eighth of the shortest side, only where the two sides
/// cross at 30° or more (a well-conditioned intersection): the polygon of a strongly tilted,
/// blurred marker found on a coarse pyramid level can put a corner 10+ px from the true one
/// (a 159 px marker at 4K: 12.8 px), which the half-cell limit kept 4.6 px off although both
/// side lines were right (`scripts/large_frames.py`).
fn move_limit(cell: f32, side: f32, a: Line, b: Line) -> f32 {
    let near = near_limit(cell);
    let sin = (a.1[0] * b.1[1] - a.1[1] * b.1[0]).abs();
    if sin >= 0.5 {
        near.max(0.125 * side)
    } else {
        near
    }
}

/// Largest grid (cells per side, border included) the edge ruler reads.
const RULER_GRID: usize = crate::detect::decode::MAX_GRID;
/// Largest number of transitions the ruler measures: every cell boundary (and the outer edges)
/// of every row and column.
const RULER_MAX: usize = 2 * RULER_GRID * (RULER_GRID + 1);
/// The ruler reads markers whose cells are at least this many pixels (smaller ones take the
/// image's estimate; see [`edge_bias`]).
pub const RULER_MIN_CELL_PX: f32 = 4.0;
/// Smallest edge offset (px) the ruler undoes (see the end of [`edge_bias`]).
const RULER_MIN_OFFSET: f32 = 0.15;

/// The marker as its own ruler: how far (px) the outer edges located by `refine_corners` sit
/// towards their dark side, measured from the transitions between the cells of the marker.
///
/// Why: blur in light followed by gamma encoding (or ink spread) moves every black↔white edge
/// located by a half-way crossing by about the same distance towards its dark side, whatever
/// the gamma; the corners from `refine_corners` are then inside the marker (outside for
/// inverted markers). The true cell grid is regular, so the interior edges tell by how much.
/// Every transition (the outer edges at the middle rows, and each boundary between cells of
/// different colour, along rows and columns) is located here by one start-independent rule
/// ([`fixed_crossing`]), which puts it b towards its dark side. Relative to the grid of the
/// refined corners (whose outer edges are e towards their dark side, shrinking or growing the
/// grid), a transition at grid line j of k is then found t = b − e·g towards its dark side, with
/// g = π·s·(1 − 2j/k) (s = +1 when the dark cell is on the side of increasing j, π = +1 for a
/// dark border, −1 for an inverted marker): g = 1 on the outer edges, −(1 − 2/k) on the inner
/// edge of the border. Two unknowns, a robust linear fit (one round of rejection); e is what
/// the refined sides must move back. Fitting b separately is what makes this exact: how far
/// the refinement's own rounds converge (blur wider than its profiles) does not matter.
///
/// Returns `(e, weight)`, the weight being Σ(g − ḡ)² (the fit's information on e), or `None`
/// when the cells are too small (< [`RULER_MIN_CELL_PX`]: no plateau, the interior edges move
/// differently from the outer ones), the cells cannot be told apart, or the fit is weak.
pub fn edge_bias(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    cells: usize,
    dark_inside: bool,
    gamma: f32,
) -> Option<(f32, f32)> {
    let k = cells;
    if !(3..=RULER_GRID).contains(&k) {
        return None;
    }
    let side = (0..4)
        .map(|i| dist(corners[i], corners[(i + 1) % 4]))
        .fold(f32::INFINITY, f32::min);
    let cell = side / k as f32;
    if !cell.is_finite() || cell < RULER_MIN_CELL_PX {
        return None;
    }
    let h = crate::detect::decode::SquareToQuad::new(corners)?;
    let (w, ht) = (img.width(), img.height());
    if !h.corners_inside(w, ht) {
        return None;
    }
    let lut = light_table(gamma);
    let kf = k as f32;
    // Cell colours from a 3×3 sample of each cell's middle half (stored values).
    let mut val = [0f32; RULER_GRID * RULER_GRID];
    for r in 0..k {
        for c in 0..k {
            let mut s = 0.0;
            for dy in [-0.25f32, 0.0, 0.25] {
                for dx in [-0.25f32, 0.0, 0.25] {
                    let [x, y] = h.map((c as f32 + 0.5 + dx) / kf, (r as f32 + 0.5 + dy) / kf);
                    s += Tap::at(&img, x, y).value();
                }
            }
            val[r * k + c] = s / 9.0;
        }
    }
    let vals = &val[..k * k];
    let (mn, mx) = vals
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if mx - mn < 16.0 {
        return None;
    }
    // Two-means threshold; cells within a quarter of the contrast of it are doubtful.
    let mut thr = 0.5 * (mn + mx);
    let (mut lo, mut hi) = (mn, mx);
    for _ in 0..3 {
        let (mut sl, mut nl, mut sh, mut nh) = (0f32, 0f32, 0f32, 0f32);
        for &v in vals {
            if v > thr {
                sh += v;
                nh += 1.0;
            } else {
                sl += v;
                nl += 1.0;
            }
        }
        if nl == 0.0 || nh == 0.0 {
            return None;
        }
        (lo, hi) = (sl / nl, sh / nh);
        thr = 0.5 * (lo + hi);
    }
    let margin = 0.25 * (hi - lo);
    let border_light = !dark_inside;
    // Colour of each cell, Some(true) = light; outside the grid is the quiet zone, whose colour
    // is not the border's.
    let light = |r: isize, c: isize| -> Option<bool> {
        if r < 0 || c < 0 || r >= k as isize || c >= k as isize {
            return Some(!border_light);
        }
        let v = vals[r as usize * k + c as usize];
        if (v - thr).abs() < margin {
            None
        } else {
            Some(v > thr)
        }
    };
    let pi = if dark_inside { 1.0 } else { -1.0 };
    let mut obs = [(0f32, 0f32); RULER_MAX];
    let mut n = 0usize;
    let mut prof = [0f32; RULER_PROF];
    let search = (0.5 * cell).min(RULER_SEARCH);
    for dir in 0..2 {
        for row in 0..k {
            for j in 0..=k {
                // The outer edges only at the middle rows (a cell from the corners, where the
                // other side's edge bends the profile).
                let outer = j == 0 || j == k;
                if outer && (row == 0 || row + 1 == k) {
                    continue;
                }
                let (ri, ji) = (row as isize, j as isize);
                let (ca, cb) = if dir == 0 {
                    (light(ri, ji - 1), light(ri, ji))
                } else {
                    (light(ji - 1, ri), light(ji, ri))
                };
                let (Some(la), Some(lb)) = (ca, cb) else {
                    continue;
                };
                if la == lb {
                    continue;
                }
                // The grid point and the direction of increasing j there.
                let t = (row as f32 + 0.5) / kf;
                let (u0, u1) = (j as f32 / kf, (j as f32 + 0.5) / kf);
                let (p, q) = if dir == 0 {
                    (h.map(u0, t), h.map(u1, t))
                } else {
                    (h.map(t, u0), h.map(t, u1))
                };
                let l = dist(p, q);
                if l.is_nan() || l <= 1e-3 {
                    continue;
                }
                // s = +1 when the dark cell is on the side of increasing j; the profile runs
                // from the dark cell to the light one.
                let s = if la { 1.0 } else { -1.0 };
                let d = [-s * (q[0] - p[0]) / l, -s * (q[1] - p[1]) / l];
                let Some(x) = fixed_crossing(&img, lut, p, d, search, &mut prof) else {
                    continue;
                };
                let g = pi * s * (1.0 - 2.0 * j as f32 / kf);
                if n < RULER_MAX {
                    // Displacement towards the dark side: against the profile's direction.
                    obs[n] = (g, -x);
                    n += 1;
                }
            }
        }
    }
    let obs = &obs[..n];
    let (mut b, mut e, mut wt) = fit_ruler(obs, None)?;
    // One round of rejection: a transition more than 3 robust deviations (at least 0.15 px) off.
    let mut dev = [0f32; RULER_MAX];
    for (o, r) in obs.iter().zip(dev.iter_mut()) {
        *r = (o.1 - (b - e * o.0)).abs();
    }
    let dev = &mut dev[..n];
    dev.sort_unstable_by(f32::total_cmp);
    let cut = (3.0 * 1.4826 * dev[n / 2]).max(0.15);
    if let Some(f) = fit_ruler(obs, Some((b, e, cut))) {
        (b, e, wt) = f;
    }
    // Only an offset the fit resolves, and one larger than the ruler's own error, is undone:
    // |e| above twice its standard error and above RULER_MIN_OFFSET (on the sharp, resampled
    // OpenCV reference markers of tests/detect_reference.rs the ruler read about 0.1 px where
    // the refined corners were within 0.15 px of the truth, and undoing it failed that test).
    let (mut ss, mut m) = (0f32, 0f32);
    for o in obs {
        let r = o.1 - (b - e * o.0);
        if r.abs() <= cut {
            ss += r * r;
            m += 1.0;
        }
    }
    let se = (ss / (m - 2.0).max(1.0)).sqrt() / wt.max(1e-6).sqrt();
    if e.abs() < (2.0 * se).max(RULER_MIN_OFFSET) {
        e = 0.0;
    }
    let lim = (0.25 * cell).min(2.0);
    e.is_finite().then(|| (e.clamp(-lim, lim), wt))
}

/// Least squares t = b − e·g over `obs` = (g, t) (only those within `keep.2` of the line
/// `keep` gives, when given): `(b, e, Σ(g − ḡ)²)`, or `None` with fewer than 6 observations
/// or too little spread in g to tell e from b.
fn fit_ruler(obs: &[(f32, f32)], keep: Option<(f32, f32, f32)>) -> Option<(f32, f32, f32)> {
    let (mut n, mut sg, mut st, mut sgg, mut sgt) = (0f64, 0f64, 0f64, 0f64, 0f64);
    for &(g, t) in obs {
        if let Some((b, e, cut)) = keep {
            if (t - (b - e * g)).abs() > cut {
                continue;
            }
        }
        let (g, t) = (g as f64, t as f64);
        n += 1.0;
        sg += g;
        st += t;
        sgg += g * g;
        sgt += g * t;
    }
    if n < 6.0 {
        return None;
    }
    let var = sgg - sg * sg / n;
    if var < 1.0 {
        return None;
    }
    // t = b + c·g with c = −e.
    let c = (sgt - sg * st / n) / var;
    let b = (st - c * sg) / n;
    (b.is_finite() && c.is_finite()).then_some((b as f32, -c as f32, var as f32))
}

/// Reach of [`fixed_crossing`] (px): where the edge is compared with the mean of the profile.
const RULER_REACH: f32 = 1.5;
/// How far from its start [`fixed_crossing`] looks for the edge at most (px; half a cell on
/// smaller cells): the inner edge of the border is found up to b + 0.9·e from its grid line,
/// about 2.4 px at blur σ 2 px, γ 2.2.
const RULER_SEARCH: f32 = 2.5;
/// Samples of the longest [`fixed_crossing`] profile (a quarter pixel apart).
const RULER_PROF: usize = 2 * ((RULER_REACH + RULER_SEARCH) as usize * 4) + 1;

/// The edge crossed by the profile from `p` along the unit direction `d` (dark to light), in px
/// along `d`: the point x with v(x) = (v(x − R) + v(x + R)) / 2, R = [`RULER_REACH`], the one
/// closest to `p` within `search` px, where v(x + R) − v(x − R) is at least half the profile's
/// contrast (on a plateau the same equation holds up to the noise). That is where a half-way crossing between the ends
/// of a profile of half-width R centred on the edge lands (the refinement's narrow round,
/// converged), and unlike one pass of that crossing it does not depend on where the profile
/// starts. `None` without 8 grey levels of contrast or without a root.
fn fixed_crossing(
    img: &ImageView<'_>,
    lut: Option<&[f32; 256]>,
    p: [f32; 2],
    d: [f32; 2],
    search: f32,
    prof: &mut [f32; RULER_PROF],
) -> Option<f32> {
    const DS: f32 = 0.25;
    let reach = (RULER_REACH / DS).round() as usize;
    let steps = (((RULER_REACH + search.max(0.0)) / DS).round() as usize).min(RULER_PROF / 2);
    let np = 2 * steps + 1;
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for (i, o) in prof[..np].iter_mut().enumerate() {
        let s = (i as f32 - steps as f32) * DS;
        let tap = Tap::at(img, p[0] + d[0] * s, p[1] + d[1] * s);
        let v = tap.value();
        lo = lo.min(v);
        hi = hi.max(v);
        *o = lut.map_or(v, |t| tap.read(t));
    }
    if hi - lo < 8.0 {
        return None;
    }
    let (plo, phi) = prof[..np]
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let steep = 0.5 * (phi - plo);
    let f = |i: usize| prof[i] - 0.5 * (prof[i - reach] + prof[i + reach]);
    let mut best: Option<f32> = None;
    for i in reach..np - reach - 1 {
        let (f0, f1) = (f(i), f(i + 1));
        if f0 < 0.0 && f1 >= 0.0 && prof[i + reach] - prof[i - reach] >= steep {
            let x = (i as f32 + f0 / (f0 - f1) - steps as f32) * DS;
            if best.is_none_or(|b: f32| x.abs() < b.abs()) {
                best = Some(x);
            }
        }
    }
    best
}

/// `corners` with each side moved `d` px outwards (inwards for negative `d`) and re-intersected:
/// the ruler's correction. Keeps `corners` if a pair of sides is (nearly) parallel.
pub fn move_sides(corners: &[[f32; 2]; 4], d: f32) -> [[f32; 2]; 4] {
    if d == 0.0 || !d.is_finite() {
        return *corners;
    }
    let center = centroid(corners);
    let lines: [Option<Line>; 4] = std::array::from_fn(|i| {
        let (a, b) = (corners[i], corners[(i + 1) % 4]);
        let len = dist(a, b);
        if len.is_nan() || len <= 1e-3 {
            return None;
        }
        let dir = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let mut nrm = [dir[1], -dir[0]];
        let mid = [(a[0] + b[0]) * 0.5, (a[1] + b[1]) * 0.5];
        if (mid[0] - center[0]) * nrm[0] + (mid[1] - center[1]) * nrm[1] < 0.0 {
            nrm = [-nrm[0], -nrm[1]];
        }
        Some(([a[0] + nrm[0] * d, a[1] + nrm[1] * d], dir))
    });
    let mut out = *corners;
    for i in 0..4 {
        match (lines[(i + 3) % 4], lines[i]) {
            (Some(a), Some(b)) => match intersect(a, b) {
                Some(p) => out[i] = p,
                None => return *corners,
            },
            _ => return *corners,
        }
    }
    out
}

/// A line as a point and a unit direction.
type Line = ([f32; 2], [f32; 2]);

/// One image sample of a profile: the four pixels around it and the bilinear weights, so the
/// profile can be read through any light table without touching the image again.
#[derive(Clone, Copy, Default)]
struct Tap {
    px: [u8; 4],
    f: [f32; 2],
}

impl Tap {
    /// The four pixels around `(x, y)` (borders replicated) and the weights. A point with its
    /// 2×2 neighbourhood inside the image (nearly every sample) is read straight from the
    /// buffer: for such a point the clamping below changes nothing, so the tap is the same.
    #[inline(always)]
    fn at(img: &ImageView<'_>, x: f32, y: f32) -> Self {
        match crate::detect::decode::pixels_2x2(img, x, y) {
            Some((px, f)) => Self { px, f },
            None => Self::at_clamped(img, x, y),
        }
    }

    #[cold]
    fn at_clamped(img: &ImageView<'_>, x: f32, y: f32) -> Self {
        let (w, h) = (img.width(), img.height());
        let x = if x.is_nan() {
            0.0
        } else {
            x.clamp(0.0, (w - 1) as f32)
        };
        let y = if y.is_nan() {
            0.0
        } else {
            y.clamp(0.0, (h - 1) as f32)
        };
        let (x0, y0) = (x as usize, y as usize);
        let x1 = (x0 + 1).min(w - 1);
        let r0 = img.row(y0);
        let r1 = img.row((y0 + 1).min(h - 1));
        Self {
            px: [r0[x0], r0[x1], r1[x0], r1[x1]],
            f: [x - x0 as f32, y - y0 as f32],
        }
    }

    /// The sample in the units of `lut` (bilinear in those units).
    #[inline]
    fn read(&self, lut: &[f32; 256]) -> f32 {
        self.lerp(self.px.map(|v| lut[v as usize]))
    }

    /// The sample in stored values: [`Self::read`] through the identity table (light table 0
    /// holds `v as f32`), without the table.
    #[inline(always)]
    fn value(&self) -> f32 {
        self.lerp(self.px.map(f32::from))
    }

    #[inline(always)]
    fn lerp(&self, [a, b, c, d]: [f32; 4]) -> f32 {
        let top = a + (b - a) * self.f[0];
        let bot = c + (d - c) * self.f[0];
        top + (bot - top) * self.f[1]
    }
}

/// The profiles across one side of the current quad.
struct Side {
    /// Profile centres on the current side, and the outward normal.
    base: [[f32; 2]; MAX_POINTS],
    nrm: [f32; 2],
    ds: f32,
    steps: usize,
    /// The refinement round the profiles are for.
    round: usize,
    /// Profiles gathered (0 when the side is too short to refine).
    n: usize,
    /// Whether profile k has enough contrast (8 grey levels in stored values).
    ok: [bool; MAX_POINTS],
    /// The samples in stored values, profile after profile (read again through a light
    /// table, when there is one, by [`Side::profile`]).
    vals: [f32; MAX_TAPS],
}

impl Default for Side {
    fn default() -> Self {
        Self {
            base: [[0.0; 2]; MAX_POINTS],
            nrm: [0.0; 2],
            ds: 0.0,
            steps: 0,
            round: 0,
            n: 0,
            ok: [false; MAX_POINTS],
            vals: [0.0; MAX_TAPS],
        }
    }
}

impl Side {
    fn np(&self) -> usize {
        2 * self.steps + 1
    }

    /// Sample the profiles across side a→b.
    #[allow(clippy::too_many_arguments)]
    fn gather(
        &mut self,
        img: ImageView<'_>,
        a: [f32; 2],
        b: [f32; 2],
        center: [f32; 2],
        cell: f32,
        dark_inside: bool,
        round: usize,
    ) {
        self.n = 0;
        self.round = round;
        let len = dist(a, b);
        if len < 3.0 || !len.is_finite() {
            return;
        }
        let d = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let mut nrm = [d[1], -d[0]];
        let mid = [(a[0] + b[0]) * 0.5, (a[1] + b[1]) * 0.5];
        if (mid[0] - center[0]) * nrm[0] + (mid[1] - center[1]) * nrm[1] < 0.0 {
            nrm = [-nrm[0], -nrm[1]];
        }
        // Search half-width: enough for a pixel of error, never into the data cells or past the
        // quiet zone of a small marker.
        let range = (0.45 * cell).clamp(1.0, 3.0);
        // The second round starts within a fraction of a pixel of the edge: a narrower profile
        // is enough, and it keeps a neighbouring edge out (measured on the rendered sets: corner
        // RMS 0.145 → 0.118 px at 640x480, 0.155 → 0.150 px at 1280x720, same recall).
        let range = if round > 0 { range.min(1.5) } else { range };
        let steps = ((range / 0.25).round() as usize).clamp(4, MAX_STEPS);
        let ds = range / steps as f32;
        // Stay clear of the corners by a cell (and at least 2 px).
        let skip = (cell.min(len * 0.25)).max(2.0f32.min(len * 0.2));
        let usable = len - 2.0 * skip;
        if usable <= 0.5 {
            return;
        }
        let cap = if round == 0 {
            FIRST_ROUND_POINTS
        } else {
            MAX_POINTS
        };
        let np = 2 * steps + 1;
        let npts = ((usable / 1.5) as usize).clamp(3, cap).min(MAX_TAPS / np);
        self.nrm = nrm;
        self.ds = ds;
        self.steps = steps;
        for k in 0..npts {
            let t = skip + usable * (k as f32 + 0.5) / npts as f32;
            let base = [a[0] + d[0] * t, a[1] + d[1] * t];
            self.base[k] = base;
            let vals = &mut self.vals[k * np..(k + 1) * np];
            let (mut lo_in, mut hi_in) = (f32::INFINITY, f32::NEG_INFINITY);
            let (mut lo_out, mut hi_out) = (f32::INFINITY, f32::NEG_INFINITY);
            for (j, val) in vals.iter_mut().enumerate() {
                // As `Side::tap` (which `profile` uses to read the sample again).
                let s = (j as f32 - steps as f32) * ds;
                let v = Tap::at(&img, base[0] + nrm[0] * s, base[1] + nrm[1] * s).value();
                *val = v;
                if j <= steps {
                    lo_in = lo_in.min(v);
                    hi_in = hi_in.max(v);
                }
                if j >= steps {
                    lo_out = lo_out.min(v);
                    hi_out = hi_out.max(v);
                }
            }
            // The dark plateau is inside for normal markers, outside for inverted ones.
            let contrast = if dark_inside {
                hi_out - lo_in
            } else {
                hi_in - lo_out
            };
            self.ok[k] = contrast >= 8.0;
        }
        self.n = npts;
    }

    /// Sample `j` of profile `k` (`base[k]`, `nrm`, `ds` and `steps` set).
    #[inline(always)]
    fn tap(&self, img: &ImageView<'_>, k: usize, j: usize) -> Tap {
        let s = (j as f32 - self.steps as f32) * self.ds;
        let (b, n) = (self.base[k], self.nrm);
        Tap::at(img, b[0] + n[0] * s, b[1] + n[1] * s)
    }

    /// Profile `k` through `lut` (`None`: the stored values, as gathered; else its samples
    /// taken again, the same taps), dark side first (negated for inverted markers).
    fn profile<'a>(
        &'a self,
        img: &ImageView<'_>,
        k: usize,
        lut: Option<&[f32; 256]>,
        dark_inside: bool,
        out: &'a mut [f32; 2 * MAX_STEPS + 1],
    ) -> &'a [f32] {
        let np = self.np();
        let range = k * np..(k + 1) * np;
        match lut {
            // Dark inside: the stored values as they are (the sign is +1).
            None if dark_inside => &self.vals[range],
            None => {
                for (o, v) in out.iter_mut().zip(&self.vals[range]) {
                    *o = -v;
                }
                &out[..np]
            }
            Some(lut) => {
                let sign = if dark_inside { 1.0 } else { -1.0 };
                for (j, o) in out[..np].iter_mut().enumerate() {
                    *o = sign * self.tap(img, k, j).read(lut);
                }
                &out[..np]
            }
        }
    }

    /// Line through the half-way crossings of every profile, read through `lut` (`None`: the
    /// stored values).
    fn fit(
        &self,
        img: &ImageView<'_>,
        lut: Option<&[f32; 256]>,
        dark_inside: bool,
        self_consistent: bool,
    ) -> Option<Line> {
        let mut pts = [[0f32; 2]; MAX_POINTS];
        let mut count = 0;
        let mut buf = [0f32; 2 * MAX_STEPS + 1];
        for k in 0..self.n {
            if !self.ok[k] {
                continue;
            }
            let prof = self.profile(img, k, lut, dark_inside, &mut buf);
            if let Some(x) = crossing(prof, self.steps, self_consistent) {
                let s = (x - self.steps as f32) * self.ds;
                let b = self.base[k];
                pts[count] = [b[0] + self.nrm[0] * s, b[1] + self.nrm[1] * s];
                count += 1;
            }
        }
        if count < 3 {
            return None;
        }
        let mut line = fit_line(&pts[..count])?;
        // One round of outlier rejection (a speck of dirt or a neighbouring edge).
        let mut kept = [[0f32; 2]; MAX_POINTS];
        let mut nk = 0;
        for p in &pts[..count] {
            if point_line_dist(*p, line) <= 0.75 {
                kept[nk] = *p;
                nk += 1;
            }
        }
        if nk >= 3 && nk < count {
            line = fit_line(&kept[..nk])?;
        }
        Some(line)
    }
}

/// Where `prof` (dark first, in light) crosses half way between its dark and its light side:
/// the crossing closest to the centre sample `steps`, in samples.
///
/// A first guess takes the plateaus as the minimum of the first half and the maximum of the
/// second. When the blur is wider than the profile those are not plateaus, and the half-way
/// level of a window that is off-centre is biased towards where the window started (each
/// refinement round then moved a corner only a quarter of the way to the edge at σ 2 px). So
/// the crossing is then made self-consistent: x with p(x) = (p(x − a) + p(x + a)) / 2 for a
/// fixed reach a, which for a point-symmetric edge holds exactly at its centre whatever a is.
/// Only in the first round (`self_consistent`), whose profile is the wider: it brings the line
/// onto the edge, and the second round's narrow profile is then centred, where the plain
/// half-way level is unbiased and less noisy (measured on the rendered sets: self-consistent in
/// both rounds gave corner RMS 0.120 px at 640x480 instead of 0.118).
fn crossing(prof: &[f32], steps: usize, self_consistent: bool) -> Option<f32> {
    let lo = prof[..=steps].iter().cloned().fold(f32::INFINITY, f32::min);
    let hi = prof[steps..]
        .iter()
        .cloned()
        .fold(f32::NEG_INFINITY, f32::max);
    if hi <= lo {
        return None;
    }
    let x0 = cross_at(prof, 0.5 * (lo + hi), steps as f32)?;
    let last = (prof.len() - 1) as f32;
    let a = x0.min(last - x0).floor();
    if a < 2.0 || !self_consistent {
        return Some(x0);
    }
    let next = |x: f32| {
        let x = x.clamp(a, last - a);
        cross_at(prof, 0.5 * (interp(prof, x - a) + interp(prof, x + a)), x)
    };
    // Secant iteration on h(x) = next(x) − x (the plain iteration contracts slowly when the
    // blur is wide; h is nearly linear, so two or three secant steps land on the root).
    let (mut xp, mut hp) = (x0, next(x0)? - x0);
    let mut x = (x0 + hp).clamp(a, last - a);
    for _ in 0..3 {
        let Some(n) = next(x) else { break };
        let h = n - x;
        if h.abs() < 1e-3 {
            break;
        }
        let den = h - hp;
        let xn = if den.abs() > 1e-6 {
            x - h * (x - xp) / den
        } else {
            x + h
        };
        (xp, hp) = (x, h);
        x = xn.clamp(a, last - a);
    }
    Some(x)
}

/// The crossing of `level` (rising) closest to `near`, in samples.
fn cross_at(prof: &[f32], level: f32, near: f32) -> Option<f32> {
    let mut best: Option<f32> = None;
    for j in 0..prof.len() - 1 {
        let (p0, p1) = (prof[j], prof[j + 1]);
        if p0 < level && p1 >= level {
            let x = j as f32 + (level - p0) / (p1 - p0);
            if best.is_none_or(|b: f32| (x - near).abs() < (b - near).abs()) {
                best = Some(x);
            }
        }
    }
    best
}

/// Linear interpolation of `prof` at fractional sample `x` (clamped to the profile).
fn interp(prof: &[f32], x: f32) -> f32 {
    let i = (x.floor().max(0.0) as usize).min(prof.len() - 2);
    let f = (x - i as f32).clamp(0.0, 1.0);
    prof[i] + (prof[i + 1] - prof[i]) * f
}

/// Total least squares line through `pts`.
fn fit_line(pts: &[[f32; 2]]) -> Option<Line> {
    let n = pts.len() as f64;
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    for p in pts {
        sx += p[0] as f64;
        sy += p[1] as f64;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut xx, mut xy, mut yy) = (0.0f64, 0.0f64, 0.0f64);
    for p in pts {
        let (dx, dy) = (p[0] as f64 - mx, p[1] as f64 - my);
        xx += dx * dx;
        xy += dx * dy;
        yy += dy * dy;
    }
    let theta = 0.5 * (2.0 * xy).atan2(xx - yy);
    let dir = [theta.cos() as f32, theta.sin() as f32];
    if !dir[0].is_finite() || !dir[1].is_finite() {
        return None;
    }
    Some(([mx as f32, my as f32], dir))
}

fn point_line_dist(p: [f32; 2], (o, d): Line) -> f32 {
    ((p[0] - o[0]) * d[1] - (p[1] - o[1]) * d[0]).abs()
}

fn intersect((o1, d1): Line, (o2, d2): Line) -> Option<[f32; 2]> {
    let den = d1[0] * d2[1] - d1[1] * d2[0];
    if den.abs() < 1e-3 {
        return None;
    }
    let t = ((o2[0] - o1[0]) * d2[1] - (o2[1] - o1[1]) * d2[0]) / den;
    let p = [o1[0] + d1[0] * t, o1[1] + d1[1] * t];
    (p[0].is_finite() && p[1].is_finite()).then_some(p)
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn centroid(c: &[[f32; 2]; 4]) -> [f32; 2] {
    [
        (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
        (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    #[test]
    fn unclamped_taps_equal_the_clamped_ones_bit_for_bit() {
        // The fast path (`decode::pixels_2x2`) against the clamping reference, on points
        // inside, on and past every edge, and on NaN and huge coordinates, in an image
        // whose stride is wider than its rows and whose last row is short of the stride.
        let (w, h, stride) = (23usize, 11usize, 29usize);
        let data: Vec<u8> = (0..stride * (h - 1) + w)
            .map(|i| ((i * 7919) % 253) as u8)
            .collect();
        let v = ImageView::new(&data, w, h, stride).unwrap();
        let mut seed = 5u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let mut pts: Vec<(f32, f32)> = (0..2000)
            .map(|_| (next() * 26.0 - 1.5, next() * 14.0 - 1.5))
            .collect();
        for e in [0.0, 1e-3, 0.5, 1.0 - 1e-3, 1.0, 1.5] {
            pts.extend([
                ((w - 2) as f32 + e, 3.0),
                (3.0, (h - 2) as f32 + e),
                (-e, 2.0),
                (2.0, -e),
            ]);
        }
        pts.extend([
            (f32::NAN, 1.0),
            (1.0, f32::NAN),
            (1e30, 2.0),
            (2.0, f32::INFINITY),
        ]);
        let lut = &light_tables()[12];
        for (x, y) in pts {
            let (a, b) = (Tap::at(&v, x, y), Tap::at_clamped(&v, x, y));
            assert_eq!(a.px, b.px, "{x} {y}");
            assert_eq!(a.f.map(f32::to_bits), b.f.map(f32::to_bits), "{x} {y}");
            // And the identity reading is table 0's, bit for bit.
            assert_eq!(a.value().to_bits(), a.read(&light_tables()[0]).to_bits());
            assert_eq!(a.read(lut).to_bits(), b.read(lut).to_bits());
        }
    }

    #[test]
    fn recovers_the_edges_of_an_axis_aligned_dark_square() {
        // Dark square covering pixels 20..=59 in x and 30..=69 in y: edges at 19.5 / 59.5 and
        // 29.5 / 69.5 in pixel-centre coordinates.
        let mut img = GrayImage::filled(100, 100, 230);
        for y in 30..70 {
            for x in 20..60 {
                img.set(x, y, 20);
            }
        }
        let start = [[20.3, 30.6], [59.0, 29.8], [58.7, 69.2], [20.5, 68.6]];
        let r = refine_corners(img.view().unwrap(), &start, 6, true, 1.0);
        let want = [[19.5, 29.5], [59.5, 29.5], [59.5, 69.5], [19.5, 69.5]];
        for (g, w) in r.iter().zip(want) {
            assert!(dist(*g, w) < 0.05, "{g:?} vs {w:?}");
        }
    }
}
