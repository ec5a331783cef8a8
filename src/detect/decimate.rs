//! Half-resolution copy of the frame for the candidate search.
//!
//! Candidates (threshold, contours, quads) are searched on the 2×2-mean image, a quarter of the
//! pixels, and with half the noise, so far fewer specks to label; the candidates' corners are
//! then mapped back and everything that needs precision (bit sampling, corner refinement) runs
//! on the full-resolution frame. This is AprilTag's `quad_decimate` and OpenCV ArUco3's
//! reduced-size contour search.

use crate::image::ImageView;

/// Write the rounded mean of each 2×2 block of `img` into `out` (`⌊w/2⌋ × ⌊h/2⌋`, packed);
/// returns the size. On x86_64 sixteen blocks at a time with SSE2 ([`half_row_sse2`]), then
/// eight at a time: two rows of 16 bytes as `u64` pairs, the horizontal pair sums of each row
/// by masking and shifting the even and odd bytes (SWAR, no lane crosses another), then one
/// vertical add; portable, and about 4x the plain loop. Both compute `(a + b + c + d + 2) >> 2`
/// exactly, so every path gives the same bytes (tested against the definition and each other).
pub fn half(img: ImageView<'_>, out: &mut Vec<u8>) -> (usize, usize) {
    half_with(img, out, true)
}

/// [`half`], with or without the SSE2 blocks (`simd`; the parity test runs both).
fn half_with(img: ImageView<'_>, out: &mut Vec<u8>, simd: bool) -> (usize, usize) {
    let (w, h) = (img.width() / 2, img.height() / 2);
    if out.len() != w * h {
        out.clear();
        out.resize(w * h, 0);
    }
    half_rows(img, out, w, 0, simd);
    (w, h)
}

/// [`half`] on `pool`'s threads, by bands of rows (the same bytes).
pub fn half_par(img: ImageView<'_>, out: &mut Vec<u8>, pool: &rayon::ThreadPool) -> (usize, usize) {
    use rayon::prelude::*;
    let (w, h) = (img.width() / 2, img.height() / 2);
    if out.len() != w * h {
        out.clear();
        out.resize(w * h, 0);
    }
    let rows = h.div_ceil(pool.current_num_threads().max(1)).max(1);
    pool.install(|| {
        out.par_chunks_mut(rows * w.max(1))
            .enumerate()
            .for_each(|(k, band)| half_rows(img, band, w, k * rows, true));
    });
    (w, h)
}

/// Rows `y0..` of [`half`]'s output (`w` wide) into `out`, as many as it holds (`simd`: see
/// [`half_with`]).
fn half_rows(img: ImageView<'_>, out: &mut [u8], w: usize, y0: usize, simd: bool) {
    const EVEN: u64 = 0x00ff_00ff_00ff_00ff;
    // Per 16-bit lane: the sum of the lane's two bytes (≤ 510).
    let pairs = |v: u64| (v & EVEN) + (v >> 8 & EVEN);
    let h = img.height() / 2;
    for (y, o) in out
        .chunks_exact_mut(w.max(1))
        .take(h.saturating_sub(y0))
        .enumerate()
    {
        let y = y0 + y;
        let (r0, r1) = (img.row(2 * y), img.row(2 * y + 1));
        // Blocks done by SIMD (a multiple of 16): the SWAR loop and the tail go on from there.
        let start = if simd { half_row_simd(r0, r1, o) } else { 0 };
        let (r0, r1, o) = (&r0[2 * start..], &r1[2 * start..], &mut o[start..]);
        let w = w - start;
        let (mut o8, mut a16, mut b16) = (
            o.chunks_exact_mut(8),
            r0.chunks_exact(16),
            r1.chunks_exact(16),
        );
        for ((v, a), b) in (&mut o8).zip(&mut a16).zip(&mut b16) {
            let word = |c: &[u8]| u64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
            let (lo, hi) = (&a[..8], &a[8..]);
            let (blo, bhi) = (&b[..8], &b[8..]);
            // 16-bit lanes: block sums + 2, then >> 2 (≤ 1022 >> 2 = 255).
            let s_lo = (pairs(word(lo)) + pairs(word(blo)) + 0x0002_0002_0002_0002) >> 2 & EVEN;
            let s_hi = (pairs(word(hi)) + pairs(word(bhi)) + 0x0002_0002_0002_0002) >> 2 & EVEN;
            for k in 0..4 {
                v[k] = (s_lo >> (16 * k)) as u8;
                v[k + 4] = (s_hi >> (16 * k)) as u8;
            }
        }
        let done = w - o8.into_remainder().len();
        for x in done..w {
            let (a, b) = (&r0[2 * x..2 * x + 2], &r1[2 * x..2 * x + 2]);
            o[x] = ((a[0] as u16 + a[1] as u16 + b[0] as u16 + b[1] as u16 + 2) >> 2) as u8;
        }
    }
}

/// [`half_row_sse2`] where there is SSE2 (every x86_64), else nothing: the blocks done.
#[inline(always)]
fn half_row_simd(r0: &[u8], r1: &[u8], o: &mut [u8]) -> usize {
    #[cfg(target_arch = "x86_64")]
    {
        half_row_sse2(r0, r1, o)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (r0, r1, o);
        0
    }
}

/// Sixteen 2×2 means at a time of the row pair `r0`, `r1` into `o`: per row the even and
/// odd bytes of 32 pixels as 16-bit lanes (mask, shift), summed, the other row added, plus 2,
/// shifted right by 2, packed back to bytes (≤ 255, so the saturating pack is exact). Returns
/// how many blocks it wrote (the largest multiple of 16 that `o`, `r0`, `r1` all hold). The
/// whole decimation: 2.1 instructions per block instead of 7.3 with the SWAR loop alone
/// (callgrind, 640x480 frames).
#[cfg(target_arch = "x86_64")]
fn half_row_sse2(r0: &[u8], r1: &[u8], o: &mut [u8]) -> usize {
    use std::arch::x86_64::*;
    let n = (o.len() / 16).min(r0.len() / 32).min(r1.len() / 32);
    let (a, b) = (r0[..32 * n].chunks_exact(32), r1[..32 * n].chunks_exact(32));
    for ((v, a), b) in o[..16 * n].chunks_exact_mut(16).zip(a).zip(b) {
        // SAFETY: SSE2 is part of x86_64; `a`, `b` hold 32 bytes and `v` 16 (chunks_exact),
        // every load and the store are unaligned ones within them.
        unsafe {
            let even = _mm_set1_epi16(0x00ff);
            let pairs = |p: *const u8| {
                let x = _mm_loadu_si128(p as *const __m128i);
                _mm_add_epi16(_mm_and_si128(x, even), _mm_srli_epi16(x, 8))
            };
            let two = _mm_set1_epi16(2);
            let (ap, bp) = (a.as_ptr(), b.as_ptr());
            let lo = _mm_add_epi16(_mm_add_epi16(pairs(ap), pairs(bp)), two);
            let hi = _mm_add_epi16(_mm_add_epi16(pairs(ap.add(16)), pairs(bp.add(16))), two);
            let packed = _mm_packus_epi16(_mm_srli_epi16(lo, 2), _mm_srli_epi16(hi, 2));
            _mm_storeu_si128(v.as_mut_ptr() as *mut __m128i, packed);
        }
    }
    16 * n
}

/// A corner found at half resolution (the centre of a border pixel there) in full-resolution
/// pixel-centre coordinates: half-pixel `u` covers full pixels `2u` and `2u + 1`.
#[inline]
pub fn to_full(c: [f32; 2]) -> [f32; 2] {
    [2.0 * c[0] + 0.5, 2.0 * c[1] + 0.5]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    #[test]
    fn half_is_the_rounded_block_mean() {
        let img = GrayImage::from_vec(5, 3, (0..15).map(|v| v * 17).collect()).unwrap();
        let mut out = vec![];
        assert_eq!(half(img.view().unwrap(), &mut out), (2, 1));
        // Block (0,0): 0, 17, 85, 102 → 51; block (1,0): 34, 51, 119, 136 → 85.
        assert_eq!(out, vec![51, 85]);
        assert_eq!(to_full([0.0, 3.0]), [0.5, 6.5]);
    }

    /// A `w × h` image of pseudo-random bytes (an LCG from `seed`).
    fn noise(w: usize, h: usize, seed: &mut u64) -> GrayImage {
        let data = (0..w * h)
            .map(|_| {
                *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                (*seed >> 56) as u8
            })
            .collect();
        GrayImage::from_vec(w, h, data).unwrap()
    }

    #[test]
    fn row_bands_on_threads_give_the_same_bytes() {
        let mut seed = 5u64;
        for threads in [2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for (w, h) in [(2, 2), (3, 3), (17, 9), (64, 4), (101, 31), (640, 481)] {
                let img = noise(w, h, &mut seed);
                let (mut one, mut par) = (vec![], vec![7u8; 3]);
                let a = half(img.view().unwrap(), &mut one);
                let b = half_par(img.view().unwrap(), &mut par, &pool);
                assert_eq!((a, &one), (b, &par), "{w}x{h}, {threads} threads");
            }
        }
    }

    #[test]
    fn eight_at_a_time_equals_the_definition() {
        let mut seed = 3u64;
        for (w, h) in [
            (2, 2),
            (17, 3),
            (33, 5),
            (64, 4),
            (101, 7),
            (640, 6),
            (97, 4),
        ] {
            let img = noise(w, h, &mut seed);
            let mut out = vec![];
            let (hw, hh) = half(img.view().unwrap(), &mut out);
            // The SWAR loop alone gives the same bytes (the SIMD blocks' scalar reference).
            let mut swar = vec![];
            assert_eq!(half_with(img.view().unwrap(), &mut swar, false), (hw, hh));
            assert_eq!(out, swar, "{w}x{h}");
            for y in 0..hh {
                for x in 0..hw {
                    let s: u16 = [(0, 0), (1, 0), (0, 1), (1, 1)]
                        .iter()
                        .map(|&(dx, dy)| img.at(2 * x + dx, 2 * y + dy) as u16)
                        .sum();
                    assert_eq!(out[y * hw + x], ((s + 2) / 4) as u8, "{w}x{h} at {x},{y}");
                }
            }
        }
    }
}
