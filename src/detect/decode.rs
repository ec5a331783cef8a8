//! Reading a candidate's cells through its homography and looking the code up.
//!
//! No warped image is built: each cell is the mean of `s × s` bilinear samples taken in the
//! inner part of the cell (a margin is ignored on every side), mapped straight from the marker's
//! grid to the image. The cell means are split into black and white by Otsu's threshold on the
//! means themselves; the border must be black (white for inverted markers, when enabled), and the
//! data cells are matched against every dictionary of that size in all four rotations.

use crate::dictionary::Dictionary;
use crate::image::ImageView;

/// Largest grid side: 8 data cells plus 4 border cells on each side.
pub const MAX_GRID: usize = 16;

/// A decoded candidate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decoded {
    pub dict: usize,
    pub id: u32,
    /// Quarter turns from `Dictionary::identify` (OpenCV's rotation).
    pub rotation: u8,
    pub hamming: u32,
    pub inverted: bool,
    /// How cleanly the cells split into black and white, in [0, 1] (see [`Cells::clean`]).
    pub confidence: f32,
}

/// Settings of the decode stage.
#[derive(Clone, Copy, Debug)]
pub struct DecodeParams {
    pub border_bits: usize,
    pub samples_per_cell: usize,
    pub margin: f32,
    pub max_border_error_rate: f64,
    pub min_std_dev: f32,
    pub error_correction_rate: f64,
    pub detect_inverted: bool,
    /// Candidates whose confidence is below this are rejected.
    pub min_confidence: f32,
    /// When the one-threshold readings find no code, read the cells again against local levels
    /// (see [`local_grid`]); 0 = off, else the clearance every data cell needs there.
    pub local_levels_min_clearance: f32,
    /// When the local-level reading finds no code either, read the cells once more against
    /// levels constant along one direction ([`directional_bits`]).
    pub local_levels_directional: bool,
    /// Weight of the Laplacian sharpening of the cell means (AprilTag 3's `decode_sharpening`)
    /// in the second reading of a small candidate whose plain reading decoded nothing; 0 = no
    /// second reading.
    pub sharpening: f32,
    /// Cells at most this wide (full-resolution px, the quad's mean side over the grid side)
    /// get the sharpened second reading.
    pub sharpen_max_cell_px: f32,
}

/// The projective map of the unit square onto the quad `q` (`(0,0)→q[0]`, `(1,0)→q[1]`,
/// `(1,1)→q[2]`, `(0,1)→q[3]`) as the eight entries of its matrix (row-major, the last one 1):
/// x = (m0·u + m1·v + m2)/w, y = (m3·u + m4·v + m5)/w, w = m6·u + m7·v + 1 (Heckbert's closed
/// form). `None` when the quad is degenerate.
pub fn unit_square_to_quad(q: &[[f32; 2]; 4]) -> Option<[f64; 8]> {
    let [p0, p1, p2, p3] = q.map(|p| [p[0] as f64, p[1] as f64]);
    let (dx1, dx2, dx3) = (p1[0] - p2[0], p3[0] - p2[0], p0[0] - p1[0] + p2[0] - p3[0]);
    let (dy1, dy2, dy3) = (p1[1] - p2[1], p3[1] - p2[1], p0[1] - p1[1] + p2[1] - p3[1]);
    let den = dx1 * dy2 - dx2 * dy1;
    if den.abs() < 1e-9 || !den.is_finite() {
        return None;
    }
    let g = (dx3 * dy2 - dx2 * dy3) / den;
    let h = (dx1 * dy3 - dx3 * dy1) / den;
    let m = [
        p1[0] - p0[0] + g * p1[0],
        p3[0] - p0[0] + h * p3[0],
        p0[0],
        p1[1] - p0[1] + g * p1[1],
        p3[1] - p0[1] + h * p3[1],
        p0[1],
        g,
        h,
    ];
    m.iter().all(|v| v.is_finite()).then_some(m)
}

/// A projective map from the marker grid square `[0,1]²` to the image (Heckbert's closed form of
/// the square-to-quad homography; no linear solve).
#[derive(Clone, Copy, Debug)]
pub struct SquareToQuad {
    m: [f32; 8],
    /// The quad's bounding box: x min, x max, y min, y max.
    bbox: [f32; 4],
}

impl SquareToQuad {
    /// `(0,0)→q[0]`, `(1,0)→q[1]`, `(1,1)→q[2]`, `(0,1)→q[3]`; `None` when degenerate.
    pub fn new(q: &[[f32; 2]; 4]) -> Option<Self> {
        let m = unit_square_to_quad(q)?;
        let bbox = [
            q.iter().map(|p| p[0]).fold(f32::INFINITY, f32::min),
            q.iter().map(|p| p[0]).fold(f32::NEG_INFINITY, f32::max),
            q.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min),
            q.iter().map(|p| p[1]).fold(f32::NEG_INFINITY, f32::max),
        ];
        Some(Self {
            m: m.map(|v| v as f32),
            bbox,
        })
    }

    /// The quad (and so every point the unit square maps to, for a convex quad) lies in
    /// `[0, w − 2] × [0, h − 2]`, with a pixel to spare for rounding.
    pub fn corners_inside(&self, w: usize, h: usize) -> bool {
        let [x0, x1, y0, y1] = self.bbox;
        x0 >= 1.0 && y0 >= 1.0 && x1 <= w as f32 - 3.0 && y1 <= h as f32 - 3.0
    }

    #[inline]
    pub fn map(&self, u: f32, v: f32) -> [f32; 2] {
        let m = &self.m;
        let w = m[6] * u + m[7] * v + 1.0;
        let w = if w.abs() < 1e-6 { 1e-6 } else { w };
        [
            (m[0] * u + m[1] * v + m[2]) / w,
            (m[3] * u + m[4] * v + m[5]) / w,
        ]
    }
}

/// Bilinear sample with replicated borders, like `ImageView::sample_bilinear`, but without the
/// `floor` call (coordinates are clamped to be non-negative first, so truncation is floor);
/// this is the inner loop of decoding and refinement.
#[inline]
pub fn sample(img: &ImageView<'_>, x: f32, y: f32) -> f32 {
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
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let x1 = (x0 + 1).min(w - 1);
    let r0 = img.row(y0);
    let r1 = img.row((y0 + 1).min(h - 1));
    let top = r0[x0] as f32 + (r0[x1] as f32 - r0[x0] as f32) * fx;
    let bot = r1[x0] as f32 + (r1[x1] as f32 - r1[x0] as f32) * fx;
    top + (bot - top) * fy
}

/// Move each corner half a pixel outwards (away from the centroid along the diagonal): contour
/// points are the centres of the border pixels, the marker's edge is half a pixel further out.
pub fn expand_half_pixel(c: &[[f32; 2]; 4]) -> [[f32; 2]; 4] {
    expand_by(c, 0.5)
}

/// Move each corner `px` pixels outwards in x and y (`px·√2` along the diagonal from the
/// centroid): [`expand_half_pixel`] for any distance.
pub fn expand_by(c: &[[f32; 2]; 4], px: f32) -> [[f32; 2]; 4] {
    let cx = (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0;
    let cy = (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0;
    c.map(|p| {
        let (dx, dy) = (p[0] - cx, p[1] - cy);
        let d = (dx * dx + dy * dy).sqrt().max(1e-3);
        let k = px * std::f32::consts::SQRT_2 / d;
        [p[0] + dx * k, p[1] + dy * k]
    })
}

/// Decode one candidate against `dicts` (corners clockwise on screen, already expanded to the
/// marker's outer edge). Returns the best match over all dictionaries (lowest Hamming distance,
/// first dictionary on ties).
pub fn decode(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    dicts: &[Dictionary],
    p: &DecodeParams,
) -> Option<Decoded> {
    let h = SquareToQuad::new(corners)?;
    let best = decode_global(img, &h, corners, dicts, p);
    if best.is_some() || p.local_levels_min_clearance <= 0.0 {
        return best;
    }
    decode_local(img, &h, dicts, p)
}

/// [`decode`] against one threshold for all cells: the plain reading, then, for a small
/// candidate that decodes nothing, the sharpened one.
fn decode_global(
    img: ImageView<'_>,
    h: &SquareToQuad,
    corners: &[[f32; 2]; 4],
    dicts: &[Dictionary],
    p: &DecodeParams,
) -> Option<Decoded> {
    let mut cells = [0f32; MAX_GRID * MAX_GRID];
    let mut best: Option<Decoded> = None;
    let mut last_size = 0usize;
    let mut bits: Option<Cells> = None;
    for (di, d) in dicts.iter().enumerate() {
        let n = d.marker_size;
        if n != last_size {
            last_size = n;
            read_grid(img, h, n + 2 * p.border_bits, p, &mut cells);
            bits = classify(&cells, n, p);
        }
        try_match(d, di, bits, p, &mut best);
    }
    if best.is_some() || p.sharpening <= 0.0 {
        return best;
    }
    // A small marker's cells are blurred into their neighbours (a white cell between black
    // ones reads grey): when its plain reading decodes nothing, the cells are read again
    // sharpened, as AprilTag 3 does. Only small quads: large cells are not blurred across.
    let per = (0..4)
        .map(|k| {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .sum::<f32>();
    let widest = dicts.iter().map(|d| d.marker_size).max().unwrap_or(0) + 2 * p.border_bits;
    if per >= 4.0 * widest as f32 * p.sharpen_max_cell_px {
        return None;
    }
    // `cells` holds the plain reading of the last size; other sizes are read again.
    let mut have = last_size;
    last_size = 0;
    for (di, d) in dicts.iter().enumerate() {
        let n = d.marker_size;
        if n != last_size {
            last_size = n;
            let m = n + 2 * p.border_bits;
            if n != have {
                read_grid(img, h, m, p, &mut cells);
                have = n;
            }
            let mut sharp = [0f32; MAX_GRID * MAX_GRID];
            bits = if sharpened(img, h, &cells, m, p.sharpening, &mut sharp) {
                classify(&sharp, n, p)
            } else {
                None
            };
        }
        try_match(d, di, bits, p, &mut best);
    }
    best
}

/// Look `bits` up in `d` (the `di`-th dictionary); keep the match in `best` when it corrects
/// fewer bits than the one there.
fn try_match(
    d: &Dictionary,
    di: usize,
    bits: Option<Cells>,
    p: &DecodeParams,
    best: &mut Option<Decoded>,
) {
    let Some(cells) = bits else {
        return;
    };
    let max_err = (d.max_correction_bits as f64 * p.error_correction_rate).floor() as u32;
    if let Some(m) = d.identify(cells.code, max_err) {
        let confidence = cells.confidence(m.hamming);
        if confidence < p.min_confidence {
            return;
        }
        if best.is_none_or(|b| m.hamming < b.hamming) {
            *best = Some(Decoded {
                dict: di,
                id: m.id,
                rotation: m.rotation,
                hamming: m.hamming,
                inverted: cells.inverted,
                confidence,
            });
        }
    }
}

/// The means of the `m × m` grid cells of the quad `corners` (expanded to the marker's outer
/// edge) into `out`, as decoding samples them; false when the quad is degenerate. For
/// pictures of the decode stage ([`super::debug`]).
pub fn cell_means(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    m: usize,
    p: &DecodeParams,
    out: &mut [f32],
) -> bool {
    let Some(h) = SquareToQuad::new(corners) else {
        return false;
    };
    if m == 0 || m > MAX_GRID || out.len() < m * m {
        return false;
    }
    read_cells(img, &h, m, p.samples_per_cell.max(1), p.margin, out);
    true
}

/// Why [`decode`] refused (or took) a candidate, for loss accounting (`examples/loss_stages.rs`);
/// not on the hot path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The quad has no homography.
    Degenerate,
    /// The cell means are too flat (Otsu's standard-deviation test).
    Flat,
    /// Too many border cells read white: `white` of them, `allowed` allowed.
    Border { white: usize, allowed: usize },
    /// The data bits are `hamming` bits from the nearest code, more than `max_err` corrected.
    Code { hamming: u32, max_err: u32 },
    /// Decoded (with this many corrected bits).
    Decoded { hamming: u32 },
}

/// [`decode`] against the first dictionary, saying which test decided.
pub fn diagnose(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    d: &Dictionary,
    p: &DecodeParams,
) -> Verdict {
    let Some(h) = SquareToQuad::new(corners) else {
        return Verdict::Degenerate;
    };
    let (n, b) = (d.marker_size, p.border_bits);
    let m = n + 2 * b;
    if m > MAX_GRID || n == 0 || n > 8 {
        return Verdict::Degenerate;
    }
    let mut cells = [0f32; MAX_GRID * MAX_GRID];
    read_cells(
        img,
        &h,
        m,
        p.samples_per_cell.max(1),
        p.margin,
        &mut cells[..m * m],
    );
    let Some(thr) = otsu(&cells[..m * m], p.min_std_dev) else {
        return Verdict::Flat;
    };
    let mut white = 0;
    let mut total = 0;
    for r in 0..m {
        for c in 0..m {
            if r < b || c < b || r >= m - b || c >= m - b {
                total += 1;
                white += (cells[r * m + c] > thr) as usize;
            }
        }
    }
    let allowed = (total as f64 * p.max_border_error_rate).floor() as usize;
    if white > allowed {
        return Verdict::Border { white, allowed };
    }
    let max_err = (d.max_correction_bits as f64 * p.error_correction_rate).floor() as u32;
    let Some(cells) = classify(&cells, n, p) else {
        return Verdict::Flat;
    };
    match d.identify(cells.code, u32::MAX) {
        Some(mm) if mm.hamming <= max_err => Verdict::Decoded {
            hamming: mm.hamming,
        },
        Some(mm) => Verdict::Code {
            hamming: mm.hamming,
            max_err,
        },
        None => Verdict::Code {
            hamming: u32::MAX,
            max_err,
        },
    }
}

/// What the grid of one candidate read.
#[derive(Clone, Copy, Debug)]
struct Cells {
    /// Data bits, 1 = white, row-major as seen.
    code: u64,
    inverted: bool,
    /// Sum over all cells of each cell's clearance from the threshold, relative to half the
    /// black/white contrast and capped at 1, minus one for every border cell on the wrong
    /// side (see [`Cells::confidence`]).
    clean: f32,
    cells: usize,
}

impl Cells {
    /// The confidence of a match with `hamming` corrected bits: the mean clearance of the
    /// cells, each corrected bit counted as a cell with no clearance at all (its clearance
    /// was on the wrong side). 1 is a print with every cell at its class's level; a marker
    /// seen with blur or noise scores about 0.7–0.95; clutter that happens to form a code
    /// has cells that straddle the threshold (edges of texture, grey patches), and scores low.
    /// Like OpenCV's `detectMarkersWithConfidence` (1 − the fraction of pixels on the wrong
    /// side), but from the cell means, so a cell half black counts as doubtful rather than as
    /// half right.
    fn confidence(&self, hamming: u32) -> f32 {
        ((self.clean - hamming as f32) / self.cells.max(1) as f32).clamp(0.0, 1.0)
    }
}

/// The plain `m × m` cell means into `cells`.
fn read_grid(img: ImageView<'_>, h: &SquareToQuad, m: usize, p: &DecodeParams, cells: &mut [f32]) {
    if m <= MAX_GRID {
        read_cells(
            img,
            h,
            m,
            p.samples_per_cell.max(1),
            p.margin,
            &mut cells[..m * m],
        );
    }
}

/// The plain `m × m` cell means `cells` sharpened with the Laplacian by `k` into `out`:
/// `v + k·(4v − Σ 4-neighbours)`. The outer border cells' missing neighbours are the ring of
/// cells just outside the marker (its quiet zone), sampled once each at its centre (only this
/// needs the ring; one sample is enough for a neighbour), so the border is sharpened against
/// what really surrounds it. False when `m` is 0 or too large.
fn sharpened(
    img: ImageView<'_>,
    h: &SquareToQuad,
    cells: &[f32],
    m: usize,
    k: f32,
    out: &mut [f32],
) -> bool {
    if m == 0 || m > MAX_GRID || cells.len() < m * m || out.len() < m * m {
        return false;
    }
    let inv = 1.0 / m as f32;
    let at = |u: f32, v: f32| {
        let q = h.map(u * inv, v * inv);
        sample(&img, q[0], q[1])
    };
    // Ring cell centres: above row 0, below row m − 1, left of column 0, right of column m − 1.
    let (mut top, mut bottom) = ([0f32; MAX_GRID], [0f32; MAX_GRID]);
    let (mut left, mut right) = ([0f32; MAX_GRID], [0f32; MAX_GRID]);
    let far = m as f32 + 0.5;
    for i in 0..m {
        let t = i as f32 + 0.5;
        top[i] = at(t, -0.5);
        bottom[i] = at(t, far);
        left[i] = at(-0.5, t);
        right[i] = at(far, t);
    }
    for r in 0..m {
        for c in 0..m {
            let v = cells[r * m + c];
            let up = if r > 0 {
                cells[(r - 1) * m + c]
            } else {
                top[c]
            };
            let down = if r + 1 < m {
                cells[(r + 1) * m + c]
            } else {
                bottom[c]
            };
            let l = if c > 0 { cells[r * m + c - 1] } else { left[r] };
            let rt = if c + 1 < m {
                cells[r * m + c + 1]
            } else {
                right[r]
            };
            out[r * m + c] = v + k * (4.0 * v - up - down - l - rt);
        }
    }
    true
}

/// Split the `(n + 2·border)²` cell means of `cells` into black and white; return the data
/// bits, polarity and clearance, or `None` when the Otsu or border test fails.
fn classify(cells: &[f32], n: usize, p: &DecodeParams) -> Option<Cells> {
    let b = p.border_bits;
    let m = n + 2 * b;
    if m > MAX_GRID || n == 0 || n > 8 || cells.len() < m * m {
        return None;
    }
    let cells = &cells[..m * m];
    let thr = otsu(cells, p.min_std_dev)?;
    let is_border = |r: usize, c: usize| r < b || c < b || r >= m - b || c >= m - b;
    let mut border_white = 0usize;
    let mut border_total = 0usize;
    for r in 0..m {
        for c in 0..m {
            if is_border(r, c) {
                border_total += 1;
                border_white += (cells[r * m + c] > thr) as usize;
            }
        }
    }
    let allowed = (border_total as f64 * p.max_border_error_rate).floor() as usize;
    let inverted = if border_white <= allowed {
        false
    } else if p.detect_inverted && border_total - border_white <= allowed {
        true
    } else {
        return None;
    };
    let mut code = 0u64;
    for r in 0..n {
        for c in 0..n {
            let white = cells[(r + b) * m + c + b] > thr;
            if white != inverted {
                code |= 1 << (r * n + c);
            }
        }
    }
    let border_wrong = if inverted {
        border_total - border_white
    } else {
        border_white
    };
    Some(Cells {
        code,
        inverted,
        clean: clearance(cells, thr) - border_wrong as f32,
        cells: m * m,
    })
}

/// Σ over the cells of `min(1, |v − thr| / ((W − B)/2))`, with B and W the means of the
/// cells below and above `thr`: how far each cell sits from the threshold, relative to the
/// marker's own black/white contrast (so a faint print is not penalised for being faint).
fn clearance(cells: &[f32], thr: f32) -> f32 {
    let (mut lo, mut nlo, mut hi, mut nhi) = (0f32, 0usize, 0f32, 0usize);
    for &v in cells {
        if v > thr {
            hi += v;
            nhi += 1;
        } else {
            lo += v;
            nlo += 1;
        }
    }
    if nlo == 0 || nhi == 0 {
        return 0.0;
    }
    let half = 0.5 * (hi / nhi as f32 - lo / nlo as f32);
    // NaN (no contrast measured) is refused as well as zero.
    if half.is_nan() || half <= 0.0 {
        return 0.0;
    }
    cells
        .iter()
        .map(|&v| ((v - thr).abs() / half).min(1.0))
        .sum()
}

/// The mean of each cell of the `m × m` grid, from `s × s` samples per cell (a margin of the
/// cell ignored on every side), into `cells` (row-major).
///
/// Written for speed (this is most of decoding): the sample coordinates of a grid row are
/// computed once, the projective map's terms that depend on the row only once per sample row,
/// one division per sample (`1/w`, then two products), and when the quad lies inside the image
/// with a pixel to spare — so every sample does — the bilinear sample skips the clamping.
fn read_cells(
    img: ImageView<'_>,
    h: &SquareToQuad,
    m: usize,
    s: usize,
    margin: f32,
    cells: &mut [f32],
) {
    // `samples_per_cell` is at most 16 (`DetectorParams::validate`).
    const MAX_SAMPLES: usize = MAX_GRID * 16;
    let s = s.clamp(1, 16);
    let n = m * s;
    if m == 0 || m > MAX_GRID || cells.len() < m * m {
        return;
    }
    let inv_m = 1.0 / m as f32;
    let span = (1.0 - 2.0 * margin) / s as f32;
    let norm = 1.0 / (s * s) as f32;
    // Grid coordinate of sample k along a side (cell k / s, sub-sample k % s).
    let mut t = [0f32; MAX_SAMPLES];
    for (k, v) in t[..n].iter_mut().enumerate() {
        *v = ((k / s) as f32 + margin + ((k % s) as f32 + 0.5) * span) * inv_m;
    }
    let t = &t[..n];
    let hm = &h.m;
    let inside = h.corners_inside(img.width(), img.height());
    cells[..m * m].fill(0.0);
    for (rk, &v) in t.iter().enumerate() {
        let row = &mut cells[(rk / s) * m..(rk / s + 1) * m];
        let (bx, by, bw) = (hm[1] * v + hm[2], hm[4] * v + hm[5], hm[7] * v + 1.0);
        // Cell by cell, its `s` samples in order (the order of the sums is the sample order).
        for (cell, us) in row.iter_mut().zip(t.chunks_exact(s)) {
            for &u in us {
                let w = hm[6] * u + bw;
                let w = if w.abs() < 1e-6 { 1e-6 } else { w };
                let iw = 1.0 / w;
                let (x, y) = ((hm[0] * u + bx) * iw, (hm[3] * u + by) * iw);
                let val = if inside {
                    sample_inside(&img, x, y)
                } else {
                    sample(&img, x, y)
                };
                *cell += val;
            }
        }
    }
    for c in &mut cells[..m * m] {
        *c *= norm;
    }
}

/// [`sample`] for a point known to lie in `[0, w − 2] × [0, h − 2]` (no clamping; a point
/// outside still gets [`sample`]'s answer, never a panic).
#[inline(always)]
fn sample_inside(img: &ImageView<'_>, x: f32, y: f32) -> f32 {
    match pixels_2x2(img, x, y) {
        Some(([a, b, c, d], [fx, fy])) => {
            let top = a as f32 + (b as f32 - a as f32) * fx;
            let bot = c as f32 + (d as f32 - c as f32) * fx;
            top + (bot - top) * fy
        }
        None => sample(img, x, y),
    }
}

/// The pixels `(x0, y0)`, `(x0 + 1, y0)`, `(x0, y0 + 1)`, `(x0 + 1, y0 + 1)` around `(x, y)`
/// (`x0`, `y0` its integer parts) and the weights `(x − x0, y − y0)`, when all four are inside
/// the image (`None` otherwise, and for NaN): the unclamped case of [`sample`], which reads the
/// same pixels with the same weights there. The inner loop of decoding and refinement.
#[inline(always)]
pub(crate) fn pixels_2x2(img: &ImageView<'_>, x: f32, y: f32) -> Option<([u8; 4], [f32; 2])> {
    // Exact in f32 (at most 2^24), so below them x0 + 1 < w and y0 + 1 < h. Through u32: a
    // u64 → f32 conversion takes several instructions on x86_64, a u32 one (exact here) one.
    let lim = |n: usize| n.saturating_sub(1).min(1 << 24) as u32 as f32;
    // False for NaN.
    if !(x >= 0.0 && y >= 0.0 && x < lim(img.width()) && y < lim(img.height())) {
        return None;
    }
    // SAFETY: 0 <= x, y < 2^24 and finite, so both truncate into u32 (a plain `as usize` is
    // a saturating conversion, which was the largest part of a sample's instructions under
    // callgrind).
    let (x0, y0) = unsafe { (x.to_int_unchecked::<u32>(), y.to_int_unchecked::<u32>()) };
    let stride = img.stride();
    let i = y0 as usize * stride + x0 as usize;
    // Rows y0 and y0 + 1 both exist and hold x0 + 1.
    let q = img.data().get(i..i + stride + 2)?;
    Some((
        [q[0], q[1], q[stride], q[stride + 1]],
        [x - x0 as f32, y - y0 as f32],
    ))
}

/// Otsu's threshold of a small set of values (the cell means), or `None` when their standard
/// deviation is below `min_std` (a flat patch carries no code).
fn otsu(v: &[f32], min_std: f32) -> Option<f32> {
    let n = v.len();
    let mut sorted = [0f32; MAX_GRID * MAX_GRID];
    let sorted = &mut sorted[..n];
    sort_total(v, sorted);
    let total: f32 = sorted.iter().sum();
    let mean = total / n as f32;
    let var = sorted.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n as f32;
    if var.sqrt() < min_std || !var.is_finite() {
        return None;
    }
    let mut best = f32::MIN;
    let mut thr = mean;
    let mut left = 0.0f32;
    for k in 1..n {
        left += sorted[k - 1];
        let (n0, n1) = (k as f32, (n - k) as f32);
        let (m0, m1) = (left / n0, (total - left) / n1);
        let between = n0 * n1 * (m0 - m1) * (m0 - m1);
        if between > best && sorted[k] > sorted[k - 1] {
            best = between;
            thr = 0.5 * (sorted[k - 1] + sorted[k]);
        }
    }
    Some(thr)
}

/// `v` sorted by [`f32::total_cmp`] into `out` (same length, at most `MAX_GRID²`), bit for bit
/// what `sort_unstable_by(f32::total_cmp)` gives (equal keys are equal bits, so any correct
/// sort gives the same array). Sorted as `u32` keys with that order ([`total_key`]): the
/// comparison is then one integer compare instead of the key transform of both sides per
/// compare, and sorting took half of decoding (perf, 1280x720 standard set, DICT_6X6_250:
/// 64 cell means per candidate, several readings per candidate).
fn sort_total(v: &[f32], out: &mut [f32]) {
    let mut keys = [0u32; MAX_GRID * MAX_GRID];
    let keys = &mut keys[..v.len().min(out.len())];
    for (k, &x) in keys.iter_mut().zip(v) {
        *k = total_key(x);
    }
    keys.sort_unstable();
    for (o, &k) in out.iter_mut().zip(keys.iter()) {
        *o = from_total_key(k);
    }
}

/// The bits of `x` mapped so that unsigned order is [`f32::total_cmp`]'s: the transform
/// `total_cmp` applies (negative values get their magnitude bits flipped) and the sign bit
/// flipped, so that signed order becomes unsigned.
#[inline(always)]
fn total_key(x: f32) -> u32 {
    let b = x.to_bits() as i32;
    (b ^ (((b >> 31) as u32) >> 1) as i32) as u32 ^ 0x8000_0000
}

/// The inverse of [`total_key`].
#[inline(always)]
fn from_total_key(k: u32) -> f32 {
    let t = (k ^ 0x8000_0000) as i32;
    f32::from_bits((t ^ (((t >> 31) as u32) >> 1) as i32) as u32)
}

/// [`decode`] against local levels ([`local_grid`]), each size read once: the Coons reading,
/// then, when that matches nothing, the directional one.
fn decode_local(
    img: ImageView<'_>,
    h: &SquareToQuad,
    dicts: &[Dictionary],
    p: &DecodeParams,
) -> Option<Decoded> {
    let mut best: Option<Decoded> = None;
    let mut last_size = 0usize;
    let mut bits: Option<Cells> = None;
    let mut cells = [0f32; MAX_GRID * MAX_GRID];
    let mut grid_ok = false;
    for (di, d) in dicts.iter().enumerate() {
        let n = d.marker_size;
        if n != last_size {
            grid_ok = local_grid(img, h, n, p, &mut cells).is_ok();
            bits = if grid_ok {
                coons_bits(&cells, n, p).ok()
            } else {
                None
            };
            last_size = n;
        }
        try_match(d, di, bits, p, &mut best);
    }
    if best.is_some() || !p.local_levels_directional {
        return best;
    }
    // Nothing against the Coons patch: the directional reading ([`directional_bits`]).
    last_size = 0;
    let mut have = dicts.last().map_or(0, |d| d.marker_size);
    for (di, d) in dicts.iter().enumerate() {
        let n = d.marker_size;
        if n != last_size {
            if n != have {
                grid_ok = local_grid(img, h, n, p, &mut cells).is_ok();
                have = n;
            }
            bits = if grid_ok {
                directional_bits(&cells, n, p).ok()
            } else {
                None
            };
            last_size = n;
        }
        try_match(d, di, bits, p, &mut best);
    }
    best
}

/// Smallest cell (px) read against local levels ([`local_grid`]).
const LOCAL_MIN_CELL_PX: f32 = 3.0;
/// Least step from border to quiet zone, as a fraction of the largest step round the marker.
const LOCAL_MIN_CONTRAST_RATIO: f32 = 0.12;
/// How far beyond its level a cell may read against local levels, in half-contrasts.
const LOCAL_MAX_EXCESS: f32 = 2.0;

/// Why the local-level reading ([`local_grid`], [`coons_bits`], [`directional_bits`]) refused a
/// candidate (loss accounting, [`diagnose_local`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LocalRefusal {
    /// The grid does not fit, or the quad has no homography.
    Degenerate,
    /// Cells under `LOCAL_MIN_CELL_PX`.
    Small,
    /// Some border step is under `LOCAL_MIN_CONTRAST_RATIO` of the largest.
    StepRatio,
    /// Some border cell is not `min_std_dev` darker than the quiet zone beside it.
    Step,
    /// The local half-contrast at a data cell is too small.
    Contrast,
    /// A data cell is within the clearance of its local threshold.
    Unclear,
    /// A data cell is beyond `LOCAL_MAX_EXCESS` half-contrasts from its threshold.
    Excess,
}

/// Read the `(m + 2)²` grid (the marker and its quiet zone) for decoding against levels that
/// vary across the marker, for light that changes within it: a cast shadow's edge across the marker, or a glare spot whose side is clipped white.
/// One threshold for all cells (Otsu in [`classify`]) then splits the border itself (the lit
/// black reads white against the shadowed white, or the black under the glare reads white),
/// so the marker fails the border test although each cell is clear against its neighbours.
///
/// The black level is known all round the marker: the border cells. The white level is read
/// just outside, in the quiet zone (a ring one cell wide around the border, which an ArUco
/// print needs for its outer contour). Each is carried inside ([`coons_bits`],
/// [`directional_bits`]), and a cell is white when it is above the mean of its two levels.
/// Without a global split to lean on, a candidate must be clear-cut to pass: every border cell
/// at least `min_std_dev` darker than the quiet zone beside it, and every data cell at least
/// `local_levels_min_clearance` of the local half-contrast away from its threshold (clutter
/// that happens to form a code has grey cells). Dark-bordered markers only.
fn local_grid(
    img: ImageView<'_>,
    h: &SquareToQuad,
    n: usize,
    p: &DecodeParams,
    cells: &mut [f32; MAX_GRID * MAX_GRID],
) -> Result<(), LocalRefusal> {
    let b = p.border_bits;
    let m = n + 2 * b;
    if m + 2 > MAX_GRID || n == 0 || n > 8 {
        return Err(LocalRefusal::Degenerate);
    }
    // Cells of at least LOCAL_MIN_CELL_PX: smaller ones blur into the quiet zone, and the
    // levels read there are the neighbours' (measured: a 13 px clutter blob under glare
    // passed as a 4x4 marker).
    let q = [
        h.map(0.0, 0.0),
        h.map(1.0, 0.0),
        h.map(1.0, 1.0),
        h.map(0.0, 1.0),
    ];
    let side = (0..4)
        .map(|i| {
            let (a, c) = (q[i], q[(i + 1) % 4]);
            (a[0] - c[0]).hypot(a[1] - c[1])
        })
        .fold(f32::INFINITY, f32::min);
    if side.is_nan() || side < LOCAL_MIN_CELL_PX * m as f32 {
        return Err(LocalRefusal::Small);
    }
    // The grid with its ring: cells of the (m + 2)-grid on the quad grown by one cell each way.
    let e = 1.0 / m as f32;
    let grown = [
        h.map(-e, -e),
        h.map(1.0 + e, -e),
        h.map(1.0 + e, 1.0 + e),
        h.map(-e, 1.0 + e),
    ];
    let g = SquareToQuad::new(&grown).ok_or(LocalRefusal::Degenerate)?;
    let mg = m + 2;
    read_cells(
        img,
        &g,
        mg,
        p.samples_per_cell.max(1),
        p.margin,
        &mut cells[..mg * mg],
    );
    // The ring cells are read like every cell (their middle, the margin left out on each
    // side), so the quiet zone is sampled away from the border's blurred edge.
    let at = |r: usize, c: usize| cells[r * mg + c];
    let last = mg - 1;
    // Black along the four sides of the m-grid (grid rows/cols 1 and m in the ring grid),
    // white along the ring (rows/cols 0 and m + 1), both indexed by ring-grid position.
    // Border test: each border cell darker than the quiet zone next to it, by at least
    // `LOCAL_MIN_CONTRAST_RATIO` of the largest such step (light is multiplicative: a shadow
    // scales both levels, so the step stays a fair part of the lit one; dark clutter next to
    // a lit patch has a step of a few levels on one side, measured on the faint-print set).
    let (mut lo_step, mut hi_step) = (f32::INFINITY, 0f32);
    for k in 1..=m {
        for (black, white) in [
            (at(1, k), at(0, k)),
            (at(m, k), at(last, k)),
            (at(k, 1), at(k, 0)),
            (at(k, m), at(k, last)),
        ] {
            lo_step = lo_step.min(white - black);
            hi_step = hi_step.max(white - black);
        }
    }
    if lo_step.is_nan() || lo_step < LOCAL_MIN_CONTRAST_RATIO * hi_step {
        return Err(LocalRefusal::StepRatio);
    }
    for k in 1..=m {
        for (black, white) in [
            (at(1, k), at(0, k)),
            (at(m, k), at(last, k)),
            (at(k, 1), at(k, 0)),
            (at(k, m), at(k, last)),
        ] {
            if white - black < p.min_std_dev.max(1.0) || white.is_nan() || black.is_nan() {
                return Err(LocalRefusal::Step);
            }
        }
    }
    Ok(())
}

/// Classify the data cells of a [`local_grid`] against levels carried inside by a Coons patch.
fn coons_bits(
    cells: &[f32; MAX_GRID * MAX_GRID],
    n: usize,
    p: &DecodeParams,
) -> Result<Cells, LocalRefusal> {
    let b = p.border_bits;
    let m = n + 2 * b;
    let mg = m + 2;
    let at = |r: usize, c: usize| cells[r * mg + c];
    let last = mg - 1;
    let mut clean = 0f32;
    // Corner cells of the ring carry nothing useful (two sides meet there): the patch's
    // corners are the m-grid's corner cells (black) and the ring cells diagonal to them,
    // replaced by the mean of their two side neighbours.
    let ring = |r: usize, c: usize| -> f32 {
        match (r, c) {
            (0, 0) => 0.5 * (at(0, 1) + at(1, 0)),
            (0, c) if c == last => 0.5 * (at(0, last - 1) + at(1, last)),
            (r, 0) if r == last => 0.5 * (at(last - 1, 0) + at(last, 1)),
            (r, c) if r == last && c == last => 0.5 * (at(last - 1, last) + at(last, last - 1)),
            _ => at(r, c),
        }
    };
    // Coons patch over a square whose sides are given at positions 0..=s.
    let coons = |side: &dyn Fn(usize, usize) -> f32, s: usize, r: usize, c: usize| -> f32 {
        let (u, v) = (c as f32 / s as f32, r as f32 / s as f32);
        (1.0 - v) * side(0, c) + v * side(s, c) + (1.0 - u) * side(r, 0) + u * side(r, s)
            - ((1.0 - u) * (1.0 - v) * side(0, 0)
                + u * (1.0 - v) * side(0, s)
                + (1.0 - u) * v * side(s, 0)
                + u * v * side(s, s))
    };
    // Black sides: the m-grid's border cells, m-grid coordinates 0..m−1.
    let black_side = |r: usize, c: usize| at(r + 1, c + 1);
    // White sides: the ring, ring coordinates 0..m+1.
    let white_side = |r: usize, c: usize| ring(r, c);
    let mut code = 0u64;
    // The border cells: clear by construction (each is its own black level, the quiet zone
    // beside it the white): counted as clean.
    clean += (m * m - n * n) as f32;
    for r in 0..n {
        for c in 0..n {
            let (gr, gc) = (r + b, c + b);
            let black = coons(&black_side, m - 1, gr, gc);
            let white = coons(&white_side, m + 1, gr + 1, gc + 1);
            let d = against_levels(at(gr + 1, gc + 1), black, white, p)?;
            clean += d.abs().min(1.0);
            if d > 0.0 {
                code |= 1 << (r * n + c);
            }
        }
    }
    Ok(Cells {
        code,
        inverted: false,
        clean,
        cells: m * m,
    })
}

/// A data cell's value `v` against its local `black` and `white` levels: its signed distance
/// from the mid-level in half-contrasts (positive = white). Refused when the levels are too
/// close, the cell is not clear of the threshold, or it is far beyond either level (a cell much
/// darker than the border or much lighter than the quiet zone is not the print's).
fn against_levels(v: f32, black: f32, white: f32, p: &DecodeParams) -> Result<f32, LocalRefusal> {
    let half = 0.5 * (white - black);
    if half.is_nan() || half < 0.5 * p.min_std_dev.max(1.0) {
        return Err(LocalRefusal::Contrast);
    }
    let d = (v - (black + half)) / half;
    let away = d.abs();
    if away.is_nan() || away < p.local_levels_min_clearance {
        return Err(LocalRefusal::Unclear);
    }
    if away > LOCAL_MAX_EXCESS {
        return Err(LocalRefusal::Excess);
    }
    Ok(d)
}

/// Directions tried by [`directional_bits`] (over half a turn).
const DIRECTIONS: usize = 16;

/// Classify the data cells of a [`local_grid`] for light that is constant along one direction
/// across the marker: a cast shadow's edge (or both parallel edges of one band) crossing it at
/// any angle. The Coons patch of [`coons_bits`] blends all four sides, which is exact for a
/// shadow edge parallel to a side but, for a diagonal one, carries the lit levels of one side
/// into the shadowed half (and back): cells then read beyond their level or at the threshold
/// (measured: of the shadowed markers whose quads were found and failed to decode, all failed
/// the Coons reading at their true corners for those two reasons, `examples/loss_stages.rs`).
///
/// The black level is known on the ring of border cells, the white one on the ring of quiet
/// zone cells around it. For each of [`DIRECTIONS`] directions, the line through each border
/// cell along it meets both rings on both sides; the direction along which the mid-levels
/// (black and white on the same line) at the two sides agree best is the one the light is
/// constant along. A data cell is then read against the black and white where the line through
/// it along that direction meets the rings, blended by distance. Same acceptance as the Coons
/// reading: every data cell at least `local_levels_min_clearance` and at most
/// `LOCAL_MAX_EXCESS` half-contrasts from its threshold.
fn directional_bits(
    cells: &[f32; MAX_GRID * MAX_GRID],
    n: usize,
    p: &DecodeParams,
) -> Result<Cells, LocalRefusal> {
    let b = p.border_bits;
    let m = n + 2 * b;
    let mg = m + 2;
    if m < 2 || mg > MAX_GRID {
        return Err(LocalRefusal::Degenerate);
    }
    let at = |r: usize, c: usize| cells[r * mg + c];
    // The rings in (m + 2)-grid units (cell (r, c) centred at (c + ½, r + ½)): the border
    // cells' centres on the square [1.5, m + 0.5]², the quiet zone's on [0.5, m + 1.5]².
    let inner = Ring {
        lo: 1.5,
        hi: m as f32 + 0.5,
    };
    let outer = Ring {
        lo: 0.5,
        hi: mg as f32 - 0.5,
    };
    let mut black = [0f32; 4 * MAX_GRID];
    let mut white = [0f32; 4 * MAX_GRID];
    let (nb, nw) = (4 * (m - 1), 4 * (mg - 1));
    for (k, v) in black[..nb].iter_mut().enumerate() {
        let (r, c) = ring_cell(k, m);
        *v = at(r + 1, c + 1);
    }
    for (k, v) in white[..nw].iter_mut().enumerate() {
        let (r, c) = ring_cell(k, mg);
        *v = at(r, c);
    }
    let (black, white) = (&black[..nb], &white[..nw]);
    // The levels on the line through `pt` along `d`: black and white at its backward and
    // forward ends, and where `pt` lies between them on each ring.
    let levels = |pt: [f32; 2], d: [f32; 2]| -> Option<[f32; 6]> {
        let (b1, b2, tb) = inner.chord(pt, d)?;
        let (w1, w2, tw) = outer.chord(pt, d)?;
        Some([
            inner.value(black, b1),
            inner.value(black, b2),
            tb,
            outer.value(white, w1),
            outer.value(white, w2),
            tw,
        ])
    };
    // The light's direction: the one whose lines' two ends agree best.
    let mut best = (f32::INFINITY, [1.0f32, 0.0]);
    for k in 0..DIRECTIONS {
        let a = std::f32::consts::PI * k as f32 / DIRECTIONS as f32;
        let d = [a.cos(), a.sin()];
        let mut cost = 0f32;
        for i in 0..nb {
            let (r, c) = ring_cell(i, m);
            let pt = [c as f32 + 1.5, r as f32 + 1.5];
            let Some([b1, b2, _, w1, w2, _]) = levels(pt, d) else {
                continue;
            };
            let (m1, m2) = (b1 + w1, b2 + w2);
            cost += (m1 - m2).abs() / (m1 + m2).max(1.0);
        }
        if cost < best.0 {
            best = (cost, d);
        }
    }
    let d = best.1;
    let mut code = 0u64;
    let mut clean = (m * m - n * n) as f32;
    for r in 0..n {
        for c in 0..n {
            let (gr, gc) = (r + b + 1, c + b + 1);
            let pt = [gc as f32 + 0.5, gr as f32 + 0.5];
            let [b1, b2, tb, w1, w2, tw] = levels(pt, d).ok_or(LocalRefusal::Degenerate)?;
            let (lo, hi) = (b1 + (b2 - b1) * tb, w1 + (w2 - w1) * tw);
            let dv = against_levels(at(gr, gc), lo, hi, p)?;
            clean += dv.abs().min(1.0);
            if dv > 0.0 {
                code |= 1 << (r * n + c);
            }
        }
    }
    Ok(Cells {
        code,
        inverted: false,
        clean,
        cells: m * m,
    })
}

/// Row and column of position `k` on the ring of the outermost cells of an `s × s` grid,
/// clockwise from the top-left cell: along the top, down the right side, back along the
/// bottom, up the left (4(s − 1) positions).
fn ring_cell(k: usize, s: usize) -> (usize, usize) {
    let e = s - 1;
    match k / e {
        0 => (0, k),
        1 => (k - e, e),
        2 => (e, e - (k - 2 * e)),
        _ => (e - (k - 3 * e), 0),
    }
}

/// A ring of cells whose centres lie on the square `[lo, hi]²` (grid units, one cell apart),
/// its values in [`ring_cell`] order.
#[derive(Clone, Copy)]
struct Ring {
    lo: f32,
    hi: f32,
}

impl Ring {
    /// Where the line through `pt` (inside the square) along `d` leaves the square backwards
    /// and forwards, and how far `pt` is from the first end towards the second (0..=1).
    fn chord(&self, pt: [f32; 2], d: [f32; 2]) -> Option<([f32; 2], [f32; 2], f32)> {
        let (lo, hi) = (self.lo, self.hi);
        // Slab intersection: the parameter range of the line inside the square.
        let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
        for k in 0..2 {
            if d[k].abs() < 1e-6 {
                if pt[k] < lo - 1e-4 || pt[k] > hi + 1e-4 {
                    return None;
                }
                continue;
            }
            let (a, c) = ((lo - pt[k]) / d[k], (hi - pt[k]) / d[k]);
            t0 = t0.max(a.min(c));
            t1 = t1.min(a.max(c));
        }
        if !(t0 <= t1 && t0.is_finite() && t1.is_finite()) {
            return None;
        }
        let e = |t: f32| {
            [
                (pt[0] + t * d[0]).clamp(lo, hi),
                (pt[1] + t * d[1]).clamp(lo, hi),
            ]
        };
        let span = t1 - t0;
        let t = if span > 1e-6 { -t0 / span } else { 0.5 };
        Some((e(t0), e(t1), t.clamp(0.0, 1.0)))
    }

    /// The ring's values `v` at the point `q` of its square, linear between the two cells it
    /// lies between.
    fn value(&self, v: &[f32], q: [f32; 2]) -> f32 {
        let (lo, hi) = (self.lo, self.hi);
        let s = hi - lo;
        let len = v.len();
        if len == 0 {
            return f32::NAN;
        }
        // Arc length along the ring from the top-left cell's centre, clockwise.
        let pos = if (q[1] - lo).abs() < 1e-3 {
            q[0] - lo
        } else if (q[0] - hi).abs() < 1e-3 {
            s + (q[1] - lo)
        } else if (q[1] - hi).abs() < 1e-3 {
            2.0 * s + (hi - q[0])
        } else {
            3.0 * s + (hi - q[1])
        };
        let pos = pos.clamp(0.0, len as f32);
        let i0 = (pos as usize).min(len - 1);
        let f = pos - i0 as f32;
        let i1 = (i0 + 1) % len;
        v[i0] + (v[i1] - v[i0]) * f
    }
}

/// The local-level reading of `corners` ([`coons_bits`], or [`directional_bits`] when
/// `directional`) against `d`: the corrected bits
/// of the nearest code (and whether that is within the correction limit), or why the reading
/// was refused. For loss accounting (`examples/loss_stages.rs`); not on the hot path.
pub fn diagnose_local(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    d: &Dictionary,
    p: &DecodeParams,
    directional: bool,
) -> Result<(u32, bool), LocalRefusal> {
    let h = SquareToQuad::new(corners).ok_or(LocalRefusal::Degenerate)?;
    let mut grid = [0f32; MAX_GRID * MAX_GRID];
    local_grid(img, &h, d.marker_size, p, &mut grid)?;
    let cells = if directional {
        directional_bits(&grid, d.marker_size, p)?
    } else {
        coons_bits(&grid, d.marker_size, p)?
    };
    let max_err = (d.max_correction_bits as f64 * p.error_correction_rate).floor() as u32;
    let hamming = d
        .identify(cells.code, u32::MAX)
        .map_or(u32::MAX, |m| m.hamming);
    Ok((hamming, hamming <= max_err))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_to_quad_maps_corners() {
        let q = [[10.0, 10.0], [50.0, 12.0], [48.0, 55.0], [8.0, 40.0]];
        let h = SquareToQuad::new(&q).unwrap();
        for (uv, want) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
            .iter()
            .zip(q)
        {
            let got = h.map(uv.0, uv.1);
            assert!(
                (got[0] - want[0]).abs() < 1e-3 && (got[1] - want[1]).abs() < 1e-3,
                "{got:?} {want:?}"
            );
        }
        assert!(SquareToQuad::new(&[[0.0, 0.0]; 4]).is_none());
    }

    fn local_params() -> DecodeParams {
        DecodeParams {
            border_bits: 1,
            samples_per_cell: 2,
            margin: 0.2,
            max_border_error_rate: 0.04,
            min_std_dev: 5.0,
            error_correction_rate: 0.5,
            detect_inverted: false,
            min_confidence: 0.0,
            local_levels_min_clearance: 0.15,
            local_levels_directional: true,
            sharpening: 0.0,
            sharpen_max_cell_px: 4.0,
        }
    }

    /// The `(m + 2)²` cells of a 4x4 marker `code` (bit r·4 + c, 1 white) with its border and
    /// quiet zone, ink 20 and paper 235 lit by `light(u, v)` at each cell's centre (grid units).
    fn lit_cells(code: u64, light: impl Fn(f32, f32) -> f32) -> [f32; MAX_GRID * MAX_GRID] {
        let (n, m) = (4usize, 6usize);
        let mg = m + 2;
        let mut cells = [0f32; MAX_GRID * MAX_GRID];
        for r in 0..mg {
            for c in 0..mg {
                let ring = r == 0 || c == 0 || r == mg - 1 || c == mg - 1;
                let border = !ring && (r == 1 || c == 1 || r == m || c == m);
                let white = ring || (!border && code >> ((r - 2) * n + (c - 2)) & 1 == 1);
                let rho = if white { 235.0 } else { 20.0 };
                cells[r * mg + c] = rho * light(c as f32 + 0.5, r as f32 + 0.5);
            }
        }
        cells
    }

    #[test]
    fn a_diagonal_shadow_edge_reads_along_its_direction_not_through_the_coons_patch() {
        let p = local_params();
        // A shadow's edge across the marker at 45°: 30 % of the light below and right of it.
        let code = 0b1011_0010_1101_0110u64;
        let cells = lit_cells(code, |u, v| if u + v < 7.3 { 1.0 } else { 0.3 });
        // The Coons patch carries the lit sides' levels into the shadowed corner and back.
        assert!(coons_bits(&cells, 4, &p).map(|c| c.code) != Ok(code));
        let got = directional_bits(&cells, 4, &p).unwrap();
        assert_eq!(got.code, code);
        assert!(got.clean > 0.8 * got.cells as f32, "{}", got.clean);
        // Uniform light: both read it; a grey data cell (a cell on the threshold) is refused.
        let flat = lit_cells(code, |_, _| 0.8);
        assert_eq!(coons_bits(&flat, 4, &p).unwrap().code, code);
        assert_eq!(directional_bits(&flat, 4, &p).unwrap().code, code);
        let mut grey = flat;
        grey[3 * 8 + 3] = 0.8 * 127.5;
        assert_eq!(
            directional_bits(&grey, 4, &p).map(|c| c.code),
            Err(LocalRefusal::Unclear)
        );
    }

    #[test]
    fn chords_end_on_the_ring_and_ring_values_interpolate() {
        let m = 6;
        let ring = Ring { lo: 0.5, hi: 5.5 };
        // Horizontal line through a data cell: ends on the left and right sides.
        let (a, b, t) = ring.chord([2.5, 3.5], [1.0, 0.0]).unwrap();
        assert_eq!((a, b), ([0.5, 3.5], [5.5, 3.5]));
        assert!((t - 0.4).abs() < 1e-6);
        assert!(ring.chord([9.0, 3.5], [0.0, 1.0]).is_none());
        // Ring positions clockwise from the top-left cell.
        assert_eq!(ring_cell(0, m), (0, 0));
        assert_eq!(ring_cell(5, m), (0, 5));
        assert_eq!(ring_cell(10, m), (5, 5));
        assert_eq!(ring_cell(15, m), (5, 0));
        assert_eq!(ring_cell(19, m), (1, 0));
        let v: Vec<f32> = (0..20).map(|k| k as f32).collect();
        assert_eq!(ring.value(&v, [0.5, 0.5]), 0.0);
        assert_eq!(ring.value(&v, [3.0, 0.5]), 2.5);
        assert_eq!(ring.value(&v, [5.5, 3.0]), 7.5);
        assert_eq!(ring.value(&v, [0.5, 3.5]), 17.0);
    }

    #[test]
    fn sort_total_equals_sort_by_total_cmp() {
        let mut seed = 7u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 32) as u32
        };
        let special = [
            0.0,
            -0.0,
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e-40,
        ];
        for n in [0usize, 1, 2, 7, 36, 64, 100, 256] {
            for round in 0..20 {
                let v: Vec<f32> = (0..n)
                    .map(|i| match round % 3 {
                        // Any bit pattern (NaNs, subnormals, both signs).
                        0 => f32::from_bits(next()),
                        // Cell means: few distinct values, so many ties.
                        1 => (next() % 8) as f32 * 31.5,
                        _ => special[(next() as usize + i) % special.len()],
                    })
                    .collect();
                let mut want = v.clone();
                want.sort_unstable_by(|a, b| a.total_cmp(b));
                let mut got = vec![0f32; n];
                sort_total(&v, &mut got);
                let bits = |x: &[f32]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "n {n} round {round}");
            }
        }
    }

    #[test]
    fn otsu_splits_two_groups_and_rejects_flat() {
        let v = [10.0, 12.0, 11.0, 200.0, 190.0, 205.0];
        let t = otsu(&v, 5.0).unwrap();
        assert!(t > 12.0 && t < 190.0);
        assert!(otsu(&[100.0, 101.0, 99.0], 5.0).is_none());
    }

    #[test]
    fn fast_sample_equals_image_bilinear() {
        let img = crate::image::GrayImage::from_vec(3, 2, vec![0, 100, 50, 200, 30, 255]).unwrap();
        let v = img.view().unwrap();
        for (x, y) in [
            (0.0, 0.0),
            (0.3, 0.7),
            (1.5, 0.5),
            (2.0, 1.0),
            (-3.0, 9.0),
            (f32::NAN, 0.2),
            (1.99, 0.01),
        ] {
            assert!(
                (sample(&v, x, y) - v.sample_bilinear(x, y)).abs() < 1e-3,
                "{x} {y}"
            );
        }
    }

    #[test]
    fn fast_cell_reading_equals_the_direct_one() {
        let (w, h) = (40, 30);
        let data: Vec<u8> = (0..w * h).map(|i| ((i * 7919) % 251) as u8).collect();
        let img = crate::image::GrayImage::from_vec(w, h, data).unwrap();
        let v = img.view().unwrap();
        // Unclamped sampling wherever it applies, and the clamped answer everywhere else.
        for (x, y) in [
            (0.0, 0.0),
            (3.3, 7.9),
            (38.0, 28.0),
            (38.5, 1.0),
            (39.0, 5.0),
            (-1.0, 2.0),
            (5.0, 29.5),
            (f32::NAN, 1.0),
        ] {
            assert!(
                (sample_inside(&v, x, y) - sample(&v, x, y)).abs() < 1e-4,
                "{x} {y}"
            );
        }
        // A quad inside the image and one hanging over its edge.
        for q in [
            [[5.0, 4.0], [30.2, 6.1], [28.7, 25.3], [6.6, 22.0]],
            [[-8.0, 4.0], [30.2, -6.1], [48.7, 25.3], [6.6, 42.0]],
        ] {
            let hq = SquareToQuad::new(&q).unwrap();
            for (m, s, margin) in [(8usize, 2usize, 0.13f32), (6, 3, 0.0), (10, 1, 0.2)] {
                let mut got = [0f32; MAX_GRID * MAX_GRID];
                read_cells(v, &hq, m, s, margin, &mut got[..m * m]);
                for r in 0..m {
                    for c in 0..m {
                        let mut acc = 0.0;
                        for i in 0..s {
                            for j in 0..s {
                                let sub = |k: usize, a: usize| {
                                    (k as f32
                                        + margin
                                        + (a as f32 + 0.5) * (1.0 - 2.0 * margin) / s as f32)
                                        / m as f32
                                };
                                let p = hq.map(sub(c, j), sub(r, i));
                                acc += sample(&v, p[0], p[1]);
                            }
                        }
                        let want = acc / (s * s) as f32;
                        assert!(
                            (got[r * m + c] - want).abs() < 1e-2,
                            "{m} {s} {r} {c}: {} vs {want}",
                            got[r * m + c]
                        );
                    }
                }
            }
        }
    }
}
