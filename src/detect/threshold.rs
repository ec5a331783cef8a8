//! Adaptive mean threshold, one cheap pass per window size.
//!
//! A pixel is *dark* (1) when it is at least `C` below the rounded mean of the `win × win` box
//! around it, borders replicated: OpenCV's `adaptiveThreshold(MEAN_C, THRESH_BINARY_INV)`. An
//! integral image of the border-replicated frame is built once per frame ([`Threshold::prepare`],
//! rows added with SIMD); every window then costs four loads and a compare per pixel, in `f32`
//! lanes that are exact for these integers (all < 2^24). The output is a binary image padded
//! with a frame of zeros, which is what border following wants (no bounds checks).

use crate::image::ImageView;

/// A binary image with a one-pixel zero frame: pixel (x, y) of the input is at
/// `data[(y + 1) * stride + x + 1]`; values are 0 (light) or 1 (dark).
pub struct BinaryImage<'a> {
    pub data: &'a mut [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

/// Reusable buffers of the threshold stage.
#[derive(Default)]
pub struct Threshold {
    /// Integral image of the frame padded by `pad` replicated pixels on every side, with a
    /// leading zero row and column: `(h + 2 pad + 1) × (w + 2 pad + 1)`, wrapping `u32`.
    ii: Vec<u32>,
    row: Vec<u32>,
    pad: usize,
    bin: Vec<u8>,
    width: usize,
    height: usize,
}

impl Threshold {
    /// Build the integral image of `img` for windows up to `max_win`.
    pub fn prepare(&mut self, img: ImageView<'_>, max_win: usize) {
        let (w, h) = (img.width(), img.height());
        let pad = (max_win | 1).clamp(3, 255) / 2;
        let (pw, ph) = (w + 2 * pad, h + 2 * pad);
        let iw = pw + 1;
        self.pad = pad;
        // Every entry but the zero first row and column is rewritten below, so a buffer of the
        // right size is reused as it is (no clearing per frame).
        if self.ii.len() != iw * (ph + 1) {
            self.ii.clear();
            self.ii.resize(iw * (ph + 1), 0);
        }
        self.row.clear();
        self.row.resize(iw, 0);
        for py in 0..ph {
            let src = img.row(py.saturating_sub(pad).min(h - 1));
            let mut acc = 0u32;
            let row = &mut self.row[1..];
            let (left, rest) = row.split_at_mut(pad);
            let (mid, right) = rest.split_at_mut(w);
            for v in left.iter_mut() {
                acc = acc.wrapping_add(src[0] as u32);
                *v = acc;
            }
            for (v, &p) in mid.iter_mut().zip(src) {
                acc = acc.wrapping_add(p as u32);
                *v = acc;
            }
            for v in right.iter_mut() {
                acc = acc.wrapping_add(src[w - 1] as u32);
                *v = acc;
            }
            let (above, below) = self.ii.split_at_mut((py + 1) * iw);
            add_rows(&mut below[..iw], &above[py * iw..], &self.row);
        }
        let stride = w + 2;
        if self.width != w || self.height != h || self.bin.len() != stride * (h + 2) {
            self.bin.clear();
            self.bin.resize(stride * (h + 2), 0);
            self.width = w;
            self.height = h;
        }
    }

    /// Threshold the prepared frame with a `win`-pixel box (odd, ≤ the `max_win` of
    /// [`Threshold::prepare`]) and constant `c`; with a pool, row bands run in parallel (the
    /// result does not depend on it).
    pub fn run(
        &mut self,
        img: ImageView<'_>,
        win: usize,
        c: f64,
        pool: Option<&rayon::ThreadPool>,
    ) -> BinaryImage<'_> {
        let (w, h) = (img.width(), img.height());
        if w != self.width
            || h != self.height
            || self.pad < win / 2
            || self.ii.len() < (w + 2 * self.pad + 1) * (h + 2 * self.pad + 1)
        {
            self.prepare(img, win);
        }
        let stride = w + 2;
        let r = ((win | 1) / 2).min(self.pad);
        let area = ((2 * r + 1) * (2 * r + 1)) as f32;
        // dark ⇔ p ≤ round(sum / area) − c ⇔ p·area + ⌈c⌉·area − (area − 1)/2 ≤ sum (exact).
        let k = c.ceil() as f32 * area - (area - 1.0) / 2.0;
        let box_ = BoxParams {
            ii: &self.ii,
            iw: w + 2 * self.pad + 1,
            pad: self.pad,
            r,
            area,
            k,
        };
        let interior = &mut self.bin[stride..stride * (h + 1)];
        let nbands = pool
            .map_or(1, |p| p.current_num_threads().clamp(1, 16))
            .min(h.max(1));
        match pool {
            Some(pool) if nbands > 1 && h >= 2 * nbands => {
                let rows_per = h.div_ceil(nbands);
                let b = &box_;
                pool.scope(|s| {
                    for (band, chunk) in interior.chunks_mut(rows_per * stride).enumerate() {
                        s.spawn(move |_| b.rows(img, band * rows_per, chunk, stride));
                    }
                });
            }
            _ => box_.rows(img, 0, interior, stride),
        }
        BinaryImage {
            data: &mut self.bin,
            width: w,
            height: h,
            stride,
        }
    }
}

struct BoxParams<'a> {
    ii: &'a [u32],
    iw: usize,
    pad: usize,
    r: usize,
    area: f32,
    k: f32,
}

impl BoxParams<'_> {
    /// Threshold image rows `y0..` into `out` (whole padded rows, starting at row `y0 + 1`).
    fn rows(&self, img: ImageView<'_>, y0: usize, out: &mut [u8], stride: usize) {
        let w = img.width();
        let (pad, r, iw) = (self.pad, self.r, self.iw);
        for (dy, o) in out.chunks_mut(stride).enumerate() {
            let y = y0 + dy;
            if y >= img.height() || o.len() < w + 1 {
                break;
            }
            let top = &self.ii[(y + pad - r) * iw..][..iw];
            let bot = &self.ii[(y + pad + r + 1) * iw..][..iw];
            let (lo, hi) = (pad - r, pad + r + 1);
            compare_row(
                img.row(y),
                [
                    &bot[hi..hi + w],
                    &bot[lo..lo + w],
                    &top[hi..hi + w],
                    &top[lo..lo + w],
                ],
                self.area,
                self.k,
                &mut o[1..w + 1],
            );
        }
    }
}

/// `out[x] = 1` when `row[x]·area + k ≤ box sum` (dark against the rounded box mean).
#[inline]
fn compare_row(row: &[u8], s: [&[u32]; 4], area: f32, k: f32, out: &mut [u8]) {
    let [a, b, c, d] = s;
    let sums = a.iter().zip(b).zip(c.iter().zip(d));
    for ((o, &p), ((&a, &b), (&c, &d))) in out.iter_mut().zip(row).zip(sums) {
        let sum = a.wrapping_sub(b).wrapping_sub(c).wrapping_add(d) as i32 as f32;
        *o = (p as f32 * area + k <= sum) as u8;
    }
}

/// `out[x] = above[x] + row[x]` (wrapping), SIMD where the target has it.
#[inline]
pub(crate) fn add_rows(out: &mut [u32], above: &[u32], row: &[u32]) {
    let n = out.len().min(above.len()).min(row.len());
    let done = simd::add_rows(&mut out[..n], &above[..n], &row[..n]);
    add_rows_scalar(&mut out[done..n], &above[done..n], &row[done..n]);
}

/// Scalar reference of [`add_rows`] (also the tail of the SIMD path).
pub(crate) fn add_rows_scalar(out: &mut [u32], above: &[u32], row: &[u32]) {
    for ((o, &a), &r) in out.iter_mut().zip(above).zip(row) {
        *o = a.wrapping_add(r);
    }
}

/// Explicit SIMD row addition: SSE2 on x86_64 and NEON on aarch64 are part of the baseline of
/// those targets, so they are chosen at compile time; elsewhere the scalar loop does it all.
/// Each returns how many leading elements it processed.
mod simd {
    #[cfg(target_arch = "x86_64")]
    pub fn add_rows(out: &mut [u32], above: &[u32], row: &[u32]) -> usize {
        use std::arch::x86_64::*;
        let n = out.len().min(above.len()).min(row.len()) / 4 * 4;
        let mut i = 0;
        // SAFETY: SSE2 is always available on x86_64; every load/store is of 4 lanes at i with
        // i + 4 <= n <= the length of all three slices.
        unsafe {
            while i < n {
                let a = _mm_loadu_si128(above.as_ptr().add(i) as *const __m128i);
                let r = _mm_loadu_si128(row.as_ptr().add(i) as *const __m128i);
                _mm_storeu_si128(out.as_mut_ptr().add(i) as *mut __m128i, _mm_add_epi32(a, r));
                i += 4;
            }
        }
        n
    }

    #[cfg(target_arch = "aarch64")]
    pub fn add_rows(out: &mut [u32], above: &[u32], row: &[u32]) -> usize {
        use std::arch::aarch64::*;
        let n = out.len().min(above.len()).min(row.len()) / 4 * 4;
        let mut i = 0;
        // SAFETY: NEON is part of the aarch64 baseline; loads/stores of 4 lanes at i with
        // i + 4 <= n <= every slice's length.
        unsafe {
            while i < n {
                let a = vld1q_u32(above.as_ptr().add(i));
                let r = vld1q_u32(row.as_ptr().add(i));
                vst1q_u32(out.as_mut_ptr().add(i), vaddq_u32(a, r));
                i += 4;
            }
        }
        n
    }

    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub fn add_rows(_out: &mut [u32], _above: &[u32], _row: &[u32]) -> usize {
        0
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

    #[test]
    fn simd_row_add_equals_scalar() {
        let mut seed = 7;
        for n in [0usize, 1, 3, 4, 5, 8, 15, 16, 17, 33, 640, 1283] {
            let above: Vec<u32> = (0..n)
                .map(|_| (lcg(&mut seed) as u32) << 24 | lcg(&mut seed) as u32)
                .collect();
            let row: Vec<u32> = (0..n).map(|_| (lcg(&mut seed) as u32) << 25 | 7).collect();
            let mut a = vec![0; n];
            let mut b = vec![0; n];
            add_rows(&mut a, &above, &row);
            add_rows_scalar(&mut b, &above, &row);
            assert_eq!(a, b, "n = {n}");
        }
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

    #[test]
    fn matches_direct_definition_and_threads_agree() {
        let mut seed = 99;
        let (w, h) = (37, 23);
        let data: Vec<u8> = (0..w * h).map(|_| lcg(&mut seed)).collect();
        let img = GrayImage::from_vec(w, h, data).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        for (win, c) in [(3, 7.0), (5, 7.0), (15, 7.5), (23, -3.0), (13, 0.0)] {
            let want = naive(&img, win, c);
            let mut t = Threshold::default();
            t.prepare(img.view().unwrap(), 23);
            let b = t.run(img.view().unwrap(), win, c, None);
            let got: Vec<u8> = (0..h)
                .flat_map(|y| b.data[(y + 1) * b.stride + 1..(y + 1) * b.stride + 1 + w].to_vec())
                .collect();
            assert_eq!(got, want, "win {win}");
            let frame_ok = (0..b.stride)
                .all(|x| b.data[x] == 0 && b.data[(h + 1) * b.stride + x] == 0)
                && (0..h + 2)
                    .all(|y| b.data[y * b.stride] == 0 && b.data[y * b.stride + w + 1] == 0);
            assert!(frame_ok);
            let mut t2 = Threshold::default();
            t2.prepare(img.view().unwrap(), 23);
            let b2 = t2.run(img.view().unwrap(), win, c, Some(&pool));
            let got2: Vec<u8> = (0..h)
                .flat_map(|y| {
                    b2.data[(y + 1) * b2.stride + 1..(y + 1) * b2.stride + 1 + w].to_vec()
                })
                .collect();
            assert_eq!(got2, want, "threads, win {win}");
        }
    }
}
