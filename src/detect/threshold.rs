//! Adaptive mean threshold, one streaming pass per window size.
//!
//! A pixel is *dark* (1) when it is at least `C` below the rounded mean of the `win × win` box
//! around it, borders replicated: OpenCV's `adaptiveThreshold(MEAN_C, THRESH_BINARY_INV)`. The
//! box sum is separable: per-column sums of the `win` rows around the output row are kept and
//! moved down one row at a time (add the entering row, subtract the leaving one, rows clamped),
//! then `win` neighbouring column sums are added per pixel (columns clamped by padding the
//! column-sum row with replicated entries). Everything lives in one row of `u16` per band, so
//! the stage reads the frame once per window and stays in L1, instead of writing and re-reading a
//! frame-sized `u32` integral image. For windows up to 15 the whole sum fits `u16`
//! (15²·255 = 57375), so 8–16 lanes per vector; wider windows (column sums still fit `u16`,
//! 255·255) add them up in `u32`. The output is a binary image padded with a
//! frame of zeros, which is what border following wants (no bounds checks).

use crate::image::ImageView;

/// A binary image with a one-pixel zero frame: pixel (x, y) of the input is at
/// `data[(y + 1) * stride + x + 1]`; values are 0 (light) or 1 (dark).
pub struct BinaryImage<'a> {
    pub data: &'a mut [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

/// Largest box radius: windows are clamped to 255 pixels.
const MAX_R: usize = 127;
/// Largest radius whose box sums fit `u16` (15² · 255 + slack < 65536).
const MAX_R16: usize = 7;
/// Most row bands run in parallel.
const MAX_BANDS: usize = 16;

/// The threshold constant of a pass: fixed, or relative to the local contrast.
///
/// A fixed constant `C` asks the same grey-level step of a faint print (35 levels between ink
/// and paper) as of a crisp one (200): at 7 levels the faint marker's border breaks up, while a
/// lower fixed constant lets noise and clutter into the dark class next to strong edges (cast
/// shadows' edges, dark clutter), where it merges the marker's contour with its surroundings
/// (`scripts/hard_light.py`: `--thresh-constant 4` faint print 0.640 → 0.855 but shadows
/// 0.685 → 0.625). Relative: each pixel's constant is `clamp(⌈rate · (max − min)⌉, ⌈min⌉, ⌈c⌉)`
/// with the max and min of the 2×2 block means around it, so a neighbourhood that holds a
/// strong edge keeps `c` and only one whose whole content is low in contrast gets a lower
/// constant; a range below `flat` (noise) keeps `c` too.
///
/// The neighbourhood is the pixel's 2×2 block and the blocks within `k = ⌈r / 2⌉` of it
/// (`r` the window's radius: 3×3 blocks, 6×6 px, for the 5 px window), about the window
/// itself. It has to be that small: tiles of 16–32 px (AprilTag's tile extrema) almost always
/// reach the edge of the sheet a marker is printed on (one cell of quiet zone away) and keep
/// `c`, which was measured to change nothing on the faint prints. Block means rather than
/// pixels: a pixel's noise alone gives a 5×5 window of raw pixels a range of about 4σ (20
/// levels at σ 5), above any `flat` that still lets faint prints through, and the low
/// constant then turned much of every noisy surface into dark specks (border following 1.7×
/// as long on the 640x480 set); the means halve the noise and keep the step between cells of
/// 2 px and more. And one constant per block, computed once per two rows on a quarter of the
/// pixels, is what makes it cheap enough to be on by default (`markerloc bench detect`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constant {
    /// The constant where the contrast is high (and everywhere when `rate` is 0).
    pub c: f64,
    /// Fraction of the window's grey-level range; 0 = the fixed `c`.
    pub rate: f64,
    /// The least constant a low-contrast window gets.
    pub min: f64,
    /// Windows whose range is below this are flat, sensor noise only, and keep `c`: a low
    /// constant there only turns noise into dark specks (at `min` 2 the border following
    /// took twice as long on the 640x480 set) and no marker edge is that weak.
    pub flat: f64,
}

impl Constant {
    pub fn fixed(c: f64) -> Self {
        Self {
            c,
            rate: 0.0,
            min: c,
            flat: 0.0,
        }
    }

    /// The integer form, or `None` for a fixed constant (also when `c` is not in 0..=255,
    /// where a relative constant has no meaning).
    fn relative(&self) -> Option<Relative> {
        if !(self.rate > 0.0 && self.c >= 0.0 && self.c <= 255.0 && self.min.is_finite()) {
            return None;
        }
        let hi = self.c.ceil() as u32;
        Some(Relative {
            rate_q: (self.rate * 256.0).round().min(65535.0) as u32,
            lo: (self.min.ceil().max(0.0) as u32).min(hi),
            hi,
            flat: self.flat.clamp(0.0, 256.0).ceil() as u32,
        })
    }
}

/// A relative constant in integers: `C(range) = clamp((range · rate_q + 255) >> 8, lo, hi)`
/// (the ceiling of `rate · range` with `rate` in 1/256 steps), `hi` below `flat`.
#[derive(Clone, Copy, Debug)]
struct Relative {
    rate_q: u32,
    lo: u32,
    hi: u32,
    /// Windows of a smaller range are flat (sensor noise only) and keep `hi`.
    flat: u32,
}

impl Relative {
    #[inline(always)]
    fn at(&self, range: u8) -> u32 {
        let rel = ((range as u32 * self.rate_q + 255) >> 8).clamp(self.lo, self.hi);
        if (range as u32) < self.flat {
            self.hi
        } else {
            rel
        }
    }
}

/// Reusable buffers of the threshold stage (no allocation per call once they have grown to a
/// frame size, window and thread count).
#[derive(Default)]
pub struct Threshold {
    /// Per band: the column sums, padded by `r` replicated entries on each side.
    cols: Vec<u16>,
    /// Per band, wide windows and relative constants only: the box sums of one row.
    sums: Vec<u32>,
    /// Per band, relative constants only: the window extrema of one row (column extrema
    /// padded by `r` on each side, then row extrema), see [`contrast_row`].
    ext: Vec<u8>,
    bin: Vec<u8>,
    width: usize,
    height: usize,
}

impl Threshold {
    /// Size the buffers for `img` and windows up to `max_win` (optional: [`Threshold::run`]
    /// grows them as needed; calling this once per frame just moves the one-time allocation out
    /// of the first window).
    pub fn prepare(&mut self, img: ImageView<'_>, max_win: usize) {
        self.reserve(img.width(), img.height(), radius(max_win), MAX_BANDS, false);
    }

    fn reserve(&mut self, w: usize, h: usize, r: usize, bands: usize, relative: bool) {
        let stride = w + 2;
        if self.width != w || self.height != h || self.bin.len() != stride * (h + 2) {
            self.bin.clear();
            self.bin.resize(stride * (h + 2), 0);
            self.width = w;
            self.height = h;
        }
        let cols = bands * (w + 2 * r);
        if self.cols.len() < cols {
            self.cols.resize(cols, 0);
        }
        let sums = if r > MAX_R16 || relative {
            bands * w
        } else {
            0
        };
        if self.sums.len() < sums {
            self.sums.resize(sums, 0);
        }
        let ext = if relative { bands * ext_len(w, r) } else { 0 };
        if self.ext.len() < ext {
            self.ext.resize(ext, 0);
        }
    }

    /// Threshold `img` with a `win`-pixel box (odd; clamped to 255) and constant `c`; with a
    /// pool, row bands run in parallel (the result does not depend on it).
    pub fn run(
        &mut self,
        img: ImageView<'_>,
        win: usize,
        c: f64,
        pool: Option<&rayon::ThreadPool>,
    ) -> BinaryImage<'_> {
        self.run_with(img, win, &Constant::fixed(c), pool)
    }

    /// [`Threshold::run`] with a constant that may follow the local contrast ([`Constant`]).
    pub fn run_with(
        &mut self,
        img: ImageView<'_>,
        win: usize,
        c: &Constant,
        pool: Option<&rayon::ThreadPool>,
    ) -> BinaryImage<'_> {
        let (w, h) = (img.width(), img.height());
        let rel = c.relative();
        let c = c.c;
        let r = radius(win);
        let nbands = pool
            .map_or(1, |p| p.current_num_threads().clamp(1, MAX_BANDS))
            .min(h.max(1));
        let nbands = if pool.is_some() && nbands > 1 && h >= 2 * nbands {
            nbands
        } else {
            1
        };
        self.reserve(w, h, r, nbands, rel.is_some());
        let stride = w + 2;
        let cmp = Compare::new(r, c);
        let rows_per = h.div_ceil(nbands);
        let pw = w + 2 * r;
        let interior = &mut self.bin[stride..stride * (h + 1)];
        let el = ext_len(w, r);
        let bands = interior
            .chunks_mut(rows_per * stride)
            .zip(self.cols.chunks_mut(pw))
            .zip(
                self.sums
                    .chunks_mut(w)
                    .chain(std::iter::repeat_with(|| -> &mut [u32] { &mut [] })),
            )
            .zip(
                self.ext
                    .chunks_mut(el)
                    .chain(std::iter::repeat_with(|| -> &mut [u8] { &mut [] })),
            )
            .enumerate();
        let job = move |band: usize,
                        out: &mut [u8],
                        cols: &mut [u16],
                        sums: &mut [u32],
                        ext: &mut [u8]| {
            let y0 = band * rows_per;
            let n = out.len() / stride;
            let rel = rel.map(|q| (q, ext));
            rows(img, y0, n, r, cmp, rel, &mut cols[..pw], sums, out, stride);
        };
        match pool {
            Some(pool) if nbands > 1 => pool.scope(|s| {
                for (band, (((out, cols), sums), ext)) in bands {
                    s.spawn(move |_| job(band, out, cols, sums, ext));
                }
            }),
            _ => {
                for (band, (((out, cols), sums), ext)) in bands {
                    job(band, out, cols, sums, ext);
                }
            }
        }
        BinaryImage {
            data: &mut self.bin,
            width: w,
            height: h,
            stride,
        }
    }
}

/// Length of one band's block-contrast buffer (`k = ⌈r / 2⌉`, `w/2 + 2k` per block row): the
/// block extrema and their doubling ([`block_constants`]; block means and constants in
/// [`contrast_row`]), a row of column means, and the ring of `2k + 1` block-mean rows.
fn ext_len(w: usize, r: usize) -> usize {
    let k = r.div_ceil(2);
    (2 * k + 5) * (w.div_ceil(2) + 2 * k) + w
}

/// Box radius of a `win`-pixel window (even sizes behave as the next odd one below; ≤ 255).
fn radius(win: usize) -> usize {
    (win / 2).min(MAX_R)
}

/// The exact integer form of `p ≤ round(sum / area) − c`:
/// `p·area + k ≤ sum` with `k = ⌈c⌉·area − (area − 1)/2` (p and the rounded mean are
/// integers, and `round(s/a) ≥ q ⇔ s + (a − 1)/2 ≥ q·a`). Without signed lanes it is evaluated
/// as `p·area ⊕ k⁺ ≤ sum ⊕ k⁻` with saturating adds, `k⁺ = max(k, 0)`, `k⁻ = max(−k, 0)`:
/// only one of them is non-zero, and a saturated side decides the compare the same way as the
/// exact value because every box sum stays below the lanes' maximum.
#[derive(Clone, Copy)]
struct Compare {
    area: u32,
    kpos: u32,
    kneg: u32,
}

impl Compare {
    fn new(r: usize, c: f64) -> Self {
        let area = ((2 * r + 1) * (2 * r + 1)) as u32;
        if c.is_nan() {
            // No pixel is dark (the comparison with NaN is false).
            return Self {
                area,
                kpos: u32::MAX,
                kneg: 0,
            };
        }
        // |⌈c⌉| beyond 2^32 decides every pixel just as 2^32 does (sums < 2^24).
        let cc = c.ceil().clamp(-4294967296.0, 4294967296.0) as i64;
        let k = cc * area as i64 - (area as i64 - 1) / 2;
        let sat = |v: i64| v.clamp(0, u32::MAX as i64) as u32;
        Self {
            area,
            kpos: sat(k),
            kneg: sat(-k),
        }
    }

    /// The `u16` form (only for radius ≤ [`MAX_R16`], where `p·area` and every sum fit).
    fn narrow(self) -> [u16; 3] {
        let n = |v: u32| v.min(u16::MAX as u32) as u16;
        [self.area as u16, n(self.kpos), n(self.kneg)]
    }
}

crate::cpu::multiversion! {
/// Threshold image rows `y0..y0 + n` into `out` (whole padded rows of `stride`, starting at
/// padded row `y0 + 1`). `cols` is this band's padded column-sum row (`w + 2r`), `sums` its
/// `u32` box-sum row (`w`, wide windows only).
#[allow(clippy::too_many_arguments)]
fn rows(
    img: ImageView<'_>,
    y0: usize,
    n: usize,
    r: usize,
    cmp: Compare,
    rel: Option<(Relative, &mut [u8])>,
    cols: &mut [u16],
    sums: &mut [u32],
    out: &mut [u8],
    stride: usize,
) {
    let mut rel = rel;
    let (w, h) = (img.width(), img.height());
    let last = h - 1;
    let mid = &mut cols[r..r + w];
    mid.fill(0);
    for d in 0..2 * r + 1 {
        let src = img.row((y0 + d).saturating_sub(r).min(last));
        for (s, &p) in mid.iter_mut().zip(src) {
            *s += p as u16;
        }
    }
    for (dy, o) in out.chunks_mut(stride).take(n).enumerate() {
        let y = y0 + dy;
        if dy > 0 {
            let enter = img.row((y + r).min(last));
            let leave = img.row((y - 1).saturating_sub(r));
            slide(&mut cols[r..r + w], enter, leave);
        }
        let (first, end) = (cols[r], cols[r + w - 1]);
        cols[..r].fill(first);
        cols[r + w..].fill(end);
        let (row, o) = (img.row(y), &mut o[1..w + 1]);
        if let Some((q, ext)) = rel.as_mut() {
            if w < LANES || !simd::AVAILABLE || q.rate_q > 256 || r > MAX_R16 {
                contrast_row(img, y, r, q, cols, sums, ext, o);
                continue;
            }
            if dy == 0 || y.is_multiple_of(2) {
                block_constants(img, y, r, q, ext, sums, dy == 0);
            }
            let kk = pairs_as_u16(sums);
            match r {
                0 => contrast_narrow::<0>(cols, row, kk, o),
                1 => contrast_narrow::<1>(cols, row, kk, o),
                2 => contrast_narrow::<2>(cols, row, kk, o),
                3 => contrast_narrow::<3>(cols, row, kk, o),
                4 => contrast_narrow::<4>(cols, row, kk, o),
                5 => contrast_narrow::<5>(cols, row, kk, o),
                6 => contrast_narrow::<6>(cols, row, kk, o),
                _ => contrast_narrow::<7>(cols, row, kk, o),
            }
            continue;
        }
        match r {
            0 => narrow::<0>(cols, row, cmp, o),
            1 => narrow::<1>(cols, row, cmp, o),
            2 => narrow::<2>(cols, row, cmp, o),
            3 => narrow::<3>(cols, row, cmp, o),
            4 => narrow::<4>(cols, row, cmp, o),
            5 => narrow::<5>(cols, row, cmp, o),
            6 => narrow::<6>(cols, row, cmp, o),
            7 => narrow::<7>(cols, row, cmp, o),
            _ => wide(cols, sums, 2 * r + 1, row, cmp, o),
        }
    }
}
}

/// One output row with a relative constant ([`Constant`]), the scalar reference of
/// [`block_constants`] + [`contrast_narrow`] (and the path of wide windows, rows under 16 px
/// and rates above 1): each block's constant from the extrema of the block means around it
/// ([`Constant`]: blocks `bx − k..=bx + k` of block rows `by − k..=by + k`, `k = ⌈r / 2⌉`,
/// clamped), the box sums from the column sums, then `dark ⇔ (p + C)·area ≤ sum + (area − 1)/2`
/// (`p ≤ round(mean) − C`, as the fixed constant's compare) in `u32`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn contrast_row(
    img: ImageView<'_>,
    y: usize,
    r: usize,
    q: &Relative,
    cols: &[u16],
    sums: &mut [u32],
    ext: &mut [u8],
    out: &mut [u8],
) {
    let w = img.width();
    let (k, nb) = (r.div_ceil(2), w.div_ceil(2));
    let pb = nb + 2 * k;
    let (vmin, rest) = ext[..ext_len(w, r)].split_at_mut(pb);
    let (vmax, rest) = rest.split_at_mut(pb);
    let (means, rest) = rest.split_at_mut(pb);
    let (cb, rest) = rest.split_at_mut(pb);
    let tmp = &mut rest[..w];
    let by = (y / 2) as isize;
    vmin.fill(255);
    vmax.fill(0);
    for b in by - k as isize..=by + k as isize {
        block_mean_row(img, b, k, tmp, means);
        for ((lo, hi), &m) in vmin.iter_mut().zip(vmax.iter_mut()).zip(means.iter()) {
            *lo = (*lo).min(m);
            *hi = (*hi).max(m);
        }
    }
    for bx in 0..nb {
        let lo = vmin[bx..=bx + 2 * k].iter().min().copied().unwrap_or(0);
        let hi = vmax[bx..=bx + 2 * k].iter().max().copied().unwrap_or(0);
        cb[bx] = q.at(hi.saturating_sub(lo)) as u8;
    }
    let sums = &mut sums[..w];
    for (s, &c) in sums.iter_mut().zip(&cols[..w]) {
        *s = c as u32;
    }
    for j in 1..2 * r + 1 {
        for (s, &c) in sums.iter_mut().zip(&cols[j..j + w]) {
            *s += c as u32;
        }
    }
    let area = ((2 * r + 1) * (2 * r + 1)) as u32;
    let half = (area - 1) / 2;
    let row = img.row(y);
    for x in 0..w {
        let c = cb[x / 2] as u32;
        out[x] = ((row[x] as u32 + c) * area <= sums[x] + half) as u8;
    }
}

/// The means of the 2×2 blocks of block row `b` (image rows `2b`, `2b + 1`; rows and columns
/// clamped to the image) into `dst[k + bx]`, padded by `k` replicated blocks on each side
/// (`w/2 + 2k` entries, odd widths rounded up). A block mean is `avg(avg(a, c), avg(b, d))`,
/// column by column first, with `avg(u, v) = (u + v + 1) >> 1` (the vector instruction's
/// rounding). `tmp` holds `w` column means.
#[inline(always)]
fn block_mean_row(img: ImageView<'_>, b: isize, k: usize, tmp: &mut [u8], dst: &mut [u8]) {
    let (w, h) = (img.width(), img.height());
    let nb = w.div_ceil(2);
    let avg = |u: u8, v: u8| ((u as u16 + v as u16 + 1) >> 1) as u8;
    let y = 2 * b.clamp(0, h.div_ceil(2) as isize - 1) as usize;
    let (r0, r1) = (&img.row(y)[..w], &img.row((y + 1).min(h - 1))[..w]);
    let tmp = &mut tmp[..w];
    for ((t, &u), &v) in tmp.iter_mut().zip(r0).zip(r1) {
        *t = avg(u, v);
    }
    let d = &mut dst[k..k + nb];
    if !simd::pair_means(tmp, d) {
        for (d, pair) in d.iter_mut().zip(tmp.chunks_exact(2)) {
            *d = avg(pair[0], pair[1]);
        }
    }
    if w % 2 == 1 {
        d[nb - 1] = tmp[w - 1];
    }
    let (first, last) = (dst[k], dst[k + nb - 1]);
    dst[..k].fill(first);
    dst[k + nb..nb + 2 * k].fill(last);
}

/// The relative constant's per-pixel term `C · area` for block row `y / 2` into `kk` (`u16`
/// pairs: entry `bx` holds it for pixels `2bx` and `2bx + 1`), for [`contrast_narrow`]; the
/// same constants as [`contrast_row`]. The block means of the `2k + 1` block rows around it are
/// kept in a ring (slot `b mod (2k + 1)`): on a new block row only the one that entered is
/// computed (all of them when `fresh`, a band's first row). The block extrema along a row are
/// built by doubling: after `⌊log2(2k + 1)⌋` passes `m[i]` is the extremum of `p` blocks (`p`
/// the largest power of two ≤ `2k + 1`), and the window's is that of `m[bx]` and
/// `m[bx + 2k + 1 − p]`. Called on even rows and a band's first; odd rows reuse `kk`.
#[inline(always)]
fn block_constants(
    img: ImageView<'_>,
    y: usize,
    r: usize,
    q: &Relative,
    ext: &mut [u8],
    kk: &mut [u32],
    fresh: bool,
) {
    let w = img.width();
    let (k, nb) = (r.div_ceil(2), w.div_ceil(2));
    let (pb, n) = (nb + 2 * k, 2 * k + 1);
    let (vmin, rest) = ext[..ext_len(w, r)].split_at_mut(pb);
    let (vmax, rest) = rest.split_at_mut(pb);
    let (tmin, rest) = rest.split_at_mut(pb);
    let (tmax, rest) = rest.split_at_mut(pb);
    let (tmp, ring) = rest.split_at_mut(w);
    let by = (y / 2) as isize;
    let slot = |b: isize| b.rem_euclid(n as isize) as usize * pb;
    let first = if fresh {
        by - k as isize
    } else {
        by + k as isize
    };
    for b in first..=by + k as isize {
        let at = slot(b);
        block_mean_row(img, b, k, tmp, &mut ring[at..at + pb]);
    }
    // Column extrema over the ring, 32 columns at a time kept in registers.
    const B: usize = 32;
    if pb < B {
        vmin.copy_from_slice(&ring[..pb]);
        vmax.copy_from_slice(&ring[..pb]);
        for j in 1..n {
            let src = &ring[j * pb..(j + 1) * pb];
            for ((l, h), &v) in vmin.iter_mut().zip(vmax.iter_mut()).zip(src) {
                *l = (*l).min(v);
                *h = (*h).max(v);
            }
        }
    } else {
        let mut x = 0;
        loop {
            // The last block overlaps the one before.
            let x0 = x.min(pb - B);
            let mut lo = [0u8; B];
            lo.copy_from_slice(&ring[x0..x0 + B]);
            let mut hi = lo;
            for j in 1..n {
                let src = &ring[j * pb + x0..j * pb + x0 + B];
                for i in 0..B {
                    lo[i] = lo[i].min(src[i]);
                    hi[i] = hi[i].max(src[i]);
                }
            }
            vmin[x0..x0 + B].copy_from_slice(&lo);
            vmax[x0..x0 + B].copy_from_slice(&hi);
            x += B;
            if x >= pb {
                break;
            }
        }
    }
    let (mut a_min, mut a_max, mut b_min, mut b_max) = (vmin, vmax, tmin, tmax);
    let mut p = 1;
    while 2 * p <= n {
        // b[i] = extremum of a[i], a[i + p]: then b covers 2p blocks (valid below pb − 2p + 1).
        let m = pb + 1 - 2 * p;
        for ((d, &u), &v) in b_min[..m].iter_mut().zip(&a_min[..m]).zip(&a_min[p..]) {
            *d = u.min(v);
        }
        for ((d, &u), &v) in b_max[..m].iter_mut().zip(&a_max[..m]).zip(&a_max[p..]) {
            *d = u.max(v);
        }
        std::mem::swap(&mut a_min, &mut b_min);
        std::mem::swap(&mut a_max, &mut b_max);
        p *= 2;
    }
    let shift = n - p;
    // [`Relative::at`] in `u16` (so that it vectorises): `range · rate_q + 255 ≤ 255 · 256 +
    // 255` with `rate_q ≤ 256` (this path's condition), and `C · area ≤ 255 · 225`.
    let area = ((2 * r + 1) * (2 * r + 1)) as u16;
    let (rate, clo, chi, flat) = (q.rate_q as u16, q.lo as u16, q.hi as u16, q.flat as u16);
    let (lo1, lo2) = (&a_min[..nb], &a_min[shift..shift + nb]);
    let (hi1, hi2) = (&a_max[..nb], &a_max[shift..shift + nb]);
    let kk = &mut kk[..nb];
    for i in 0..nb {
        let range = (hi1[i].max(hi2[i]) - lo1[i].min(lo2[i])) as u16;
        let rel = ((range * rate + 255) >> 8).max(clo).min(chi);
        let c = if range < flat { chi } else { rel };
        // Both halves of the pair: pixels 2i and 2i + 1.
        kk[i] = (c * area) as u32 * 0x1_0001;
    }
}

/// [`contrast_row`] for windows up to 15 px, with the per-pixel terms `kk` from
/// [`block_constants`]: `dark ⇔ p·area ⊕ kk ≤ sum + half` in `u16` lanes (`⊕` saturating,
/// which decides as the exact value does: the right side stays below 2^16), 16 or 32 pixels
/// per instruction ([`simd::contrast_block`], [`simd::contrast_avx2`]). Rows of at least
/// [`LANES`] pixels.
#[inline(always)]
fn contrast_narrow<const R: usize>(cols: &[u16], row: &[u8], kk: &[u16], out: &mut [u8]) {
    let w = row.len();
    let area = ((2 * R + 1) * (2 * R + 1)) as u16;
    let k = [area, (area - 1) / 2];
    #[cfg(target_arch = "x86_64")]
    if w >= 2 * LANES && crate::cpu::x86_64_v3() {
        // SAFETY: the CPU has AVX2.
        unsafe { simd::contrast_avx2::<R>(cols, row, kk, k, out) };
        return;
    }
    let mut x = 0;
    loop {
        let x0 = x.min(w - LANES);
        simd::contrast_block::<R>(
            &cols[x0..x0 + 2 * R + LANES],
            &row[x0..x0 + LANES],
            &kk[x0..x0 + LANES],
            k,
            &mut out[x0..x0 + LANES],
        );
        x += LANES;
        if x >= w {
            break;
        }
    }
}

/// The `u16` view of [`block_constants`]' pairs (entry `x` is pixel `x`'s term).
#[inline(always)]
fn pairs_as_u16(kk: &[u32]) -> &[u16] {
    // SAFETY: the same memory as `kk`, `2 · len` u16 (u16's alignment divides u32's, every bit
    // pattern is a valid u16, and the borrow keeps `kk` alive and unchanged). Both halves of
    // each pair hold the same value, so the byte order does not matter.
    unsafe { std::slice::from_raw_parts(kk.as_ptr() as *const u16, 2 * kk.len()) }
}

/// Move the column sums down one row: `cols[x] += enter[x] − leave[x]` (exact: every
/// column sum is ≥ 0 and < 2^16 before and after).
#[inline(always)]
fn slide(cols: &mut [u16], enter: &[u8], leave: &[u8]) {
    for ((s, &a), &b) in cols.iter_mut().zip(enter).zip(leave) {
        *s = s.wrapping_add(a as u16).wrapping_sub(b as u16);
    }
}

/// Lanes per block of the narrow horizontal pass.
const LANES: usize = 16;

/// Horizontal box of `2R + 1` column sums and the compare, all in `u16`, in blocks of
/// [`LANES`] pixels (the last block overlaps the one before; rows narrower than a block go
/// through [`narrow_scalar`]). `cols` holds `w + 2R` padded column sums.
#[inline(always)]
fn narrow<const R: usize>(cols: &[u16], row: &[u8], cmp: Compare, out: &mut [u8]) {
    let w = row.len();
    if w < LANES || !simd::AVAILABLE {
        narrow_scalar::<R>(cols, row, cmp, out);
        return;
    }
    let k = cmp.narrow();
    #[cfg(target_arch = "x86_64")]
    if w >= 2 * LANES && crate::cpu::x86_64_v3() {
        // SAFETY: the CPU has AVX2.
        unsafe { simd::narrow_avx2::<R>(cols, row, k, out) };
        return;
    }
    let mut x = 0;
    loop {
        let x0 = x.min(w - LANES);
        simd::block::<R>(
            &cols[x0..x0 + 2 * R + LANES],
            &row[x0..x0 + LANES],
            k,
            &mut out[x0..x0 + LANES],
        );
        x += LANES;
        if x >= w {
            break;
        }
    }
}

/// Scalar reference of [`narrow`] (and its path for narrow rows and targets without SIMD).
fn narrow_scalar<const R: usize>(cols: &[u16], row: &[u8], cmp: Compare, out: &mut [u8]) {
    let [area, kpos, kneg] = cmp.narrow();
    for (x, (o, &p)) in out.iter_mut().zip(row).enumerate() {
        let s = cols[x..x + 2 * R + 1]
            .iter()
            .fold(0u16, |a, &v| a.wrapping_add(v));
        *o = ((p as u16 * area).saturating_add(kpos) <= s.saturating_add(kneg)) as u8;
    }
}

/// Explicit SIMD for one block of [`narrow`]: LLVM vectorises the sums but scalarises the
/// byte output of the compare, so it is written out. SSE2 on x86_64 and NEON on aarch64 are
/// part of those targets' baselines (chosen at compile time); elsewhere the scalar path runs.
mod simd {
    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    use super::LANES;

    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    pub const AVAILABLE: bool = true;
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub const AVAILABLE: bool = false;

    /// `out[i] = 1` when `row[i]·area ⊕ kpos ≤ (Σ_{j ≤ 2R} cols[i + j]) ⊕ kneg` for the
    /// [`LANES`] pixels of the block (`⊕` = saturating add; `cols` holds `2R + LANES` sums).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub fn block<const R: usize>(cols: &[u16], row: &[u8], k: [u16; 3], out: &mut [u8]) {
        use std::arch::x86_64::*;
        assert!(cols.len() >= 2 * R + LANES && row.len() >= LANES && out.len() >= LANES);
        // SAFETY: SSE2 is always available on x86_64; the loads read cols[j..j + 16] for
        // j ≤ 2R and row[..16], the store writes out[..16], all in bounds by the assert.
        unsafe {
            let c = cols.as_ptr();
            let mut lo = _mm_loadu_si128(c as *const __m128i);
            let mut hi = _mm_loadu_si128(c.add(8) as *const __m128i);
            for j in 1..2 * R + 1 {
                lo = _mm_add_epi16(lo, _mm_loadu_si128(c.add(j) as *const __m128i));
                hi = _mm_add_epi16(hi, _mm_loadu_si128(c.add(j + 8) as *const __m128i));
            }
            let [area, kpos, kneg] = k.map(|v| _mm_set1_epi16(v as i16));
            let z = _mm_setzero_si128();
            let px = _mm_loadu_si128(row.as_ptr() as *const __m128i);
            let dark = |p: __m128i, s: __m128i| {
                let a = _mm_adds_epu16(_mm_mullo_epi16(p, area), kpos);
                let b = _mm_adds_epu16(s, kneg);
                _mm_cmpeq_epi16(_mm_subs_epu16(a, b), z)
            };
            let dl = dark(_mm_unpacklo_epi8(px, z), lo);
            let dh = dark(_mm_unpackhi_epi8(px, z), hi);
            let res = _mm_and_si128(_mm_packs_epi16(dl, dh), _mm_set1_epi8(1));
            _mm_storeu_si128(out.as_mut_ptr() as *mut __m128i, res);
        }
    }

    /// [`super::narrow`] 32 pixels at a time with AVX2 (the same lane arithmetic as
    /// [`block`], twice as wide); rows of at least 32 pixels.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub fn narrow_avx2<const R: usize>(cols: &[u16], row: &[u8], k: [u16; 3], out: &mut [u8]) {
        use std::arch::x86_64::*;
        const L: usize = 2 * LANES;
        let w = row.len();
        assert!(w >= L && out.len() >= w && cols.len() >= w + 2 * R);
        let [area, kpos, kneg] = k.map(|v| _mm256_set1_epi16(v as i16));
        let (z, one) = (_mm256_setzero_si256(), _mm256_set1_epi8(1));
        let mut x = 0;
        loop {
            // The last block overlaps the one before.
            let x0 = x.min(w - L);
            // SAFETY: the loads read cols[x0 + j..x0 + j + 32] for j ≤ 2R and row[x0..x0 + 32],
            // the store writes out[x0..x0 + 32]; x0 + 32 ≤ w, all in bounds by the assert.
            unsafe {
                let c = cols.as_ptr().add(x0);
                let mut lo = _mm256_loadu_si256(c as *const __m256i);
                let mut hi = _mm256_loadu_si256(c.add(16) as *const __m256i);
                for j in 1..2 * R + 1 {
                    lo = _mm256_add_epi16(lo, _mm256_loadu_si256(c.add(j) as *const __m256i));
                    hi = _mm256_add_epi16(hi, _mm256_loadu_si256(c.add(j + 16) as *const __m256i));
                }
                let px = row.as_ptr().add(x0);
                let pl = _mm256_cvtepu8_epi16(_mm_loadu_si128(px as *const __m128i));
                let ph = _mm256_cvtepu8_epi16(_mm_loadu_si128(px.add(16) as *const __m128i));
                let dark = |p: __m256i, s: __m256i| {
                    let a = _mm256_adds_epu16(_mm256_mullo_epi16(p, area), kpos);
                    let b = _mm256_adds_epu16(s, kneg);
                    _mm256_cmpeq_epi16(_mm256_subs_epu16(a, b), z)
                };
                // packs works per 128-bit lane: put the quarters back in order.
                let packed = _mm256_packs_epi16(dark(pl, lo), dark(ph, hi));
                let res = _mm256_and_si256(_mm256_permute4x64_epi64::<0b11_01_10_00>(packed), one);
                _mm256_storeu_si256(out.as_mut_ptr().add(x0) as *mut __m256i, res);
            }
            x += L;
            if x >= w {
                break;
            }
        }
    }

    #[cfg(target_arch = "aarch64")]
    #[inline(always)]
    pub fn block<const R: usize>(cols: &[u16], row: &[u8], k: [u16; 3], out: &mut [u8]) {
        use std::arch::aarch64::*;
        assert!(cols.len() >= 2 * R + LANES && row.len() >= LANES && out.len() >= LANES);
        // SAFETY: NEON is part of the aarch64 baseline; the loads read cols[j..j + 16] for
        // j ≤ 2R and row[..16], the store writes out[..16], all in bounds by the assert.
        unsafe {
            let c = cols.as_ptr();
            let mut lo = vld1q_u16(c);
            let mut hi = vld1q_u16(c.add(8));
            for j in 1..2 * R + 1 {
                lo = vaddq_u16(lo, vld1q_u16(c.add(j)));
                hi = vaddq_u16(hi, vld1q_u16(c.add(j + 8)));
            }
            let [area, kpos, kneg] = k.map(|v| vdupq_n_u16(v));
            let px = vld1q_u8(row.as_ptr());
            let dark = |p: uint16x8_t, s: uint16x8_t| {
                vcleq_u16(vqaddq_u16(vmulq_u16(p, area), kpos), vqaddq_u16(s, kneg))
            };
            let dl = dark(vmovl_u8(vget_low_u8(px)), lo);
            let dh = dark(vmovl_high_u8(px), hi);
            let res = vandq_u8(vcombine_u8(vmovn_u16(dl), vmovn_u16(dh)), vdupq_n_u8(1));
            vst1q_u8(out.as_mut_ptr(), res);
        }
    }

    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub fn block<const R: usize>(_cols: &[u16], _row: &[u8], _k: [u16; 3], _out: &mut [u8]) {}

    /// `d[i] = avg(t[2i], t[2i + 1])` (`avg(u, v) = (u + v + 1) >> 1`) for the `t.len() / 2`
    /// pairs, 16 at a time (LLVM leaves this stride-2 loop scalar); the last 16 overlap the
    /// ones before. Returns false, writing nothing, for fewer than 16 pairs or without SIMD.
    #[inline(always)]
    pub fn pair_means(t: &[u8], d: &mut [u8]) -> bool {
        let n = (t.len() / 2).min(d.len());
        if n < LANES_OR_MAX {
            return false;
        }
        let mut i = 0;
        loop {
            let i0 = i.min(n - 16);
            pair_block(&t[2 * i0..2 * i0 + 32], &mut d[i0..i0 + 16]);
            i += 16;
            if i >= n {
                break;
            }
        }
        true
    }

    #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
    const LANES_OR_MAX: usize = 16;
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    const LANES_OR_MAX: usize = usize::MAX;

    /// One block of [`pair_means`]: 32 bytes in, 16 means out.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn pair_block(t: &[u8], d: &mut [u8]) {
        use std::arch::x86_64::*;
        assert!(t.len() >= 32 && d.len() >= 16);
        // SAFETY: SSE2 is always available on x86_64; the loads read t[..32], the store writes
        // d[..16], in bounds by the assert.
        unsafe {
            let mask = _mm_set1_epi16(0xff);
            // Each 16-bit lane holds a pair (even byte low): average it with its high byte.
            let m = |x: __m128i| _mm_and_si128(_mm_avg_epu8(x, _mm_srli_epi16::<8>(x)), mask);
            let a = _mm_loadu_si128(t.as_ptr() as *const __m128i);
            let b = _mm_loadu_si128(t.as_ptr().add(16) as *const __m128i);
            _mm_storeu_si128(d.as_mut_ptr() as *mut __m128i, _mm_packus_epi16(m(a), m(b)));
        }
    }

    #[cfg(target_arch = "aarch64")]
    #[inline(always)]
    fn pair_block(t: &[u8], d: &mut [u8]) {
        use std::arch::aarch64::*;
        assert!(t.len() >= 32 && d.len() >= 16);
        // SAFETY: NEON is part of the aarch64 baseline; the load reads t[..32] (deinterleaved
        // into even and odd bytes), the store writes d[..16], in bounds by the assert.
        unsafe {
            let p = vld2q_u8(t.as_ptr());
            vst1q_u8(d.as_mut_ptr(), vrhaddq_u8(p.0, p.1));
        }
    }

    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    fn pair_block(_t: &[u8], _d: &mut [u8]) {}

    /// `out[i] = 1` when `row[i]·area ⊕ kk[i] ≤ (Σ_{j ≤ 2R} cols[i + j]) + half` for the
    /// [`LANES`] pixels of the block (`⊕` saturating; `k = [area, half]`, `cols` holds
    /// `2R + LANES` sums, `kk` the relative constant's terms, see [`super::contrast_narrow`]).
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub fn contrast_block<const R: usize>(
        cols: &[u16],
        row: &[u8],
        kk: &[u16],
        k: [u16; 2],
        out: &mut [u8],
    ) {
        use std::arch::x86_64::*;
        assert!(cols.len() >= 2 * R + LANES && row.len() >= LANES && out.len() >= LANES);
        assert!(kk.len() >= LANES);
        // SAFETY: SSE2 is always available on x86_64; the loads read cols[j..j + 16] for
        // j ≤ 2R, row[..16] and kk[..16], the store writes out[..16], all in bounds by the
        // asserts.
        unsafe {
            let c = cols.as_ptr();
            let mut lo = _mm_loadu_si128(c as *const __m128i);
            let mut hi = _mm_loadu_si128(c.add(8) as *const __m128i);
            for j in 1..2 * R + 1 {
                lo = _mm_add_epi16(lo, _mm_loadu_si128(c.add(j) as *const __m128i));
                hi = _mm_add_epi16(hi, _mm_loadu_si128(c.add(j + 8) as *const __m128i));
            }
            let [area, half] = k.map(|v| _mm_set1_epi16(v as i16));
            let z = _mm_setzero_si128();
            let px = _mm_loadu_si128(row.as_ptr() as *const __m128i);
            let kl = _mm_loadu_si128(kk.as_ptr() as *const __m128i);
            let kh = _mm_loadu_si128(kk.as_ptr().add(8) as *const __m128i);
            let dark = |p: __m128i, kv: __m128i, s: __m128i| {
                let a = _mm_adds_epu16(_mm_mullo_epi16(p, area), kv);
                let b = _mm_adds_epu16(s, half);
                _mm_cmpeq_epi16(_mm_subs_epu16(a, b), z)
            };
            let dl = dark(_mm_unpacklo_epi8(px, z), kl, lo);
            let dh = dark(_mm_unpackhi_epi8(px, z), kh, hi);
            let res = _mm_and_si128(_mm_packs_epi16(dl, dh), _mm_set1_epi8(1));
            _mm_storeu_si128(out.as_mut_ptr() as *mut __m128i, res);
        }
    }

    /// [`contrast_block`] over a whole row, 32 pixels at a time with AVX2 (the last block
    /// overlaps the one before); rows of at least 32 pixels, `cols` of `w + 2R` sums, `kk` of
    /// at least `w` terms.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub fn contrast_avx2<const R: usize>(
        cols: &[u16],
        row: &[u8],
        kk: &[u16],
        k: [u16; 2],
        out: &mut [u8],
    ) {
        use std::arch::x86_64::*;
        const L: usize = 2 * LANES;
        let w = row.len();
        assert!(w >= L && out.len() >= w && cols.len() >= w + 2 * R && kk.len() >= w);
        let [area, half] = k.map(|v| _mm256_set1_epi16(v as i16));
        let (z, one) = (_mm256_setzero_si256(), _mm256_set1_epi8(1));
        let mut x = 0;
        loop {
            let x0 = x.min(w - L);
            // SAFETY: the loads read cols[x0 + j..x0 + j + 32] for j ≤ 2R, row[x0..x0 + 32] and
            // kk[x0..x0 + 32], the store writes out[x0..x0 + 32]; x0 + 32 ≤ w, all in bounds
            // by the assert.
            unsafe {
                let c = cols.as_ptr().add(x0);
                let mut lo = _mm256_loadu_si256(c as *const __m256i);
                let mut hi = _mm256_loadu_si256(c.add(16) as *const __m256i);
                for j in 1..2 * R + 1 {
                    lo = _mm256_add_epi16(lo, _mm256_loadu_si256(c.add(j) as *const __m256i));
                    hi = _mm256_add_epi16(hi, _mm256_loadu_si256(c.add(j + 16) as *const __m256i));
                }
                let px = row.as_ptr().add(x0);
                let pl = _mm256_cvtepu8_epi16(_mm_loadu_si128(px as *const __m128i));
                let ph = _mm256_cvtepu8_epi16(_mm_loadu_si128(px.add(16) as *const __m128i));
                let kp = kk.as_ptr().add(x0);
                let kl = _mm256_loadu_si256(kp as *const __m256i);
                let kh = _mm256_loadu_si256(kp.add(16) as *const __m256i);
                let dark = |p: __m256i, kv: __m256i, s: __m256i| {
                    let a = _mm256_adds_epu16(_mm256_mullo_epi16(p, area), kv);
                    let b = _mm256_adds_epu16(s, half);
                    _mm256_cmpeq_epi16(_mm256_subs_epu16(a, b), z)
                };
                // packs works per 128-bit lane: put the quarters back in order.
                let packed = _mm256_packs_epi16(dark(pl, kl, lo), dark(ph, kh, hi));
                let res = _mm256_and_si256(_mm256_permute4x64_epi64::<0b11_01_10_00>(packed), one);
                _mm256_storeu_si256(out.as_mut_ptr().add(x0) as *mut __m256i, res);
            }
            x += L;
            if x >= w {
                break;
            }
        }
    }

    #[cfg(target_arch = "aarch64")]
    #[inline(always)]
    pub fn contrast_block<const R: usize>(
        cols: &[u16],
        row: &[u8],
        kk: &[u16],
        k: [u16; 2],
        out: &mut [u8],
    ) {
        use std::arch::aarch64::*;
        assert!(cols.len() >= 2 * R + LANES && row.len() >= LANES && out.len() >= LANES);
        assert!(kk.len() >= LANES);
        // SAFETY: NEON is part of the aarch64 baseline; the loads read cols[j..j + 16] for
        // j ≤ 2R, row[..16] and kk[..16], the store writes out[..16], all in bounds by the
        // asserts.
        unsafe {
            let c = cols.as_ptr();
            let mut lo = vld1q_u16(c);
            let mut hi = vld1q_u16(c.add(8));
            for j in 1..2 * R + 1 {
                lo = vaddq_u16(lo, vld1q_u16(c.add(j)));
                hi = vaddq_u16(hi, vld1q_u16(c.add(j + 8)));
            }
            let [area, half] = k.map(|v| vdupq_n_u16(v));
            let px = vld1q_u8(row.as_ptr());
            let (kl, kh) = (vld1q_u16(kk.as_ptr()), vld1q_u16(kk.as_ptr().add(8)));
            let dark = |p: uint16x8_t, kv: uint16x8_t, s: uint16x8_t| {
                vcleq_u16(vqaddq_u16(vmulq_u16(p, area), kv), vqaddq_u16(s, half))
            };
            let dl = dark(vmovl_u8(vget_low_u8(px)), kl, lo);
            let dh = dark(vmovl_high_u8(px), kh, hi);
            let res = vandq_u8(vcombine_u8(vmovn_u16(dl), vmovn_u16(dh)), vdupq_n_u8(1));
            vst1q_u8(out.as_mut_ptr(), res);
        }
    }

    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub fn contrast_block<const R: usize>(
        _cols: &[u16],
        _row: &[u8],
        _kk: &[u16],
        _k: [u16; 2],
        _out: &mut [u8],
    ) {
    }
}

/// Horizontal box of `win` column sums in `u32` (four interleaved running sums over the
/// quarters of the row, so the adds do not wait on each other), then the compare in `f32`
/// lanes: every sum and `p·area` is below 2^24, so they are exact, and a rounded `k` or
/// `p·area + k` beyond ±2^24 still lands on the same side of every sum.
#[inline(always)]
fn wide(cols: &[u16], sums: &mut [u32], win: usize, row: &[u8], cmp: Compare, out: &mut [u8]) {
    let w = row.len();
    let sums = &mut sums[..w];
    let q = w.div_ceil(4);
    // Chain k covers x in [k q, k q + len); at x it adds cols[x + win − 1] and drops cols[x − 1].
    let mut chains = sums.chunks_mut(q).enumerate().map(|(k, dst)| {
        let x0 = k * q;
        let acc = cols[x0..x0 + win].iter().map(|&v| v as u32).sum::<u32>();
        dst[0] = acc;
        let n = dst.len();
        (
            acc,
            &cols[x0 + win..x0 + win - 1 + n],
            &cols[x0..x0 + n - 1],
            &mut dst[1..],
        )
    });
    let mut c: [_; 4] = std::array::from_fn(|_| chains.next());
    if let [Some(a), Some(b), Some(c), Some(d)] = &mut c {
        // The first three chains are `q` long, the last one at most: run them side by side.
        let n = d.3.len();
        for i in 0..n {
            for ch in [&mut *a, &mut *b, &mut *c, &mut *d] {
                ch.0 = ch.0 + ch.1[i] as u32 - ch.2[i] as u32;
                ch.3[i] = ch.0;
            }
        }
        for ch in [&mut *a, &mut *b, &mut *c] {
            for i in n..ch.3.len() {
                ch.0 = ch.0 + ch.1[i] as u32 - ch.2[i] as u32;
                ch.3[i] = ch.0;
            }
        }
    } else {
        for (acc, add, sub, dst) in c.iter_mut().flatten() {
            for ((d, &a), &s) in dst.iter_mut().zip(add.iter()).zip(sub.iter()) {
                *acc = *acc + a as u32 - s as u32;
                *d = *acc;
            }
        }
    }
    let area = cmp.area as f32;
    let k = (cmp.kpos as i64 - cmp.kneg as i64) as f32;
    for ((o, &p), &s) in out.iter_mut().zip(row).zip(sums.iter()) {
        *o = (p as f32 * area + k <= s as i32 as f32) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    fn lcg(seed: &mut u64) -> u8 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 33) as u8
    }

    /// Direct definition: mean over the clamped box, dark when `p <= mean - c`.
    fn naive(img: &GrayImage, win: usize, c: f64) -> Vec<u8> {
        let (w, h) = (img.width() as isize, img.height() as isize);
        let r = (win / 2) as isize;
        let mut out = vec![];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0i64;
                for dy in -r..=r {
                    for dx in -r..=r {
                        s += img.at(
                            (x + dx).clamp(0, w - 1) as usize,
                            (y + dy).clamp(0, h - 1) as usize,
                        ) as i64;
                    }
                }
                let area = (win * win) as i64;
                let p = img.at(x as usize, y as usize) as f64;
                let mean = ((s + (area - 1) / 2) / area) as f64;
                out.push((p <= mean - c) as u8);
            }
        }
        out
    }

    /// Input pixels of a binary image, row by row (the frame stripped), after checking that the
    /// frame is all zeros.
    fn interior(b: &BinaryImage<'_>) -> Vec<u8> {
        let (w, h, st) = (b.width, b.height, b.stride);
        let frame_ok = (0..st).all(|x| b.data[x] == 0 && b.data[(h + 1) * st + x] == 0)
            && (0..h + 2).all(|y| b.data[y * st] == 0 && b.data[y * st + w + 1] == 0);
        assert!(frame_ok, "frame not zero");
        (0..h)
            .flat_map(|y| b.data[(y + 1) * st + 1..(y + 1) * st + 1 + w].to_vec())
            .collect()
    }

    #[test]
    fn matches_direct_definition_and_threads_agree() {
        let mut seed = 99;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        // One reused pair of stages across sizes and windows, as the detector uses them.
        let mut t = Threshold::default();
        let mut t2 = Threshold::default();
        let sizes = [
            (37, 23),
            (1, 1),
            (1, 9),
            (9, 1),
            (16, 3),
            (17, 6),
            (40, 2),
            (15, 15),
        ];
        for (w, h) in sizes {
            let data: Vec<u8> = (0..w * h).map(|_| lcg(&mut seed)).collect();
            let img = GrayImage::from_vec(w, h, data).unwrap();
            let v = img.view().unwrap();
            let wins: &[usize] = if w * h > 400 {
                &[1, 3, 5, 7, 9, 11, 13, 15, 17, 23, 31, 45]
            } else {
                &[1, 3, 5, 9, 13, 15, 17, 31, 255]
            };
            for &win in wins {
                for c in [7.0, -3.0, 0.0, 7.5, -0.5, 300.0, -300.0] {
                    let want = naive(&img, win, c);
                    t.prepare(v, 23);
                    let got = interior(&t.run(v, win, c, None));
                    assert_eq!(got, want, "{w}x{h} win {win} c {c}");
                    t2.prepare(v, 23);
                    let got2 = interior(&t2.run(v, win, c, Some(&pool)));
                    assert_eq!(got2, want, "threads, {w}x{h} win {win} c {c}");
                }
            }
        }
    }

    /// Direct definition of the relative constant: the range of the 2×2 block means within
    /// `k = ⌈r / 2⌉` blocks of the pixel's block, its constant, dark when
    /// `p <= round(mean) - C`.
    fn naive_relative(img: &GrayImage, win: usize, c: &Constant) -> Vec<u8> {
        let q = c.relative().unwrap();
        let (w, h) = (img.width() as isize, img.height() as isize);
        let r = (win / 2) as isize;
        let mut out = vec![];
        for y in 0..h {
            for x in 0..w {
                let at = |x: isize, y: isize| {
                    img.at(x.clamp(0, w - 1) as usize, y.clamp(0, h - 1) as usize) as u16
                };
                let mut s = 0i64;
                for dy in -r..=r {
                    for dx in -r..=r {
                        s += at(x + dx, y + dy) as i64;
                    }
                }
                // The means of the blocks within k blocks of the pixel's own.
                let avg = |u: u16, v: u16| (u + v + 1) >> 1;
                let (k, nbx, nby) = ((r + 1) / 2, (w + 1) / 2, (h + 1) / 2);
                let (mut lo, mut hi) = (255u8, 0u8);
                for dby in -k..=k {
                    for dbx in -k..=k {
                        let bx = (x / 2 + dbx).clamp(0, nbx - 1) * 2;
                        let by = (y / 2 + dby).clamp(0, nby - 1) * 2;
                        let left = avg(at(bx, by), at(bx, by + 1));
                        let right = avg(at(bx + 1, by), at(bx + 1, by + 1));
                        let m = avg(left, right) as u8;
                        lo = lo.min(m);
                        hi = hi.max(m);
                    }
                }
                let area = (win * win) as i64;
                let mean = (s + (area - 1) / 2) / area;
                let cc = q.at(hi - lo) as i64;
                let p = img.at(x as usize, y as usize) as i64;
                out.push((p <= mean - cc) as u8);
            }
        }
        out
    }

    #[test]
    fn relative_constant_matches_direct_definition() {
        let mut seed = 17;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let mut t = Threshold::default();
        // 40x21 with three threads: bands of 7 rows, starting on odd rows.
        for (w, h) in [
            (37, 23),
            (1, 1),
            (9, 1),
            (1, 9),
            (40, 17),
            (40, 21),
            (2, 2),
            (3, 5),
        ] {
            // Low-contrast noise around 100 with a few strong steps.
            let data: Vec<u8> = (0..w * h)
                .map(|i| {
                    let n = lcg(&mut seed) % 24;
                    if (i % w) * 3 < w {
                        60 + n
                    } else {
                        100 + n
                    }
                })
                .collect();
            let img = GrayImage::from_vec(w, h, data).unwrap();
            let v = img.view().unwrap();
            for win in [3, 5, 11, 17, 31] {
                for (rate, min) in [(0.1, 3.0), (0.25, 0.0), (1.0, 2.5), (0.05, 9.0), (0.5, 7.0)] {
                    let c = Constant {
                        c: 7.0,
                        rate,
                        min,
                        flat: 12.0 * rate,
                    };
                    let want = naive_relative(&img, win, &c);
                    let got = interior(&t.run_with(v, win, &c, None));
                    assert_eq!(got, want, "{w}x{h} win {win} rate {rate} min {min}");
                    let got = interior(&t.run_with(v, win, &c, Some(&pool)));
                    assert_eq!(got, want, "threads {w}x{h} win {win} rate {rate}");
                }
                // A zero rate is the fixed constant.
                let c = Constant {
                    c: 7.0,
                    rate: 0.0,
                    min: 3.0,
                    flat: 0.0,
                };
                assert_eq!(
                    interior(&t.run_with(v, win, &c, None)),
                    naive(&img, win, 7.0)
                );
            }
        }
    }

    /// The vectorised relative rows ([`contrast_narrow`]: SSE2 blocks for rows of 16–31 px,
    /// AVX2 from 32 on this target's CPUs with it, NEON on aarch64) against the direct
    /// definition, for every narrow radius, rows whose last block overlaps, the rate bound of
    /// the `u16` lanes (1) and beyond it (the scalar row), flat ranges up to 256 and a minimum
    /// above the constant.
    #[test]
    fn relative_simd_rows_equal_direct_definition() {
        let mut seed = 41;
        let mut t = Threshold::default();
        for (w, h) in [16usize, 17, 31, 32, 33, 50, 64, 65, 97]
            .into_iter()
            .flat_map(|w| [(w, 7), (w, 8)])
        {
            // Flat noise, a faint step and a strong one, so every branch of C(range) is taken.
            let data: Vec<u8> = (0..w * h)
                .map(|i| {
                    let (x, n) = (i % w, lcg(&mut seed));
                    match (x * 5 / w, n % 7) {
                        (0, _) => 120 + n % 6,
                        (1, _) => 150 + n % 30,
                        (2, 0) => n,
                        (2, _) => 200 + n % 20,
                        _ => 30 + n % 60,
                    }
                })
                .collect();
            let img = GrayImage::from_vec(w, h, data).unwrap();
            let v = img.view().unwrap();
            for win in [1, 3, 5, 7, 9, 11, 13, 15] {
                for (c, rate, min, flat) in [
                    (7.0, 0.05, 2.0, 15.0),
                    (7.0, 1.0, 0.0, 0.0),
                    (255.0, 1.0, 0.0, 256.0),
                    (7.0, 0.3, 9.0, 3.0),
                    (20.5, 0.11, 1.5, 40.0),
                    (0.0, 0.05, 0.0, 10.0),
                    (7.0, 1.5, 2.0, 15.0),
                ] {
                    let c = Constant { c, rate, min, flat };
                    let want = naive_relative(&img, win, &c);
                    let got = interior(&t.run_with(v, win, &c, None));
                    assert_eq!(got, want, "{w}x{h} win {win} {c:?}");
                }
            }
        }
    }

    #[test]
    fn out_of_range_constants_decide_every_pixel() {
        let mut seed = 5;
        let (w, h) = (21, 8);
        let data: Vec<u8> = (0..w * h).map(|_| lcg(&mut seed)).collect();
        let img = GrayImage::from_vec(w, h, data).unwrap();
        let mut t = Threshold::default();
        for win in [3, 15, 17, 101] {
            let v = img.view().unwrap();
            for (c, dark) in [
                (f64::NAN, 0),
                (f64::INFINITY, 0),
                (1e12, 0),
                (256.0, 0),
                (f64::NEG_INFINITY, 1),
                (-1e12, 1),
                (-256.0, 1),
            ] {
                let got = interior(&t.run(v, win, c, None));
                assert!(got.iter().all(|&b| b == dark), "win {win} c {c}");
            }
        }
    }

    #[test]
    fn simd_rows_equal_scalar() {
        fn check<const R: usize>(seed: &mut u64) {
            for w in [16usize, 17, 31, 32, 33, 50, 64, 65, 97] {
                let cols: Vec<u16> = (0..w + 2 * R)
                    .map(|_| (lcg(seed) as u16) << 8 | lcg(seed) as u16)
                    .map(|v| v % ((2 * R as u16 + 1) * 255 + 1))
                    .collect();
                let row: Vec<u8> = (0..w).map(|_| lcg(seed)).collect();
                for c in [-300.0, -7.0, 0.0, 3.5, 7.0, 60.0, 300.0] {
                    let cmp = Compare::new(R, c);
                    let (mut a, mut b) = (vec![9; w], vec![7; w]);
                    narrow::<R>(&cols, &row, cmp, &mut a);
                    narrow_scalar::<R>(&cols, &row, cmp, &mut b);
                    assert_eq!(a, b, "R {R} w {w} c {c}");
                }
            }
        }
        let mut seed = 3;
        check::<0>(&mut seed);
        check::<1>(&mut seed);
        check::<2>(&mut seed);
        check::<3>(&mut seed);
        check::<4>(&mut seed);
        check::<5>(&mut seed);
        check::<6>(&mut seed);
        check::<7>(&mut seed);
    }
}
