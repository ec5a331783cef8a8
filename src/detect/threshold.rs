//! Adaptive mean threshold in one pass per window size.
//!
//! A pixel is *dark* (1) when it is at least `C` below the mean of the `win × win` box around it
//! (borders replicated), which is OpenCV's `adaptiveThreshold(MEAN_C, THRESH_BINARY_INV)`.
//! The box sum is a running column sum (16-bit lanes, SIMD: add the row entering the box, subtract
//! the one leaving it) followed by a prefix sum along the row, so the cost is a few operations per
//! pixel whatever the window. The output is written into a binary image padded with one row and
//! column of zeros on every side, which is exactly what border following wants (no bounds checks).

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
    bin: Vec<u8>,
    bands: Vec<Scratch>,
    width: usize,
    height: usize,
}

#[derive(Default)]
struct Scratch {
    colsum: Vec<u16>,
    prefix: Vec<u32>,
}

impl Threshold {
    /// Threshold `img` with a `win`-pixel box (odd, 3..=255) and constant `c`; with a pool, rows
    /// are split in bands, one per thread (each band starts its own column sums, so the result
    /// is bit-identical to one thread).
    pub fn run(
        &mut self,
        img: ImageView<'_>,
        win: usize,
        c: f64,
        pool: Option<&rayon::ThreadPool>,
    ) -> BinaryImage<'_> {
        let (w, h) = (img.width(), img.height());
        let stride = w + 2;
        if self.width != w || self.height != h || self.bin.len() != stride * (h + 2) {
            self.bin.clear();
            self.bin.resize(stride * (h + 2), 0);
            self.width = w;
            self.height = h;
        }
        let win = (win | 1).clamp(3, 255);
        let area = (win * win) as i32;
        let c_area = (c * area as f64).round() as i32;
        let nbands = pool
            .map_or(1, |p| p.current_num_threads().clamp(1, 16))
            .min(h);
        if self.bands.len() < nbands {
            self.bands.resize_with(nbands, Scratch::default);
        }
        let interior = &mut self.bin[stride..stride * (h + 1)];
        match pool {
            Some(pool) if nbands > 1 => {
                let rows_per = h.div_ceil(nbands);
                pool.scope(|s| {
                    let mut rest = interior;
                    for (b, scratch) in self.bands.iter_mut().take(nbands).enumerate() {
                        let y0 = b * rows_per;
                        let y1 = ((b + 1) * rows_per).min(h);
                        if y0 >= y1 {
                            break;
                        }
                        let (mine, tail) = rest.split_at_mut((y1 - y0) * stride);
                        rest = tail;
                        s.spawn(move |_| {
                            threshold_rows(img, y0, y1, win, area, c_area, scratch, mine, stride)
                        });
                    }
                });
            }
            _ => threshold_rows(
                img,
                0,
                h,
                win,
                area,
                c_area,
                &mut self.bands[0],
                interior,
                stride,
            ),
        }
        BinaryImage {
            data: &mut self.bin,
            width: w,
            height: h,
            stride,
        }
    }
}

/// Threshold rows `y0..y1` into `out` (rows of the padded image, starting at row `y0 + 1`).
#[allow(clippy::too_many_arguments)]
fn threshold_rows(
    img: ImageView<'_>,
    y0: usize,
    y1: usize,
    win: usize,
    area: i32,
    c_area: i32,
    s: &mut Scratch,
    out: &mut [u8],
    stride: usize,
) {
    let (w, h) = (img.width(), img.height());
    let r = win / 2;
    let clampy = |y: isize| y.clamp(0, h as isize - 1) as usize;
    s.colsum.clear();
    s.colsum.resize(w, 0);
    for k in -(r as isize)..=(r as isize) {
        col_add(&mut s.colsum, img.row(clampy(y0 as isize + k)));
    }
    s.prefix.clear();
    s.prefix.resize(w + 2 * r + 1, 0);
    for y in y0..y1 {
        if y > y0 {
            let add = img.row(clampy(y as isize + r as isize));
            let sub = img.row(clampy(y as isize - r as isize - 1));
            col_update(&mut s.colsum, add, sub);
        }
        // Prefix sums over the row padded by replication; wrapping arithmetic is exact for the
        // differences we take (each box sum < 2^24).
        let mut acc = 0u32;
        let first = s.colsum[0] as u32;
        let last = s.colsum[w - 1] as u32;
        let p = &mut s.prefix;
        let mut i = 1;
        for _ in 0..r {
            acc = acc.wrapping_add(first);
            p[i] = acc;
            i += 1;
        }
        for &v in s.colsum.iter() {
            acc = acc.wrapping_add(v as u32);
            p[i] = acc;
            i += 1;
        }
        for _ in 0..r {
            acc = acc.wrapping_add(last);
            p[i] = acc;
            i += 1;
        }
        let row = img.row(y);
        let o = &mut out[(y - y0) * stride + 1..(y - y0) * stride + 1 + w];
        compare_row(row, &p[win..win + w], &p[..w], area, c_area, o);
    }
}

/// `out[x] = 1` when `row[x] * area + c_area <= hi[x] - lo[x]` (dark against the box mean).
#[inline]
fn compare_row(row: &[u8], hi: &[u32], lo: &[u32], area: i32, c_area: i32, out: &mut [u8]) {
    for ((o, &px), (&a, &b)) in out.iter_mut().zip(row).zip(hi.iter().zip(lo)) {
        let sum = a.wrapping_sub(b) as i32;
        *o = (px as i32 * area + c_area <= sum) as u8;
    }
}

#[inline]
fn col_add(colsum: &mut [u16], row: &[u8]) {
    for (c, &v) in colsum.iter_mut().zip(row) {
        *c = c.wrapping_add(v as u16);
    }
}

/// `colsum[x] += add[x] - sub[x]` (wrapping; the true sums fit in 16 bits for windows ≤ 257).
#[inline]
pub(crate) fn col_update(colsum: &mut [u16], add: &[u8], sub: &[u8]) {
    let n = colsum.len().min(add.len()).min(sub.len());
    let done = simd::col_update(&mut colsum[..n], &add[..n], &sub[..n]);
    col_update_scalar(&mut colsum[done..n], &add[done..n], &sub[done..n]);
}

/// Scalar reference of [`col_update`] (also the tail of the SIMD path).
pub(crate) fn col_update_scalar(colsum: &mut [u16], add: &[u8], sub: &[u8]) {
    for ((c, &a), &s) in colsum.iter_mut().zip(add).zip(sub) {
        *c = c.wrapping_add(a as u16).wrapping_sub(s as u16);
    }
}

/// Explicit SIMD column update: SSE2 on x86_64 and NEON on aarch64 are part of the baseline of
/// those targets, so they are chosen at compile time; elsewhere nothing is vectorised here.
/// Each returns how many leading elements it processed.
mod simd {
    #[cfg(target_arch = "x86_64")]
    pub fn col_update(colsum: &mut [u16], add: &[u8], sub: &[u8]) -> usize {
        use std::arch::x86_64::*;
        let n = colsum.len() / 16 * 16;
        let mut i = 0;
        // SAFETY: SSE2 is always available on x86_64; every load/store is of 16 bytes at
        // offset i (or i + 8 for u16) with i + 16 <= n <= the length of all three slices.
        unsafe {
            let zero = _mm_setzero_si128();
            while i < n {
                let a = _mm_loadu_si128(add.as_ptr().add(i) as *const __m128i);
                let s = _mm_loadu_si128(sub.as_ptr().add(i) as *const __m128i);
                let p = colsum.as_mut_ptr().add(i) as *mut __m128i;
                let lo = _mm_loadu_si128(p);
                let hi = _mm_loadu_si128(p.add(1));
                let lo = _mm_sub_epi16(
                    _mm_add_epi16(lo, _mm_unpacklo_epi8(a, zero)),
                    _mm_unpacklo_epi8(s, zero),
                );
                let hi = _mm_sub_epi16(
                    _mm_add_epi16(hi, _mm_unpackhi_epi8(a, zero)),
                    _mm_unpackhi_epi8(s, zero),
                );
                _mm_storeu_si128(p, lo);
                _mm_storeu_si128(p.add(1), hi);
                i += 16;
            }
        }
        n
    }

    #[cfg(target_arch = "aarch64")]
    pub fn col_update(colsum: &mut [u16], add: &[u8], sub: &[u8]) -> usize {
        use std::arch::aarch64::*;
        let n = colsum.len() / 8 * 8;
        let mut i = 0;
        // SAFETY: NEON is part of the aarch64 baseline; loads/stores of 8 lanes at i with
        // i + 8 <= n <= every slice's length.
        unsafe {
            while i < n {
                let a = vld1_u8(add.as_ptr().add(i));
                let s = vld1_u8(sub.as_ptr().add(i));
                let p = colsum.as_mut_ptr().add(i);
                let c = vld1q_u16(p);
                let c = vsubw_u8(vaddw_u8(c, a), s);
                vst1q_u16(p, c);
                i += 8;
            }
        }
        n
    }

    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub fn col_update(_colsum: &mut [u16], _add: &[u8], _sub: &[u8]) -> usize {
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
    fn simd_column_update_equals_scalar() {
        let mut seed = 7;
        for n in [0usize, 1, 7, 8, 15, 16, 17, 33, 640, 1283] {
            let add: Vec<u8> = (0..n).map(|_| lcg(&mut seed)).collect();
            let sub: Vec<u8> = (0..n).map(|_| lcg(&mut seed)).collect();
            let start: Vec<u16> = (0..n).map(|_| lcg(&mut seed) as u16 * 3).collect();
            let mut a = start.clone();
            let mut b = start.clone();
            col_update(&mut a, &add, &sub);
            col_update_scalar(&mut b, &add, &sub);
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
                let p = img.at(x as usize, y as usize) as i64;
                out.push((p * area + (c * area as f64).round() as i64 <= s) as u8);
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
        for win in [3, 5, 15, 23] {
            let want = naive(&img, win, 7.0);
            let mut t = Threshold::default();
            let b = t.run(img.view().unwrap(), win, 7.0, None);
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
            let b2 = t2.run(img.view().unwrap(), win, 7.0, Some(&pool));
            let got2: Vec<u8> = (0..h)
                .flat_map(|y| {
                    b2.data[(y + 1) * b2.stride + 1..(y + 1) * b2.stride + 1 + w].to_vec()
                })
                .collect();
            assert_eq!(got2, want, "threads, win {win}");
        }
    }
}
