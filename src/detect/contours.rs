//! Border following (Suzuki & Abe 1985, the algorithm behind OpenCV's `findContours`) on the
//! padded binary image (`RETR_LIST`, `CHAIN_APPROX_NONE`), keeping only the borders that could
//! be a marker's edge.
//!
//! No hierarchy is needed, so the label image is the binary image itself with four states:
//! 0 light, 1 dark and not yet on a followed border, 2 on a followed border, 3 on a followed
//! border whose right neighbour is light (Suzuki's negative label). Every border is followed —
//! the marks are what tells the raster scan that a border has been seen — but only those whose
//! length is within the marker perimeter limits, and that are not far from convex, are stored.
//!
//! Written by hand because this is where a detector spends its time: a cluttered 640x480
//! binary image has 10–20 thousand borders and 100 thousand border pixels. What makes it fast:
//! - one pass first writes every pixel's eight neighbours as a byte (whole rows of shifted
//!   slices, vectorised), so a step of the follower is one load, one table lookup ([`NEXT`]:
//!   Suzuki's counter-clockwise search precomputed for every neighbourhood and entry direction)
//!   and an add, with no data-dependent branch (probing neighbours one by one mispredicts every
//!   step), and its mark goes to the other buffer, so no step waits for the previous store;
//! - the raster scan tests sixteen pixels at a time for a border start (SSE2 / NEON), a row at
//!   a time, and skips isolated pixels (half of all borders in clutter) without following them.
//!
//! Measured (`markerloc bench detect`, same session): the whole detector went from 5.9 to 3.6 ms
//! on the 640x480 bench images and from 17.3 to 11.1 ms at 1280x720 when this replaced
//! run-length union–find labelling followed by tracing only the components' outer borders.

use super::threshold::BinaryImage;
use std::ops::Range;

mod banded;

/// The contours of one binary image: points in image coordinates (pixel centres).
#[derive(Default)]
pub struct Contours {
    pub points: Vec<[i32; 2]>,
    pub contours: Vec<Contour>,
    /// Per padded pixel: its dark neighbours (see [`RASTER_BIT`]).
    neighbours: Vec<u8>,
    /// Border starts of the row being scanned: (padded index, bit k = pixel index + k).
    row_starts: Vec<(usize, u32)>,
    follower: Follower,
    /// What the last [`Contours::find`] did (for profiling).
    pub stats: FollowStats,
    /// Buffers of [`Contours::find_par`].
    banded: banded::Banded,
}

/// Work done by one [`Contours::find`]: borders followed (isolated pixels not counted) and
/// their points in all.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FollowStats {
    pub borders: usize,
    pub points: usize,
    pub hole_borders: usize,
    pub hole_points: usize,
}

/// One border: its points in [`Contours::points`], and whether it is a hole border (the boundary
/// of a light region inside a dark one) or an outer border (of a dark region).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Contour {
    pub range: Range<usize>,
    pub hole: bool,
}

/// Which borders [`Contours::find`] keeps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BorderFilter {
    /// Fewest and most points.
    pub min_len: usize,
    pub max_len: usize,
    /// Also keep hole borders (where an inverted marker's edge is).
    pub holes: bool,
    /// Keep a border only if it has at most `slack · 2(bw + bh)` points, `bw × bh` its bounding
    /// box: the border of a convex region is four monotone chains, each step of which moves at
    /// least one pixel across or down the box, so it has at most `2(bw + bh)` points; a longer
    /// one is far from convex and cannot give a quad. [`DEFAULT_SLACK`] is 1: measured on the
    /// rendered 640x480 and 1280x720 sets and the AprilTag photos, 1.0 and 1.25 give the same
    /// detections, and 1.0 passes a fifth fewer contours to the quad fit.
    pub slack: f32,
}

/// See [`BorderFilter::slack`].
pub const DEFAULT_SLACK: f32 = 1.0;

/// 8-neighbourhood, counter-clockwise on screen starting east (OpenCV's `CodeDeltas`).
const DX: [isize; 8] = [1, 1, 0, -1, -1, -1, 0, 1];
const DY: [isize; 8] = [0, -1, -1, -1, 0, 1, 1, 1];

/// Bit of direction `k` in a neighbourhood byte, whose bits are in raster order: NW, N, NE, W,
/// E, SW, S, SE.
const RASTER_BIT: [u8; 8] = [4, 2, 1, 0, 3, 5, 6, 7];

/// `NEXT[s][m]`: searching counter-clockwise from direction `s + 1` around a pixel whose
/// dark neighbours are `m`, the first dark direction (bits 0–2), and whether the search passed
/// the east neighbour and found it light (bit 3) — exactly Suzuki's step 3.4, precomputed.
static NEXT: [[u8; 256]; 8] = next_table();

/// `FIRST_CLOCKWISE[hole][m]`: searching clockwise from the light neighbour (west for an outer
/// border, east for a hole) around a pixel whose dark neighbours are `m`, the first dark
/// direction; 8 for an isolated pixel (Suzuki's step 3.1).
static FIRST_CLOCKWISE: [[u8; 256]; 2] = [first_table(4), first_table(0)];

const fn first_table(s_light: usize) -> [u8; 256] {
    let mut t = [8u8; 256];
    let mut m = 0;
    while m < 256 {
        let mut k = 1;
        while k <= 8 {
            let s = (s_light + 8 - k) & 7;
            if m >> RASTER_BIT[s] & 1 == 1 {
                t[m] = s as u8;
                break;
            }
            k += 1;
        }
        m += 1;
    }
    t
}

const fn next_table() -> [[u8; 256]; 8] {
    let mut t = [[0u8; 256]; 8];
    let mut s_end = 0;
    while s_end < 8 {
        let mut m = 0;
        while m < 256 {
            let mut s = s_end;
            let mut found = s_end;
            let mut k = 0;
            while k < 8 {
                s = (s + 1) & 7;
                if m >> RASTER_BIT[s] & 1 == 1 {
                    found = s;
                    break;
                }
                k += 1;
            }
            // The search wrapped past east (direction 0) and east itself was light.
            let east = found != 0 && found <= s_end && m != 0;
            t[s_end][m] = found as u8 | (east as u8) << 3;
            m += 1;
        }
        s_end += 1;
    }
    t
}

/// Clear the one-pixel frame (and any padding right of it), so that every dark pixel is an
/// interior one: border following never leaves the buffer.
#[inline(always)]
fn zero_frame(data: &mut [u8], w: usize, h: usize, stride: usize) {
    data[..stride].fill(0);
    data[(h + 1) * stride..(h + 2) * stride].fill(0);
    for y in 1..=h {
        data[y * stride] = 0;
        data[y * stride + w + 1..(y + 1) * stride].fill(0);
    }
}

/// `out[i]`: the dark neighbours of padded pixel `i` of `data` (0/1 values, zero frame) as a
/// byte, for the interior pixels (written as whole rows of shifted slices, which the compiler
/// turns into SIMD). Frame entries are not written: they are 0 after a resize and never read
/// otherwise (only dark pixels' neighbourhoods are).
#[inline(always)]
fn neighbour_bytes(data: &[u8], w: usize, h: usize, stride: usize, out: &mut Vec<u8>) {
    if out.len() != data.len() {
        out.clear();
        out.resize(data.len(), 0);
    }
    neighbour_rows(data, w, stride, 1, &mut out[stride..(h + 1) * stride]);
}

/// [`neighbour_bytes`] of the padded rows `y0..` that `out` (whole padded rows) holds.
#[inline(always)]
fn neighbour_rows(data: &[u8], w: usize, stride: usize, y0: usize, out: &mut [u8]) {
    for (k, o) in out.chunks_exact_mut(stride).enumerate() {
        let y = y0 + k;
        let row = |k: usize| &data[k * stride..k * stride + w + 2];
        let (a, b, c) = (row(y - 1), row(y), row(y + 1));
        let o = &mut o[1..1 + w];
        let (a0, a1, a2) = (&a[..w], &a[1..w + 1], &a[2..w + 2]);
        let (b0, b2) = (&b[..w], &b[2..w + 2]);
        let (c0, c1, c2) = (&c[..w], &c[1..w + 1], &c[2..w + 2]);
        for x in 0..w {
            o[x] = a0[x]
                | a1[x] << 1
                | a2[x] << 2
                | b0[x] << 3
                | b2[x] << 4
                | c0[x] << 5
                | c1[x] << 6
                | c2[x] << 7;
        }
    }
}

impl Contours {
    /// Follow every border of `bin` and keep those `filter` accepts. `bin`'s values must be 0
    /// and 1 (as [`super::threshold::Threshold`] writes them; other values give wrong borders,
    /// never a panic); its frame is cleared.
    pub fn find(&mut self, bin: BinaryImage<'_>, filter: &BorderFilter) {
        find_borders(self, bin, filter);
    }

    #[inline(always)]
    fn follow_and_keep(&mut self, data: &mut [u8], i0: usize, is_hole: bool, f: &BorderFilter) {
        let mut out = Kept {
            points: &mut self.points,
            contours: &mut self.contours,
            stats: &mut self.stats,
        };
        follow_and_keep(
            &self.follower,
            &self.neighbours,
            data,
            &mut out,
            i0,
            is_hole,
            f,
        );
    }
}

/// Where the borders a search keeps go.
struct Kept<'a> {
    points: &'a mut Vec<[i32; 2]>,
    contours: &'a mut Vec<Contour>,
    stats: &'a mut FollowStats,
}

/// Follow the border starting at `i0`, count it, and keep it in `out` when `f` accepts it:
/// `Some(kept)`, or `None` (nothing kept or counted) when `data` ended the trace.
#[inline(always)]
fn follow_and_keep<M: Marks + ?Sized>(
    fw: &Follower,
    nb: &[u8],
    data: &mut M,
    out: &mut Kept<'_>,
    i0: usize,
    is_hole: bool,
    f: &BorderFilter,
) -> Option<bool> {
    let first = out.points.len();
    let store = if !is_hole || f.holes { f.max_len } else { 0 };
    let pts = &mut *out.points;
    let n = if store > 0 {
        fw.follow::<true, _>(data, nb, i0, is_hole, store, pts)
    } else {
        fw.follow::<false, _>(data, nb, i0, is_hole, 0, pts)
    };
    let Some(n) = n else {
        out.points.truncate(first);
        return None;
    };
    out.stats.borders += 1;
    out.stats.points += n;
    if is_hole {
        out.stats.hole_borders += 1;
        out.stats.hole_points += n;
    }
    let keep = store > 0 && n >= f.min_len && n <= f.max_len && {
        let pts = &out.points[first..];
        let (mut x0, mut x1, mut y0, mut y1) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
        for p in pts {
            x0 = x0.min(p[0]);
            x1 = x1.max(p[0]);
            y0 = y0.min(p[1]);
            y1 = y1.max(p[1]);
        }
        let bound = 2 * ((x1 - x0 + 1) + (y1 - y0 + 1)) as usize;
        n as f32 <= f.slack * bound as f32
    };
    if keep {
        out.contours.push(Contour {
            range: first..out.points.len(),
            hole: is_hole,
        });
    } else {
        out.points.truncate(first);
    }
    Some(keep)
}

crate::cpu::multiversion! {
/// [`Contours::find`] (compiled for the baseline and for x86-64-v3, see [`crate::cpu`]).
fn find_borders(c: &mut Contours, bin: BinaryImage<'_>, filter: &BorderFilter) {
    c.points.clear();
    c.contours.clear();
    c.stats = FollowStats::default();
    let (w, h, stride) = (bin.width, bin.height, bin.stride);
    let data = bin.data;
    if w == 0 || h == 0 || stride < w + 2 || data.len() < stride * (h + 2) {
        return;
    }
    let data = &mut data[..stride * (h + 2)];
    zero_frame(data, w, h, stride);
    neighbour_bytes(data, w, h, stride, &mut c.neighbours);
    c.follower.set_stride(stride);
    let keep_isolated = if filter.min_len <= 1 { u32::MAX } else { 0 };
    for y in 1..=h {
        let row0 = y * stride;
        // First the border starts of the whole row, sixteen pixels at a time (a tight
        // SIMD loop): an unmarked dark pixel with a light left neighbour starts an outer
        // border, a dark pixel not marked 3 with a light right neighbour a hole border. An
        // isolated pixel is a whole border by itself, too short to keep unless one-point
        // borders are wanted (then in raster order with the others); no later scan
        // position looks at it again, so it needs no mark.
        row_starts::<false>(data, &c.neighbours, row0, w, keep_isolated, &mut c.row_starts);
        // Then follow them. Following a border marks pixels, which can only cancel later
        // starts of this row (never create one), so each is checked again when its turn
        // comes.
        for k in 0..c.row_starts.len() {
            let (i, mut starts) = c.row_starts[k];
            while starts != 0 {
                let j = i + starts.trailing_zeros() as usize;
                starts &= starts - 1;
                let (p, nb) = (data[j], c.neighbours[j]);
                let (west_dark, east_dark) = (nb >> 3 & 1 == 1, nb >> 4 & 1 == 1);
                if p == 1 && !west_dark {
                    c.follow_and_keep(data, j, false, filter);
                } else if (p == 1 || p == 2) && !east_dark {
                    c.follow_and_keep(data, j, true, filter);
                }
            }
        }
    }
}
}

/// The border starts of padded row `row0` (an index into `data` and `neighbours`) as (index,
/// bit k = pixel index + k) into `out`, sixteen pixels at a time. `LOW2`: only the low two bits
/// of a pixel are its value (the banded search's flag is above them).
#[inline(always)]
fn row_starts<const LOW2: bool>(
    data: &[u8],
    neighbours: &[u8],
    row0: usize,
    w: usize,
    keep_isolated: u32,
    out: &mut Vec<(usize, u32)>,
) {
    out.clear();
    let mut x = 1;
    while x <= w {
        let (mut starts, isolated) = scan::starts::<LOW2>(data, neighbours, row0 + x);
        starts |= isolated & keep_isolated;
        let left = w + 1 - x;
        if left < 16 {
            starts &= (1 << left) - 1;
        }
        if starts != 0 {
            out.push((row0 + x, starts));
        }
        x += 16;
    }
}

/// The border follower's tables for one row stride.
#[derive(Default)]
struct Follower {
    stride: usize,
    offs: [isize; 8],
    /// `step[s][m]`: the padded-index offset to the next border pixel, [`NEXT`]`[s][m]`'s
    /// direction as a step. Kept apart from [`NEXT`] (rather than packed into one entry) so
    /// that a step's chain of dependent operations is two loads and an add: load the
    /// neighbourhood, load the offset (the row `step[s]` is known a step ahead), add.
    step: Option<Box<[[i32; 256]; 8]>>,
}

/// Where the follower writes its marks (at least `2`: on a followed border; `3`: and the east
/// neighbour was found light). A plain buffer takes every mark; the banded search's refuse the
/// pixels outside their band, which ends that trace (see [`banded`]).
trait Marks {
    /// Whether a trace may start at padded index `i0` (a dark pixel; `len`: the neighbour
    /// bytes' length, which a whole buffer must equal).
    fn can_start(&self, i0: usize, len: usize) -> bool;
    /// Raise pixel `i`'s mark to at least `v`; `false` ends the trace unfinished.
    fn mark(&mut self, i: usize, v: u8) -> bool;
    /// Pixel `i` (which may lie outside the buffer) is about to be marked: bring its mark into
    /// the cache (a hint only; see [`PREFETCH_STEPS`]).
    #[inline(always)]
    fn prefetch(&self, _i: isize) {}
}

/// How many steps ahead, along its current direction, the follower asks for the cache lines
/// of the neighbour bytes and the marks it will need. A border that runs down the image
/// touches a new cache line of both buffers at every step, and at 1280x720 the two buffers
/// (0.9 MB each) do not fit the 1 MB L2 cache, so without the hint most vertical steps wait
/// for L3 (the step chain is two dependent loads, nothing else to do meanwhile). Measured
/// (`markerloc bench detect`, the 1280x720 standard set, alternated in one run): with a build
/// running on the other core, border following 2.81 ms without, 2.54 / 2.21 / 2.32 ms at
/// 4 / 8 / 16 steps (median of paired rounds later: 0.70× at 8); with the other core
/// quieter only about 0.94× (the lines then come from L3 fast enough). The 640x480 set,
/// which fits L2, within noise either way.
const PREFETCH_STEPS: isize = 8;

/// Ask for the cache line of `base + i` (no effect on results: a prefetch never faults and
/// reads nothing into the program; the pointer is not dereferenced).
#[inline(always)]
fn prefetch_at(base: *const u8, i: isize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `_mm_prefetch` is an SSE instruction (x86_64 baseline) that never faults,
    // whatever the address; `wrapping_offset` makes no claim that it is in bounds.
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(base.wrapping_offset(i) as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (base, i);
}

impl Marks for [u8] {
    #[inline(always)]
    fn can_start(&self, i0: usize, len: usize) -> bool {
        self.len() == len && self.get(i0).is_some_and(|&v| v != 0)
    }
    #[inline(always)]
    fn mark(&mut self, i: usize, v: u8) -> bool {
        if let Some(m) = self.get_mut(i) {
            *m = (*m).max(v);
        }
        true
    }
    #[inline(always)]
    fn prefetch(&self, i: isize) {
        prefetch_at(self.as_ptr(), i);
    }
}

/// Widest row stride whose neighbour offsets fit [`Follower::step`]'s `i32` entries.
const MAX_STRIDE: usize = (i32::MAX / 2) as usize;

impl Follower {
    fn set_stride(&mut self, stride: usize) {
        if self.stride == stride && self.step.is_some() {
            return;
        }
        self.stride = stride;
        self.offs = std::array::from_fn(|k| DY[k] * stride as isize + DX[k]);
        if stride > MAX_STRIDE {
            self.step = None;
            return;
        }
        // Rewritten in place: the detector switches between two strides every frame (full and
        // half resolution) and must not allocate for it.
        let step = self.step.get_or_insert_with(|| Box::new([[0; 256]; 8]));
        for (s, row) in step.iter_mut().enumerate() {
            for (m, v) in row.iter_mut().enumerate() {
                *v = self.offs[(NEXT[s][m] & 7) as usize] as i32;
            }
        }
    }

    /// Follow one border starting at padded index `i0` (Suzuki's steps 3.1–3.5), mark it, and
    /// push its first `max_points` points (image coordinates) to `out` when `STORE` (a hole
    /// border of a non-inverted search is only marked); returns its length.
    /// `data` must have a zero frame, `neighbours` be its neighbour bytes, and the stride be
    /// [`Follower::set_stride`]'s.
    ///
    /// The follower reads only `neighbours` and writes marks only to `data`, so a step never
    /// waits for the previous step's store (and the trace does not depend on the marks).
    /// `None`: `data` refused a mark (the trace left a band), the trace is unfinished.
    #[inline(always)]
    fn follow<const STORE: bool, M: Marks + ?Sized>(
        &self,
        data: &mut M,
        neighbours: &[u8],
        i0: usize,
        is_hole: bool,
        max_points: usize,
        out: &mut Vec<[i32; 2]>,
    ) -> Option<usize> {
        let stride = self.stride;
        let Some(&m0) = neighbours.get(i0) else {
            return Some(0);
        };
        if !data.can_start(i0, neighbours.len())
            || i0 < stride + 1
            || i0 + stride + 1 >= neighbours.len()
        {
            return Some(0);
        }
        let Some(step) = self.step.as_deref() else {
            return Some(0);
        };
        let (mut x, mut y) = ((i0 % stride) as i32 - 1, (i0 / stride) as i32 - 1);
        // Look clockwise from the light neighbour (west for an outer border, east for a hole)
        // for the first dark one.
        let first = FIRST_CLOCKWISE[is_hole as usize][m0 as usize];
        let Some(s1) = (first < 8).then_some(first as usize) else {
            // Isolated pixel.
            data.mark(i0, 3);
            if max_points > 0 {
                out.push([x, y]);
            }
            return Some(1);
        };
        let i1 = i0 as isize + self.offs[s1];
        let (i0, mut i3, mut s) = (i0 as isize, i0 as isize, s1);
        let mut len = 0;
        loop {
            // Counter-clockwise from the previous border pixel to the next dark neighbour.
            // Every step goes to a dark pixel, and dark pixels are interior (zero frame), so
            // `i3` stays inside the image (the accesses are still checked).
            let m = neighbours.get(i3 as usize).copied().unwrap_or(0) as usize;
            let (e, off) = (NEXT[s][m], step[s][m]);
            if !data.mark(i3 as usize, 2 + (e >> 3 & 1)) {
                return None;
            }
            len += 1;
            if STORE && len <= max_points {
                out.push([x, y]);
            }
            let i4 = i3 + off as isize;
            let ahead = i4 + PREFETCH_STEPS * off as isize;
            prefetch_at(neighbours.as_ptr(), ahead);
            data.prefetch(ahead);
            if i4 == i0 && i3 == i1 {
                return Some(len);
            }
            i3 = i4;
            let d = (e & 7) as usize;
            // The next search starts from the way back.
            s = (d + 4) & 7;
            if STORE {
                x += DX[d] as i32;
                y += DY[d] as i32;
            }
        }
    }
}

/// The border-start test of sixteen pixels at a time: SSE2 on x86_64 and NEON on aarch64 (part
/// of those targets' baseline, so chosen at compile time), a scalar loop elsewhere and for the
/// last pixels of the buffer.
mod scan {
    /// Bit k: pixel `i + k` of `data` starts a border (an outer one: value 1 and light west
    /// neighbour; a hole: value 1 or 2 and light east neighbour) and is not isolated; and the
    /// isolated pixels of value 1 (no dark neighbour). Bytes past the buffer count as light.
    #[inline(always)]
    pub fn starts<const LOW2: bool>(data: &[u8], neighbours: &[u8], i: usize) -> (u32, u32) {
        match (data.get(i..i + 16), neighbours.get(i..i + 16)) {
            (Some(c), Some(n)) if LOW2 => {
                let mut low = [0u8; 16];
                for (l, &v) in low.iter_mut().zip(c) {
                    *l = v & 3;
                }
                simd(&low, n)
            }
            (Some(c), Some(n)) => simd(c, n),
            _ => {
                let c = data.get(i..).unwrap_or(&[]);
                let mut low = [0u8; 16];
                for (l, &v) in low.iter_mut().zip(c) {
                    *l = if LOW2 { v & 3 } else { v };
                }
                scalar(&low[..c.len().min(16)], neighbours.get(i..).unwrap_or(&[]))
            }
        }
    }

    /// Reference (and tail) version: up to 16 pixels.
    #[inline(always)]
    pub fn scalar(c: &[u8], n: &[u8]) -> (u32, u32) {
        let (mut starts, mut isolated) = (0, 0);
        for (k, (&c, &n)) in c.iter().zip(n).take(16).enumerate() {
            let outer = c == 1 && n & 8 == 0;
            let hole = (c == 1 || c == 2) && n & 16 == 0;
            let iso = c == 1 && n == 0;
            starts |= ((outer || hole) && !iso) as u32 * (1 << k);
            isolated |= iso as u32 * (1 << k);
        }
        (starts, isolated)
    }

    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub fn simd(c: &[u8], n: &[u8]) -> (u32, u32) {
        use std::arch::x86_64::*;
        if c.len() < 16 || n.len() < 16 {
            return scalar(c, n);
        }
        // SAFETY: SSE2 is part of the x86_64 baseline; both loads read 16 bytes of slices
        // checked above to hold at least 16.
        unsafe {
            let c = _mm_loadu_si128(c.as_ptr() as *const __m128i);
            let n = _mm_loadu_si128(n.as_ptr() as *const __m128i);
            let zero = _mm_setzero_si128();
            let is1 = _mm_cmpeq_epi8(c, _mm_set1_epi8(1));
            let is2 = _mm_cmpeq_epi8(c, _mm_set1_epi8(2));
            let west_light = _mm_cmpeq_epi8(_mm_and_si128(n, _mm_set1_epi8(8)), zero);
            let east_light = _mm_cmpeq_epi8(_mm_and_si128(n, _mm_set1_epi8(16)), zero);
            let outer = _mm_and_si128(is1, west_light);
            let hole = _mm_and_si128(_mm_or_si128(is1, is2), east_light);
            let iso = _mm_and_si128(is1, _mm_cmpeq_epi8(n, zero));
            let starts = _mm_movemask_epi8(_mm_or_si128(outer, hole)) as u32;
            let iso = _mm_movemask_epi8(iso) as u32;
            (starts & !iso, iso)
        }
    }

    #[cfg(target_arch = "aarch64")]
    #[inline(always)]
    pub fn simd(c: &[u8], n: &[u8]) -> (u32, u32) {
        use std::arch::aarch64::*;
        if c.len() < 16 || n.len() < 16 {
            return scalar(c, n);
        }
        // SAFETY: NEON is part of the aarch64 baseline; both loads read 16 bytes of slices
        // checked above to hold at least 16.
        unsafe {
            let c = vld1q_u8(c.as_ptr());
            let n = vld1q_u8(n.as_ptr());
            let is1 = vceqq_u8(c, vdupq_n_u8(1));
            let is2 = vceqq_u8(c, vdupq_n_u8(2));
            let west_light = vmvnq_u8(vtstq_u8(n, vdupq_n_u8(8)));
            let east_light = vmvnq_u8(vtstq_u8(n, vdupq_n_u8(16)));
            let outer = vandq_u8(is1, west_light);
            let hole = vandq_u8(vorrq_u8(is1, is2), east_light);
            let iso = vandq_u8(is1, vceqq_u8(n, vdupq_n_u8(0)));
            // No movemask on NEON: weight each lane by its bit and add the halves.
            let bits: [u8; 16] = [1, 2, 4, 8, 16, 32, 64, 128, 1, 2, 4, 8, 16, 32, 64, 128];
            let bits = vld1q_u8(bits.as_ptr());
            let mask = |v: uint8x16_t| {
                let b = vandq_u8(v, bits);
                vaddv_u8(vget_low_u8(b)) as u32 | (vaddv_u8(vget_high_u8(b)) as u32) << 8
            };
            let iso_m = mask(iso);
            (mask(vorrq_u8(outer, hole)) & !iso_m, iso_m)
        }
    }

    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    pub fn simd(c: &[u8], n: &[u8]) -> (u32, u32) {
        scalar(c, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Suzuki's border following written out step by step (the textbook form this module's
    /// table-driven one must equal): every border, all points, and the marks left behind.
    fn reference(data: &mut [u8], w: usize, h: usize, stride: usize) -> Vec<(bool, Vec<[i32; 2]>)> {
        let offs: [isize; 8] = std::array::from_fn(|k| DY[k] * stride as isize + DX[k]);
        let step = |i: usize, s: usize| (i as isize + offs[s]) as usize;
        let mut all = vec![];
        for y in 1..=h {
            for x in 1..=w {
                let i0 = y * stride + x;
                let p = data[i0];
                let is_hole = if p == 1 && data[i0 - 1] == 0 {
                    false
                } else if p != 0 && p <= 2 && data[i0 + 1] == 0 {
                    true
                } else {
                    continue;
                };
                let (mut px, mut py) = (x as i32 - 1, y as i32 - 1);
                let mut pts = vec![];
                let s_end = if is_hole { 0 } else { 4 };
                let mut s = s_end;
                let mut i1;
                loop {
                    s = (s + 7) & 7;
                    i1 = step(i0, s);
                    if data[i1] != 0 || s == s_end {
                        break;
                    }
                }
                if data[i1] == 0 {
                    data[i0] = 3;
                    all.push((is_hole, vec![[px, py]]));
                    continue;
                }
                let mut i3 = i0;
                loop {
                    let s_end = s;
                    let mut i4;
                    loop {
                        s = (s + 1) & 7;
                        i4 = step(i3, s);
                        if data[i4] != 0 {
                            break;
                        }
                    }
                    if s.wrapping_sub(1) < s_end {
                        data[i3] = 3;
                    } else if data[i3] == 1 {
                        data[i3] = 2;
                    }
                    pts.push([px, py]);
                    if i4 == i0 && i3 == i1 {
                        break;
                    }
                    i3 = i4;
                    px += DX[s] as i32;
                    py += DY[s] as i32;
                    s = (s + 4) & 7;
                }
                all.push((is_hole, pts));
            }
        }
        all
    }

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *seed >> 33
    }

    fn padded(img: &[&str]) -> (Vec<u8>, usize, usize, usize) {
        let (h, w) = (img.len(), img[0].len());
        let stride = w + 2;
        let mut data = vec![0u8; stride * (h + 2)];
        for (y, r) in img.iter().enumerate() {
            for (x, ch) in r.bytes().enumerate() {
                data[(y + 1) * stride + x + 1] = (ch == b'#') as u8;
            }
        }
        (data, w, h, stride)
    }

    fn run(data: &mut [u8], w: usize, h: usize, stride: usize, f: &BorderFilter) -> Contours {
        let mut c = Contours::default();
        c.find(
            BinaryImage {
                data,
                width: w,
                height: h,
                stride,
            },
            f,
        );
        c
    }

    const ALL: BorderFilter = BorderFilter {
        min_len: 1,
        max_len: 1 << 20,
        holes: true,
        slack: f32::INFINITY,
    };

    #[test]
    fn equals_the_textbook_algorithm_on_random_images() {
        let mut seed = 11;
        // Odd sizes and tiny ones exercise the word scan's row ends and the zero frame.
        for (w, h) in [(61, 37), (1, 1), (2, 5), (7, 3), (9, 9), (64, 2), (130, 17)] {
            let stride = w + 2;
            for density in [2u64, 4, 5, 6, 8] {
                let mut img = vec![0u8; stride * (h + 2)];
                for y in 1..=h {
                    for x in 1..=w {
                        img[y * stride + x] = (lcg(&mut seed) % 10 < density) as u8;
                    }
                }
                let mut a = img.clone();
                let want = reference(&mut a, w, h, stride);
                let mut b = img.clone();
                let c = run(&mut b, w, h, stride, &ALL);
                let got: Vec<(bool, Vec<[i32; 2]>)> = c
                    .contours
                    .iter()
                    .map(|k| (k.hole, c.points[k.range.clone()].to_vec()))
                    .collect();
                assert_eq!(got, want, "{w}x{h} density {density}");
                assert_eq!(a, b, "marks, {w}x{h} density {density}");
            }
        }
    }

    #[test]
    fn filter_keeps_outer_borders_of_the_right_length_and_shape() {
        let mut seed = 3;
        let (w, h) = (80, 50);
        let stride = w + 2;
        let mut img = vec![0u8; stride * (h + 2)];
        for y in 1..=h {
            for x in 1..=w {
                img[y * stride + x] = (lcg(&mut seed) % 10 < 4) as u8;
            }
        }
        let want = reference(&mut img.clone(), w, h, stride);
        let f = BorderFilter {
            min_len: 6,
            max_len: 40,
            holes: false,
            slack: 1.25,
        };
        let c = run(&mut img.clone(), w, h, stride, &f);
        let got: Vec<Vec<[i32; 2]>> = c
            .contours
            .iter()
            .map(|k| c.points[k.range.clone()].to_vec())
            .collect();
        let expect: Vec<Vec<[i32; 2]>> = want
            .into_iter()
            .filter(|(hole, p)| {
                let bw = p.iter().map(|q| q[0]).max().unwrap()
                    - p.iter().map(|q| q[0]).min().unwrap()
                    + 1;
                let bh = p.iter().map(|q| q[1]).max().unwrap()
                    - p.iter().map(|q| q[1]).min().unwrap()
                    + 1;
                !hole
                    && (6..=40).contains(&p.len())
                    && p.len() as f32 <= 1.25 * (2 * (bw + bh)) as f32
            })
            .map(|(_, p)| p)
            .collect();
        assert!(expect.len() > 5, "{}", expect.len());
        assert_eq!(got, expect);
    }

    #[test]
    fn square_ring_has_outer_and_hole_border() {
        let (mut d, w, h, s) =
            padded(&["......", ".####.", ".#..#.", ".#..#.", ".####.", "......"]);
        let c = run(&mut d, w, h, s, &ALL);
        assert_eq!(c.contours.len(), 2);
        let outer = &c.points[c.contours[0].range.clone()];
        // Outer border of a 4x4 ring: its 12 border pixels, starting top-left.
        assert_eq!(outer.len(), 12);
        assert!(!c.contours[0].hole && c.contours[1].hole);
        assert_eq!(outer[0], [1, 1]);
        // OpenCV's outer borders go down first (y grows).
        assert_eq!(outer[1], [1, 2]);
        let hole = &c.points[c.contours[1].range.clone()];
        assert_eq!(hole.len(), 8);
    }

    #[test]
    fn filled_square_touching_the_image_edge_and_single_pixels() {
        let (mut d, w, h, s) = padded(&["###", "###", "..#"]);
        let c = run(&mut d, w, h, s, &ALL);
        assert_eq!(c.contours.len(), 1);
        assert_eq!(c.points.len(), 7);
        let (mut d, w, h, s) = padded(&["#.#", "...", ".#."]);
        assert_eq!(run(&mut d, w, h, s, &ALL).contours.len(), 3);
        let (mut d, w, h, s) = padded(&["#.#", "...", ".#."]);
        let two = BorderFilter { min_len: 2, ..ALL };
        assert!(run(&mut d, w, h, s, &two).contours.is_empty());
    }

    #[test]
    fn simd_start_test_equals_scalar() {
        let mut seed = 17;
        for _ in 0..2000 {
            let c: Vec<u8> = (0..16).map(|_| (lcg(&mut seed) % 4) as u8).collect();
            let n: Vec<u8> = (0..16)
                .map(|_| lcg(&mut seed) as u8 & [0, 8, 16, 24, 255][lcg(&mut seed) as usize % 5])
                .collect();
            assert_eq!(scan::simd(&c, &n), scan::scalar(&c, &n), "{c:?} {n:?}");
        }
    }

    #[test]
    fn a_bad_buffer_gives_no_contours() {
        let mut d = vec![1u8; 10];
        let c = run(&mut d, 5, 5, 7, &ALL);
        assert!(c.contours.is_empty());
    }
}
