//! One pass of the candidate search (steps 1–3 of [`super::Detector`]): threshold a pyramid
//! level with one window, follow the borders, keep the convex quads, their corners mapped to
//! full resolution.
//!
//! Each pass owns its buffers, so the passes of a frame are independent and, with a thread
//! pool, run at the same time (`Detector::run_here`): the candidates are then concatenated in
//! pass order, which gives exactly the one-thread list. This is the split that pays on two
//! cores: the banded border following of one pass (`contours::banded`) costs about 1.8 times
//! the one-thread CPU on a cluttered 1920x1080 level (borders that cross a band edge are traced
//! in part by the bands and again on one thread), so with no more threads than passes each
//! pass follows its borders on one thread, and the bands are kept for larger pools.

use super::contours::{self, BorderFilter, Contours};
use super::debug::StageImages;
use super::decode;
use super::params::{CornerRefinement, DetectorParams};
use super::pyramid;
use super::pyramid::Pass;
use super::quads::{Candidate, QuadLimits, Quads};
use super::threshold::{self, Threshold};
use crate::image::ImageView;
use std::time::{Duration, Instant};

/// With a pool, one pass's border following runs by bands on levels of at least this many
/// pixels (below it the stitching and the thread hand-over cost more than they save).
const PAR_CONTOUR_PIXELS: usize = 200_000;
/// Bands per thread of the banded border following: more than one, so that a thread that
/// finishes a light band early takes another (work stealing), few enough that not many borders
/// cross band edges (those are traced again on one thread).
const CONTOUR_BANDS_PER_THREAD: usize = 2;

/// Least distance (level pixels) a contour point may keep from its side in a quad reduced from
/// more than four Douglas–Peucker vertices ([`QuadLimits::fit_tolerance`]).
/// Measured with `quad_max_vertices` 6 and 8 (`scripts/bench_peers.py`'s tag36h11 sets, the standard
/// sets, the AprilTag photos, marker-free clutter): 1.5 and 2 find the same markers.
const QUAD_FIT_TOLERANCE_PX: f64 = 1.5;
/// Fewest contour points (level pixels) for that reduction: below it (sides under about
/// 10 px) blobs of clutter pass as quads at a pixel and a half of tolerance; measured: 30
/// let one false marker through on the marker-free images (DICT_ARUCO_ORIGINAL), 40 none,
/// with the same recall; 60 loses a 15 px tag36h11 marker.
const QUAD_MIN_REDUCE_LEN: usize = 40;

/// The smallest marker side and the contour lengths (full-resolution pixels) a frame's
/// candidates may have.
#[derive(Clone, Copy, Debug)]
pub struct Lengths {
    pub smallest: f64,
    pub min: usize,
    pub max: usize,
}

/// How one pass may use the frame's threads.
#[derive(Clone, Copy)]
pub struct Threads<'a> {
    pub pool: Option<&'a rayon::ThreadPool>,
    /// Follow borders by bands (the pool has threads to spare beyond the passes).
    pub banded_contours: bool,
}

/// One pass's buffers, its candidates (full-resolution corners) and its stage times.
#[derive(Default)]
pub struct PassSearch {
    threshold: Threshold,
    contours: Contours,
    quads: Quads,
    /// The hole borders of a pass with [`DetectorParams::dark_hole_candidates`], fitted after
    /// the outer borders (see [`PassSearch::run`]).
    holes: Vec<contours::Contour>,
    pub candidates: Vec<Candidate>,
    pub threshold_time: Duration,
    pub contours_time: Duration,
    pub quads_time: Duration,
}

impl PassSearch {
    /// Run `pass` on `src` (its pyramid level; `None` when the level is missing) and keep its
    /// candidates. `debug` pictures the threshold and the borders as pass `pass_no`.
    /// Allocation-free once its buffers have seen a frame of the same size.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        p: &DetectorParams,
        pass: Pass,
        pass_no: usize,
        src: Option<ImageView<'_>>,
        len: Lengths,
        threads: Threads<'_>,
        mut debug: Option<&mut StageImages>,
    ) {
        self.candidates.clear();
        self.threshold_time = Duration::ZERO;
        self.contours_time = Duration::ZERO;
        self.quads_time = Duration::ZERO;
        let Some(src) = src else {
            return;
        };
        let scale = 1usize << pass.level;
        let (mut min_l, max_l) = (len.min.div_ceil(scale).max(4), len.max / scale);
        let mut min_perimeter = 0.0;
        if p.min_size_by_side {
            // The contour of an axis-aligned square of side s (outer edge, level pixels)
            // has 4(s − 1) points, not 4s: the length limit takes that, and the quad test
            // then measures the sides. (At 45° it has 2√2(s − 1): relaxing the limit that
            // far too let twice the contours of clutter through to the quad fit at
            // 640x480, 0.17 → 0.40 ms, for no marker more on the measured sets.)
            let s = len.smallest / scale as f64;
            min_perimeter = 4.0 * s;
            min_l = ((4.0 * (s - 1.0)).floor() as usize).max(4);
        }
        if src.width() < 3 || src.height() < 3 || max_l < min_l {
            return;
        }
        let lim = QuadLimits {
            accuracy_rate: p.polygonal_approx_accuracy_rate,
            max_vertices: p.quad_max_vertices,
            fit_tolerance: QUAD_FIT_TOLERANCE_PX,
            min_perimeter,
            min_reduce_len: QUAD_MIN_REDUCE_LEN,
            // Without refinement the corners are the polygon's, as OpenCV's
            // CORNER_REFINE_NONE (`CornerRefinement::None`'s meaning).
            line_corners: p.quad_line_corners && p.corner_refinement == CornerRefinement::Lines,
            // The hull fallback reduces a polygon as the fit does: off with OpenCV's test.
            hull_solidity: if p.quad_max_vertices > 4 {
                p.quad_hull_solidity
            } else {
                0.0
            },
            min_corner_distance_rate: p.min_corner_distance_rate,
            min_distance_to_border: p.min_distance_to_border.div_ceil(scale),
            width: src.width(),
            height: src.height(),
        };
        let t0 = Instant::now();
        let c = threshold::Constant {
            c: p.adaptive_thresh_constant,
            rate: p.adaptive_thresh_contrast_rate,
            min: p.adaptive_thresh_constant_min,
            flat: p.adaptive_thresh_flat_range,
        };
        let bin = self.threshold.run_with(src, pass.win, &c, threads.pool);
        let t1 = Instant::now();
        if let Some(d) = debug.as_deref_mut() {
            d.threshold(pass_no, pass.level, pass.win, &bin);
        }
        // A dark-bordered marker's edge is an outer border, an inverted one's a hole.
        let filter = BorderFilter {
            min_len: min_l,
            max_len: max_l,
            holes: p.detect_inverted_marker || p.dark_hole_candidates,
            slack: contours::DEFAULT_SLACK,
        };
        match threads.pool {
            Some(pool)
                if threads.banded_contours && src.width() * src.height() >= PAR_CONTOUR_PIXELS =>
            {
                let bands = pool.current_num_threads() * CONTOUR_BANDS_PER_THREAD;
                self.contours.find_par(bin, &filter, pool, bands)
            }
            _ => self.contours.find(bin, &filter),
        }
        let t2 = Instant::now();
        if let Some(d) = debug {
            d.contours(pass_no, src, &self.contours);
        }
        if p.dark_hole_candidates && !p.detect_inverted_marker {
            // Outer borders first; then the holes, but not those that lie just inside an
            // outer border that is already a quad: a marker whose outer border was found
            // gives nothing more through its hole (measured: fitting and decoding every hole
            // cost 14 % of the detection time on the 640x480 set), and moved out to the edge
            // its hole would read the same cells again.
            self.holes.clear();
            let list = &mut self.contours.contours;
            self.holes.extend(list.iter().filter(|c| c.hole).cloned());
            list.retain(|c| !c.hole);
            self.quads
                .extract(&self.contours, &lim, &mut self.candidates);
            let r = (pass.win / 2) as f32;
            let outer = self.candidates.len();
            let pts = &self.contours.points;
            let cands = &self.candidates;
            let min_hole = min_dark_hole_len(r);
            self.holes.retain(|h| {
                h.range.len() >= min_hole
                    && !inside_found(&pts[h.range.clone()], &cands[..outer], r + 2.0)
            });
            std::mem::swap(&mut self.contours.contours, &mut self.holes);
            self.quads
                .extract(&self.contours, &lim, &mut self.candidates);
            std::mem::swap(&mut self.contours.contours, &mut self.holes);
            let e = dark_hole_expansion(pass.win);
            for c in &mut self.candidates[outer..] {
                c.corners = decode::expand_by(&c.corners, e);
                c.vertices = decode::expand_by(&c.vertices, e);
            }
        } else {
            self.quads
                .extract(&self.contours, &lim, &mut self.candidates);
        }
        if pass.level > 0 {
            for c in &mut self.candidates {
                c.corners = level_corners_to_full(&c.corners, pass.level);
                c.vertices = level_corners_to_full(&c.vertices, pass.level);
                c.perimeter *= scale as f32;
                c.level = pass.level as u8;
            }
        }
        self.threshold_time = t1 - t0;
        self.contours_time = t2 - t1;
        self.quads_time = t2.elapsed();
    }
}

/// Whether the border `pts` (a hole) lies inside the bounding box of one of the quads `found`,
/// each of its sides at most `reach` (level pixels) inside the box's.
fn inside_found(pts: &[[i32; 2]], found: &[Candidate], reach: f32) -> bool {
    let Some(first) = pts.first() else {
        return false;
    };
    let mut b = [first[0], first[0], first[1], first[1]];
    for q in pts {
        b = [
            b[0].min(q[0]),
            b[1].max(q[0]),
            b[2].min(q[1]),
            b[3].max(q[1]),
        ];
    }
    let b = b.map(|v| v as f32);
    found.iter().any(|c| {
        let v = &c.vertices;
        let x0 = v.iter().map(|p| p[0]).fold(f32::INFINITY, f32::min);
        let x1 = v.iter().map(|p| p[0]).fold(f32::NEG_INFINITY, f32::max);
        let y0 = v.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
        let y1 = v.iter().map(|p| p[1]).fold(f32::NEG_INFINITY, f32::max);
        let within = |o: f32, h: f32| (0.0..=reach).contains(&(h - o).abs());
        x0 <= b[0]
            && x1 >= b[1]
            && y0 <= b[2]
            && y1 >= b[3]
            && within(x0, b[0])
            && within(x1, b[1])
            && within(y0, b[2])
            && within(y1, b[3])
    })
}

/// How far (level pixels) the hole border inside a dark-bordered marker's border lies inside
/// the border's outer border, for a window `win` wide: the threshold marks the dark side of
/// an edge as far as the window reaches across it with enough light to lower its mean by the
/// constant, `r − C·(2r + 1)/(W − B)` pixels for a window of radius `r` and a step `W − B`
/// (1.5 px at `r` 2 for a print's 200 levels, about 1 in a deep shadow).
/// The expansion of the hole's corners: `r − 1` (the hole border's pixel centres are one
/// pixel further in than that; decoding adds the last half pixel to the edge, as for an outer
/// border). Measured on the `scripts/hard_light.py` shadow set (`r − s` for s = 0.5, 1, 1.5,
/// 2.5): 0.765, 0.765, 0.765, 0.760, one false detection at 0.5.
fn dark_hole_expansion(win: usize) -> f32 {
    ((win / 2) as f32 - 1.0).max(0.0)
}

/// Cells (the 6 of a 4x4 marker's side, the fewest any dictionary has) at least this many
/// windows wide for a hole border to be a candidate (see [`min_dark_hole_len`]).
const DARK_HOLE_MIN_CELL_WINDOWS: f32 = 1.5;

/// Fewest points of a hole border taken as a dark-bordered marker's candidate, for a window of
/// radius `r` (level pixels): its border cells at least [`DARK_HOLE_MIN_CELL_WINDOWS`] windows
/// wide, the hole `2r` narrower than the marker, and `2√2` points per side pixel (a square at
/// 45°). A narrower border has no light inside in the threshold image (the dark bands of both
/// its edges meet), and a shorter hole is text or clutter: without this limit clutter's holes
/// cost 14 % of the detection time (`markerloc bench detect`, the 640x480 set). Measured on the
/// `scripts/hard_light.py` shadow set, for 0.5, 1, 1.4, 2 and 3 windows: 0.795, 0.795, 0.795,
/// 0.790, 0.785; time +7 % at 1, +5 % at 1.4 and 2 (same run).
fn min_dark_hole_len(r: f32) -> usize {
    (2.83 * (DARK_HOLE_MIN_CELL_WINDOWS * 6.0 * (2.0 * r + 1.0) - 2.0 * r)).max(0.0) as usize
}

/// Corners of a quad found on pyramid level `k ≥ 1` (centres of its border pixels there) in
/// full-resolution coordinates, moved out to the centres of the outermost full-resolution
/// pixels of that border (the level pixel's edge is `2^(k−1)` full pixels out from its centre;
/// decoding and refinement add the last half pixel, as for a full-resolution quad).
fn level_corners_to_full(c: &[[f32; 2]; 4], k: usize) -> [[f32; 2]; 4] {
    let full = c.map(|p| pyramid::to_full(p, k));
    if k == 1 {
        decode::expand_half_pixel(&full)
    } else {
        decode::expand_by(&full, ((1usize << k) - 1) as f32 * 0.5)
    }
}
