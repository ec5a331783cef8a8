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
/// with the max and min over the pixel's own window, so a window that sees a strong edge keeps
/// `c` and only one whose whole content is low in contrast gets a lower constant; a window
/// below `flat` (noise) keeps `c` too. It has to be
/// the window itself: tiles of 16–32 px (AprilTag's tile extrema) almost always reach the edge
/// of the sheet a marker is printed on (one cell of quiet zone away) and keep `c`, which was
/// measured to change nothing on the faint prints.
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

/// Length of one band's window-extrema buffer: four padded rows (column extrema, then the
/// row extrema: ping-ponged by [`contrast_narrow`], one row each in [`contrast_row`]).
fn ext_len(w: usize, r: usize) -> usize {
    4 * (w + 2 * r)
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
            if w < LANES || !simd::AVAILABLE || q.rate_q > 256 {
                contrast_row(img, y, r, q, cols, sums, ext, o);
                continue;
            }
            match r {
                0 => contrast_narrow::<0>(img, y, q, cols, ext, o),
                1 => contrast_narrow::<1>(img, y, q, cols, ext, o),
                2 => contrast_narrow::<2>(img, y, q, cols, ext, o),
                3 => contrast_narrow::<3>(img, y, q, cols, ext, o),
                4 => contrast_narrow::<4>(img, y, q, cols, ext, o),
                5 => contrast_narrow::<5>(img, y, q, cols, ext, o),
                6 => contrast_narrow::<6>(img, y, q, cols, ext, o),
                7 => contrast_narrow::<7>(img, y, q, cols, ext, o),
                _ => contrast_row(img, y, r, q, cols, sums, ext, o),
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

/// One output row with a relative constant ([`Constant`]): the extrema of every pixel's
/// window (column extrema over the window's rows, then row extrema over its columns, both
/// element-wise over whole rows so they vectorise), the box sums from the column sums, then
/// `dark ⇔ (p + C(range))·area ≤ sum + (area − 1)/2` (`p ≤ round(mean) − C`, as the fixed
/// constant's compare) in `u32`.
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
    let pw = w + 2 * r;
    let (vmin, rest) = ext[..ext_len(w, r)].split_at_mut(pw);
    let (vmax, rest) = rest.split_at_mut(pw);
    let (hmin, rest) = rest.split_at_mut(w);
    let hmax = &mut rest[..w];
    column_extrema(img, y, r, vmin, vmax);
    hmin.copy_from_slice(&vmin[..w]);
    hmax.copy_from_slice(&vmax[..w]);
    let sums = &mut sums[..w];
    for (s, &c) in sums.iter_mut().zip(&cols[..w]) {
        *s = c as u32;
    }
    for j in 1..2 * r + 1 {
        for (lo, &v) in hmin.iter_mut().zip(&vmin[j..j + w]) {
            *lo = (*lo).min(v);
        }
        for (hi, &v) in hmax.iter_mut().zip(&vmax[j..j + w]) {
            *hi = (*hi).max(v);
        }
        for (s, &c) in sums.iter_mut().zip(&cols[j..j + w]) {
            *s += c as u32;
        }
    }
    let area = ((2 * r + 1) * (2 * r + 1)) as u32;
    let half = (area - 1) / 2;
    let row = img.row(y);
    // Indexed over equal-length slices so that LLVM vectorises it.
    let (out, row, hmin, hmax) = (&mut out[..w], &row[..w], &hmin[..w], &hmax[..w]);
    for x in 0..w {
        let c = q.at(hmax[x] - hmin[x]);
        out[x] = ((row[x] as u32 + c) * area <= sums[x] + half) as u8;
    }
}

/// The extrema of each column over the rows of row `y`'s window (`vmin`, `vmax`: `w + 2r`
/// entries, the image's columns at `r..r + w`, padded by `r` replicated ones on each side).
#[inline(always)]
fn column_extrema(img: ImageView<'_>, y: usize, r: usize, vmin: &mut [u8], vmax: &mut [u8]) {
    let (w, h) = (img.width(), img.height());
    // Rows outside the image repeat the edge row: they change no extremum.
    let (top, bot) = (y.saturating_sub(r), (y + r).min(h - 1));
    let (lo, hi) = (&mut vmin[r..r + w], &mut vmax[r..r + w]);
    lo.copy_from_slice(img.row(top));
    hi.copy_from_slice(img.row(top));
    for yy in top + 1..=bot {
        let src = &img.row(yy)[..w];
        for ((lo, hi), &p) in lo.iter_mut().zip(hi.iter_mut()).zip(src) {
            *lo = (*lo).min(p);
            *hi = (*hi).max(p);
        }
    }
    let (a, b) = (vmin[r], vmin[r + w - 1]);
    vmin[..r].fill(a);
    vmin[r + w..].fill(b);
    let (a, b) = (vmax[r], vmax[r + w - 1]);
    vmax[..r].fill(a);
    vmax[r + w..].fill(b);
}

/// [`contrast_row`] for windows up to 15 px and rates up to 1, where every quantity of the
/// compare fits `u16` lanes (box sums < 2^16, `range · rate_q + 255 ≤ 255 · 256 + 255`,
/// `C · area ≤ 255 · 225`): the same result, computed for 16 or 32 pixels per instruction
/// ([`simd::contrast_block`], [`simd::contrast_avx2`]). The row extrema are built by doubling
/// instead of `2r` shifted passes: after `⌊log2(2r + 1)⌋` passes `m[i]` is the extremum of
/// `p` consecutive column extrema (`p` the largest power of two ≤ `2r + 1`), and the window's
/// is that of `m[x]` and `m[x + 2r + 1 − p]`. `rows` takes this path for the default
/// windows (5 at full resolution, 11 at half), which is what makes the relative constant cheap
/// enough to be on by default.
#[inline(always)]
fn contrast_narrow<const R: usize>(
    img: ImageView<'_>,
    y: usize,
    q: &Relative,
    cols: &[u16],
    ext: &mut [u8],
    out: &mut [u8],
) {
    let w = img.width();
    let pw = w + 2 * R;
    let (vmin, rest) = ext[..4 * pw].split_at_mut(pw);
    let (vmax, rest) = rest.split_at_mut(pw);
    let (tmin, tmax) = rest.split_at_mut(pw);
    let tmax = &mut tmax[..pw];
    column_extrema(img, y, R, vmin, vmax);
    let n = 2 * R + 1;
    let (mut a_min, mut a_max, mut b_min, mut b_max) = (vmin, vmax, tmin, tmax);
    let mut p = 1;
    while 2 * p <= n {
        // b[i] = extremum of a[i], a[i + p]: then b covers 2p columns.
        let m = pw - p;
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
    let k = simd::RelLanes::new(R, q);
    let shift = n - p;
    let row = img.row(y);
    #[cfg(target_arch = "x86_64")]
    if w >= 2 * LANES && crate::cpu::x86_64_v3() {
        // SAFETY: the CPU has AVX2.
        unsafe { simd::contrast_avx2::<R>(cols, row, a_min, a_max, shift, k, out) };
        return;
    }
    let mut x = 0;
    loop {
        let x0 = x.min(w - LANES);
        simd::contrast_block::<R>(
            &cols[x0..x0 + 2 * R + LANES],
            &row[x0..x0 + LANES],
            &a_min[x0..x0 + shift + LANES],
            &a_max[x0..x0 + shift + LANES],
            shift,
            k,
            &mut out[x0..x0 + LANES],
        );
        x += LANES;
        if x >= w {
            break;
        }
    }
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

    /// The relative constant's integers as `u16` lanes ([`super::Relative`] with
    /// `rate_q ≤ 256`, the window's `area` and `half = (area − 1) / 2`).
    #[derive(Clone, Copy, Debug)]
    pub struct RelLanes {
        pub area: u16,
        pub half: u16,
        pub rate_q: u16,
        pub lo: u16,
        pub hi: u16,
        pub flat: u16,
    }

    impl RelLanes {
        pub fn new(r: usize, q: &super::Relative) -> Self {
            let area = ((2 * r + 1) * (2 * r + 1)) as u16;
            Self {
                area,
                half: (area - 1) / 2,
                rate_q: q.rate_q.min(256) as u16,
                lo: q.lo as u16,
                hi: q.hi as u16,
                flat: q.flat as u16,
            }
        }
    }

    /// `out[i] = 1` when `(row[i] + C(range_i))·area ≤ Σ_{j ≤ 2R} cols[i + j] + half` for the
    /// [`LANES`] pixels of the block, `range_i = max(mx[i], mx[i + shift]) − min(mn[i],
    /// mn[i + shift])` and `C` as [`super::Relative::at`] (see [`super::contrast_narrow`]);
    /// the left side saturates, which decides as the exact value does (the right side is below
    /// 2^16). `cols` holds `2R + LANES` sums, `mn` and `mx` `shift + LANES` extrema.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub fn contrast_block<const R: usize>(
        cols: &[u16],
        row: &[u8],
        mn: &[u8],
        mx: &[u8],
        shift: usize,
        k: RelLanes,
        out: &mut [u8],
    ) {
        use std::arch::x86_64::*;
        assert!(cols.len() >= 2 * R + LANES && row.len() >= LANES && out.len() >= LANES);
        assert!(mn.len() >= shift + LANES && mx.len() >= shift + LANES);
        // SAFETY: SSE2 is always available on x86_64; the loads read cols[j..j + 16] for
        // j ≤ 2R, row[..16], mn/mx[..16] and [shift..shift + 16], the store writes out[..16],
        // all in bounds by the asserts.
        unsafe {
            let c = cols.as_ptr();
            let mut lo = _mm_loadu_si128(c as *const __m128i);
            let mut hi = _mm_loadu_si128(c.add(8) as *const __m128i);
            for j in 1..2 * R + 1 {
                lo = _mm_add_epi16(lo, _mm_loadu_si128(c.add(j) as *const __m128i));
                hi = _mm_add_epi16(hi, _mm_loadu_si128(c.add(j + 8) as *const __m128i));
            }
            let ld = |s: &[u8], at: usize| _mm_loadu_si128(s.as_ptr().add(at) as *const __m128i);
            let vmn = _mm_min_epu8(ld(mn, 0), ld(mn, shift));
            let vmx = _mm_max_epu8(ld(mx, 0), ld(mx, shift));
            let range = _mm_subs_epu8(vmx, vmn);
            let z = _mm_setzero_si128();
            let px = ld(row, 0);
            let set = |v: u16| _mm_set1_epi16(v as i16);
            let (area, half, rate, clo, chi, flat) =
                (set(k.area), set(k.half), set(k.rate_q), set(k.lo), set(k.hi), set(k.flat));
            let round = set(255);
            let dark = |p: __m128i, rg: __m128i, s: __m128i| {
                // Every value here is ≤ 255 after the shift: signed min/max are exact.
                let rel = _mm_srli_epi16::<8>(_mm_add_epi16(_mm_mullo_epi16(rg, rate), round));
                let rel = _mm_min_epi16(_mm_max_epi16(rel, clo), chi);
                let is_flat = _mm_cmplt_epi16(rg, flat);
                let cc = _mm_or_si128(_mm_and_si128(is_flat, chi), _mm_andnot_si128(is_flat, rel));
                let a = _mm_adds_epu16(_mm_mullo_epi16(p, area), _mm_mullo_epi16(cc, area));
                let b = _mm_adds_epu16(s, half);
                _mm_cmpeq_epi16(_mm_subs_epu16(a, b), z)
            };
            let dl = dark(_mm_unpacklo_epi8(px, z), _mm_unpacklo_epi8(range, z), lo);
            let dh = dark(_mm_unpackhi_epi8(px, z), _mm_unpackhi_epi8(range, z), hi);
            let res = _mm_and_si128(_mm_packs_epi16(dl, dh), _mm_set1_epi8(1));
            _mm_storeu_si128(out.as_mut_ptr() as *mut __m128i, res);
        }
    }

    /// [`contrast_block`] over a whole row, 32 pixels at a time with AVX2 (the last block
    /// overlaps the one before); rows of at least 32 pixels. `cols` holds `w + 2R` sums, `mn`
    /// and `mx` at least `w + shift` extrema.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub fn contrast_avx2<const R: usize>(
        cols: &[u16],
        row: &[u8],
        mn: &[u8],
        mx: &[u8],
        shift: usize,
        k: RelLanes,
        out: &mut [u8],
    ) {
        use std::arch::x86_64::*;
        const L: usize = 2 * LANES;
        let w = row.len();
        assert!(w >= L && out.len() >= w && cols.len() >= w + 2 * R);
        assert!(mn.len() >= w + shift && mx.len() >= w + shift);
        let set = |v: u16| _mm256_set1_epi16(v as i16);
        let (area, half, rate, clo, chi, flat) =
            (set(k.area), set(k.half), set(k.rate_q), set(k.lo), set(k.hi), set(k.flat));
        let (z, one, round) = (_mm256_setzero_si256(), _mm256_set1_epi8(1), set(255));
        let mut x = 0;
        loop {
            let x0 = x.min(w - L);
            // SAFETY: the loads read cols[x0 + j..x0 + j + 32] for j ≤ 2R, row[x0..x0 + 32] and
            // mn/mx[x0..x0 + 32], [x0 + shift..x0 + shift + 32], the store writes
            // out[x0..x0 + 32]; x0 + 32 ≤ w, all in bounds by the asserts.
            unsafe {
                let c = cols.as_ptr().add(x0);
                let mut lo = _mm256_loadu_si256(c as *const __m256i);
                let mut hi = _mm256_loadu_si256(c.add(16) as *const __m256i);
                for j in 1..2 * R + 1 {
                    lo = _mm256_add_epi16(lo, _mm256_loadu_si256(c.add(j) as *const __m256i));
                    hi = _mm256_add_epi16(hi, _mm256_loadu_si256(c.add(j + 16) as *const __m256i));
                }
                let ld = |s: &[u8], at: usize| {
                    _mm256_loadu_si256(s.as_ptr().add(x0 + at) as *const __m256i)
                };
                let vmn = _mm256_min_epu8(ld(mn, 0), ld(mn, shift));
                let vmx = _mm256_max_epu8(ld(mx, 0), ld(mx, shift));
                let range = _mm256_subs_epu8(vmx, vmn);
                let px = row.as_ptr().add(x0);
                let pl = _mm256_cvtepu8_epi16(_mm_loadu_si128(px as *const __m128i));
                let ph = _mm256_cvtepu8_epi16(_mm_loadu_si128(px.add(16) as *const __m128i));
                let rl = _mm256_cvtepu8_epi16(_mm256_castsi256_si128(range));
                let rh = _mm256_cvtepu8_epi16(_mm256_extracti128_si256::<1>(range));
                let dark = |p: __m256i, rg: __m256i, s: __m256i| {
                    let rel = _mm256_srli_epi16::<8>(_mm256_add_epi16(
                        _mm256_mullo_epi16(rg, rate),
                        round,
                    ));
                    let rel = _mm256_min_epi16(_mm256_max_epi16(rel, clo), chi);
                    // range < flat (both ≤ 256: signed compare is exact).
                    let is_flat = _mm256_cmpgt_epi16(flat, rg);
                    let cc = _mm256_blendv_epi8(rel, chi, is_flat);
                    let a = _mm256_adds_epu16(
                        _mm256_mullo_epi16(p, area),
                        _mm256_mullo_epi16(cc, area),
                    );
                    let b = _mm256_adds_epu16(s, half);
                    _mm256_cmpeq_epi16(_mm256_subs_epu16(a, b), z)
                };
                // packs works per 128-bit lane: put the quarters back in order.
                let packed = _mm256_packs_epi16(dark(pl, rl, lo), dark(ph, rh, hi));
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
        mn: &[u8],
        mx: &[u8],
        shift: usize,
        k: RelLanes,
        out: &mut [u8],
    ) {
        use std::arch::aarch64::*;
        assert!(cols.len() >= 2 * R + LANES && row.len() >= LANES && out.len() >= LANES);
        assert!(mn.len() >= shift + LANES && mx.len() >= shift + LANES);
        // SAFETY: NEON is part of the aarch64 baseline; the loads read cols[j..j + 16] for
        // j ≤ 2R, row[..16], mn/mx[..16] and [shift..shift + 16], the store writes out[..16],
        // all in bounds by the asserts.
        unsafe {
            let c = cols.as_ptr();
            let mut lo = vld1q_u16(c);
            let mut hi = vld1q_u16(c.add(8));
            for j in 1..2 * R + 1 {
                lo = vaddq_u16(lo, vld1q_u16(c.add(j)));
                hi = vaddq_u16(hi, vld1q_u16(c.add(j + 8)));
            }
            let vmn = vminq_u8(vld1q_u8(mn.as_ptr()), vld1q_u8(mn.as_ptr().add(shift)));
            let vmx = vmaxq_u8(vld1q_u8(mx.as_ptr()), vld1q_u8(mx.as_ptr().add(shift)));
            let range = vsubq_u8(vmx, vmn);
            let px = vld1q_u8(row.as_ptr());
            let (area, half, rate) = (vdupq_n_u16(k.area), vdupq_n_u16(k.half), vdupq_n_u16(k.rate_q));
            let (clo, chi, flat) = (vdupq_n_u16(k.lo), vdupq_n_u16(k.hi), vdupq_n_u16(k.flat));
            let round = vdupq_n_u16(255);
            let dark = |p: uint16x8_t, rg: uint16x8_t, s: uint16x8_t| {
                let rel = vshrq_n_u16::<8>(vaddq_u16(vmulq_u16(rg, rate), round));
                let rel = vminq_u16(vmaxq_u16(rel, clo), chi);
                let cc = vbslq_u16(vcltq_u16(rg, flat), chi, rel);
                let a = vqaddq_u16(vmulq_u16(p, area), vmulq_u16(cc, area));
                vcleq_u16(a, vqaddq_u16(s, half))
            };
            let dl = dark(vmovl_u8(vget_low_u8(px)), vmovl_u8(vget_low_u8(range)), lo);
            let dh = dark(vmovl_high_u8(px), vmovl_high_u8(range), hi);
            let res = vandq_u8(vcombine_u8(vmovn_u16(dl), vmovn_u16(dh)), vdupq_n_u8(1));
            vst1q_u8(out.as_mut_ptr(), res);
        }
    }

    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    #[allow(clippy::too_many_arguments)]
    pub fn contrast_block<const R: usize>(
        _cols: &[u16],
        _row: &[u8],
        _mn: &[u8],
        _mx: &[u8],
        _shift: usize,
        _k: RelLanes,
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

    /// Direct definition of the relative constant: each pixel's window range, its constant,
    /// dark when `p <= round(mean) - C`.
    fn naive_relative(img: &GrayImage, win: usize, c: &Constant) -> Vec<u8> {
        let q = c.relative().unwrap();
        let (w, h) = (img.width() as isize, img.height() as isize);
        let r = (win / 2) as isize;
        let mut out = vec![];
        for y in 0..h {
            for x in 0..w {
                let (mut s, mut lo, mut hi) = (0i64, 255u8, 0u8);
                for dy in -r..=r {
                    for dx in -r..=r {
                        let v = img.at(
                            (x + dx).clamp(0, w - 1) as usize,
                            (y + dy).clamp(0, h - 1) as usize,
                        );
                        s += v as i64;
                        lo = lo.min(v);
                        hi = hi.max(v);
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
        for (w, h) in [(37, 23), (1, 1), (9, 1), (1, 9), (40, 17)] {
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
        for w in [16usize, 17, 31, 32, 33, 50, 64, 65, 97] {
            let h = 7;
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
