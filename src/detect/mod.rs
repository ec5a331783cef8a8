//! ArUco marker detection, in pure Rust, one module per stage:
//!
//! ```text
//! ImageView ─► [decimate: 2×2 mean, for the wide windows] ─► threshold (adaptive mean, one
//!              pass per window) ─► contours (Suzuki border following; the outer borders, or
//!              also the holes for inverted markers, that could be a quad) ─► quads (polygon
//!              fit, convex, 4 corners)
//!           ─► decode (cells through the homography at full resolution, Otsu, border test,
//!              dictionary lookup) ─► overlaps resolved ─► refine (line fit, full resolution)
//! ```
//! Every stage owns its buffers, which are reused from frame to frame: after the first frame of a
//! given size, `detect` does not allocate (tested with a counting allocator) when `threads == 1`.
//! With `threads > 1` a frame runs on a rayon pool: the search's passes ([`search`]) at the
//! same time, the first pyramid level and the threshold rows by bands, border following by
//! bands when there are more threads than passes ([`contours::Contours::find_par`]), decoding
//! and refinement by marker; the markers
//! are identical, bit for bit, to one thread's (`tests/detect_threads.rs`), and rayon's job
//! hand-over (and the collection of refined markers) allocates.
//! Conventions are OpenCV's: pixel centres at integer coordinates, corners in the marker's
//! canonical order top-left, top-right, bottom-right, bottom-left (clockwise on screen), and the
//! rotation returned by `Dictionary::identify` applied as OpenCV does
//! (`std::rotate(begin, begin + 4 - r, end)`).

pub mod contours;
pub mod debug;
pub mod decimate;
pub mod decode;
pub mod edge_model;
pub mod params;
pub mod pyramid;
pub mod quads;
pub mod refine;
pub mod search;
pub mod threshold;
pub mod track;

pub use params::{CornerRefinement, DetectorParams};

use crate::dictionary::Dictionary;
use crate::image::ImageView;
use decode::{DecodeParams, Decoded};
use quads::Candidate;
use search::PassSearch;
use std::time::{Duration, Instant};

/// A detected marker.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Marker {
    pub id: u32,
    /// Index into [`Detector::dictionaries`].
    pub dict: usize,
    /// Top-left, top-right, bottom-right, bottom-left of the marker (outer edge of the border).
    pub corners: [[f32; 2]; 4],
    /// Bits corrected to match the dictionary code.
    pub hamming: u32,
    /// How cleanly the cells separate into black and white, 0..=1 (1: every cell at its
    /// class's level; corrected bits count against it). See `DetectorParams::min_confidence`.
    pub confidence: f32,
}

/// How long each stage of the last `detect` call took (summed over threshold windows).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    pub threshold: Duration,
    pub contours: Duration,
    pub quads: Duration,
    pub decode: Duration,
    pub refine: Duration,
    /// Candidates (quads) that reached the decode stage.
    pub candidates: usize,
}

impl StageTimings {
    pub fn total(&self) -> Duration {
        self.threshold + self.contours + self.quads + self.decode + self.refine
    }
}

/// A candidate that decoded, waiting for overlap resolution and refinement.
#[derive(Clone, Copy, Debug)]
struct Found {
    cand: Candidate,
    dec: Decoded,
    keep: bool,
    /// Where the refinement starts (outer edge) when the candidate decoded only at its
    /// refined corners (`DetectorParams::decode_refined_retry`); else its vertices.
    start: Option<[[f32; 2]; 4]>,
}

/// The second reading at refined corners (`DetectorParams::decode_refined_retry`) is for
/// candidates that nearly decoded: at most this many border cells more than allowed read
/// white, or this many code bits more than corrected are wrong. Measured
/// (`examples/loss_stages.rs` on `scripts/bench_peers.py`'s tag36h11 1280x720 set and the
/// AprilTag photos): the two markers it brings back were 2 and 5 border cells over; the
/// marker-free clutter's rejected candidates are mostly 7 or more over, or flat.
const RETRY_MAX_BORDER_EXCESS: usize = 5;
/// ... and whose cells are small across at least one way (shortest side at most this many
/// pixels per cell), where a corner off by a pixel is off by half a cell: the markers it
/// brings back had 1.3–1.5 px cells (a 10 px marker, a 42 × 10 px foreshortened one); larger
/// candidates' corners are close enough already, and refining them cost more than the gate.
const RETRY_MAX_CODE_EXCESS: u32 = 2;
const RETRY_MAX_CELL_PX: f32 = 2.5;

/// The detector: dictionaries, parameters and every stage's reusable buffers.
pub struct Detector {
    dicts: Vec<Dictionary>,
    params: DetectorParams,
    /// The candidate search's passes, each with its own buffers (see [`search`]).
    passes: Vec<PassSearch>,
    /// Levels 1.. of the frame's 2×2-mean pyramid.
    pyramid: pyramid::Pyramid,
    candidates: Vec<Candidate>,
    decoded: Vec<Option<Decoded>>,
    /// Per candidate: the refined corners it decoded at on the second reading, if it did.
    retried: Vec<Option<[[f32; 2]; 4]>>,
    found: Vec<Found>,
    markers: Vec<Marker>,
    /// The edge ruler's reading of each marker of `markers` (same order).
    biases: Vec<Bias>,
    timings: StageTimings,
    /// With `threads > 1`: the frame's workers. Shared (`Arc`) so that [`Self::run`] can enter
    /// it while it borrows the detector.
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl Detector {
    /// A detector for `dicts` (at least one); fails on invalid parameters.
    pub fn new(dicts: Vec<Dictionary>, params: DetectorParams) -> crate::Result<Self> {
        params.validate()?;
        if dicts.is_empty() {
            crate::fail!("the detector needs at least one dictionary");
        }
        for d in &dicts {
            if d.marker_size == 0 || d.marker_size > 8 || d.is_empty() {
                crate::fail!(
                    "dictionary '{}': marker_size must be 1..=8 and it must have markers",
                    d.name
                );
            }
        }
        let pool = if params.threads > 1 {
            Some(std::sync::Arc::new(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(params.threads)
                    .thread_name(|i| format!("markerloc-detect-{i}"))
                    .build()?,
            ))
        } else {
            None
        };
        Ok(Self {
            dicts,
            params,
            passes: Vec::new(),
            pyramid: pyramid::Pyramid::default(),
            candidates: Vec::new(),
            decoded: Vec::new(),
            retried: Vec::new(),
            found: Vec::new(),
            markers: Vec::new(),
            biases: Vec::new(),
            timings: StageTimings::default(),
            pool,
        })
    }

    pub fn dictionaries(&self) -> &[Dictionary] {
        &self.dicts
    }
    pub fn params(&self) -> &DetectorParams {
        &self.params
    }
    /// Per-stage durations of the last [`Detector::detect`].
    /// The markers of the last [`Self::detect`] call.
    pub fn markers(&self) -> &[Marker] {
        &self.markers
    }

    pub fn timings(&self) -> &StageTimings {
        &self.timings
    }

    /// Detect markers in `img`. Never panics; does not allocate once it has seen a frame of the
    /// same size (with `threads == 1`).
    pub fn detect(&mut self, img: ImageView<'_>) -> &[Marker] {
        self.run(img, None)
    }

    /// [`Self::detect`] inside `roi` of `img` only, for markers of at least `min_marker_px`
    /// (which sets the pyramid level the candidates are searched on, as for a whole frame);
    /// corners in `img`'s coordinates. The tracker's search around the previous markers
    /// ([`track`]). An empty or out-of-frame `roi` finds nothing.
    pub fn detect_region(
        &mut self,
        img: ImageView<'_>,
        roi: track::Roi,
        min_marker_px: f64,
    ) -> &[Marker] {
        let (x1, y1) = (roi.x1.min(img.width()), roi.y1.min(img.height()));
        let start = roi.y0 * img.stride() + roi.x0;
        let sub = img.data().get(start..).and_then(|d| {
            ImageView::new(
                d,
                x1.saturating_sub(roi.x0),
                y1.saturating_sub(roi.y0),
                img.stride(),
            )
            .ok()
        });
        let Some(sub) = sub else {
            self.markers.clear();
            self.timings = StageTimings::default();
            return &self.markers;
        };
        let whole = self.params.min_marker_px;
        self.params.min_marker_px = min_marker_px.max(whole);
        self.run(sub, None);
        self.params.min_marker_px = whole;
        let (dx, dy) = (roi.x0 as f32, roi.y0 as f32);
        for m in &mut self.markers {
            for c in &mut m.corners {
                *c = [c[0] + dx, c[1] + dy];
            }
        }
        &self.markers
    }

    /// Video mode's shortcut for a marker of the frame before: refine its corners starting from
    /// `predicted` (its last corners moved by its motion, in its canonical order) instead of
    /// searching for it, and read its cells there. `Some` only when the cells read the same
    /// marker (dictionary, id, rotation and polarity) before and after the refinement, every
    /// refined corner is within `max_shift_px` of the prediction, and the marker passes the
    /// full search's size and image-border limits; otherwise the caller searches its region.
    /// It skips threshold, border following and the quad fit, which were most of a tracked
    /// frame after the refinement itself (`tests/track_video.rs`). With `correct_edges` the
    /// corners then get the full search's edge-bias correction (ruler, grid fit) from this
    /// marker's own edges. Timings: decode and refine.
    pub fn refine_tracked(
        &mut self,
        img: ImageView<'_>,
        prev: &Marker,
        predicted: &[[f32; 2]; 4],
        max_shift_px: f32,
        correct_edges: bool,
    ) -> Option<Marker> {
        let p = &self.params;
        self.timings = StageTimings::default();
        let dp = decode_params(p);
        let same = |d: &decode::Decoded| d.dict == prev.dict && d.id == prev.id && d.rotation == 0;
        let t0 = Instant::now();
        let before = decode::decode(img, predicted, &self.dicts, &dp).filter(same);
        let t1 = Instant::now();
        self.timings.decode = t1 - t0;
        let before = before?;
        let corners = if p.corner_refinement == CornerRefinement::Lines {
            let cells = self.dicts.get(prev.dict)?.marker_size + 2 * p.marker_border_bits;
            refine::refine_corners(img, predicted, cells, !before.inverted, p.edge_gamma as f32)
        } else {
            *predicted
        };
        let t2 = Instant::now();
        self.timings.refine = t2 - t1;
        let moved = corners.iter().zip(predicted).any(|(a, b)| {
            !((a[0] - b[0]).abs() <= max_shift_px && (a[1] - b[1]).abs() <= max_shift_px)
        });
        // The full search's limits: contour length and distance to the image border.
        let (w, h) = (img.width() as f32, img.height() as f32);
        let edge = p.min_distance_to_border as f32;
        let inside = corners.iter().all(|c| {
            c[0] >= edge && c[1] >= edge && c[0] <= w - 1.0 - edge && c[1] <= h - 1.0 - edge
        });
        let perimeter: f32 = (0..4)
            .map(|i| {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
            })
            .sum();
        let big_enough =
            f64::from(perimeter) >= 4.0 * p.smallest_marker_px(img.width(), img.height());
        if moved || !inside || !big_enough {
            return None;
        }
        let after = decode::decode(img, &corners, &self.dicts, &dp)
            .filter(|d| same(d) && d.inverted == before.inverted);
        self.timings.decode += t2.elapsed();
        let after = after?;
        let mut marker = Marker {
            id: after.id,
            dict: after.dict,
            corners,
            hamming: after.hamming,
            confidence: after.confidence,
        };
        if correct_edges && p.edge_ruler && p.corner_refinement == CornerRefinement::Lines {
            // As the full search does, with this marker's own reading only (a full search
            // falls back on the frame's other markers for markers too small for the ruler).
            let t3 = Instant::now();
            let edges = EdgeReading {
                cells: self.dicts[prev.dict].marker_size + 2 * p.marker_border_bits,
                inverted: after.inverted,
                gamma: p.edge_gamma as f32,
                model: p.edge_model,
                border: p.marker_border_bits,
            };
            let bias = edges.read(img, &mut marker.corners, &self.dicts[prev.dict], after.id);
            correct_edge_bias(std::slice::from_mut(&mut marker), &[bias]);
            self.timings.refine += t3.elapsed();
        }
        Some(marker)
    }

    /// [`Self::detect`], also picturing every stage into `out` (see [`debug`]): same stages,
    /// same markers.
    pub fn detect_debug(&mut self, img: ImageView<'_>, out: &mut debug::StageImages) -> &[Marker] {
        self.run(img, Some(out))
    }

    /// One frame. With a pool the whole frame runs on one of its workers: the parallel stages
    /// inside then split their work with `join`/`scope` from a worker, so a job no idle worker
    /// has taken yet is run by the worker that made it (work stealing) instead of waiting for
    /// a sleeping thread to wake, and the caller's thread is handed over once per frame instead
    /// of once per parallel stage (measured: with the hand-over per stage, a band's job waited
    /// up to 4 ms for its worker and two threads were no faster than one; `scripts/bench_threads.py`).
    fn run(&mut self, img: ImageView<'_>, debug: Option<&mut debug::StageImages>) -> &[Marker] {
        match self.pool.clone() {
            Some(pool) => pool.install(|| self.run_here(img, debug)),
            None => self.run_here(img, debug),
        }
        &self.markers
    }

    fn run_here(&mut self, img: ImageView<'_>, mut debug: Option<&mut debug::StageImages>) {
        let p = &self.params;
        let mut t = StageTimings::default();
        self.markers.clear();
        self.candidates.clear();
        let (w, h) = (img.width(), img.height());
        let side = w.max(h) as f64;
        let smallest = p.smallest_marker_px(w, h);
        let min_len = (4.0 * smallest).max(4.0) as usize;
        let max_len = (p.max_marker_perimeter_rate * side) as usize;

        // 1–3. Threshold, follow borders, keep convex quads, once per pass of the plan: the
        // small window on the base level of the pyramid, the wide ones on coarser levels. The
        // passes are independent (`search`): with a pool they run at the same time, and their
        // candidates are joined in pass order, as one thread finds them.
        let plan = pyramid::plan(p, w, h);
        let pool = self.pool.as_deref();
        let t0 = Instant::now();
        self.pyramid.build(img, plan.top(), pool);
        t.threshold += t0.elapsed();
        let n = plan.passes.len();
        if self.passes.len() < n {
            self.passes.resize_with(n, PassSearch::default);
        }
        let len = search::Lengths {
            smallest,
            min: min_len,
            max: max_len,
        };
        let pyr = &self.pyramid;
        let searches = &mut self.passes[..n];
        match pool {
            Some(pool) if debug.is_none() && n > 1 => {
                use rayon::prelude::*;
                let threads = search::Threads {
                    pool: Some(pool),
                    banded_contours: pool.current_num_threads() > n,
                };
                searches
                    .par_iter_mut()
                    .zip(plan.passes.as_slice())
                    .enumerate()
                    .with_max_len(1)
                    .for_each(|(k, (s, pass))| {
                        s.run(p, *pass, k, pyr.level(img, pass.level), len, threads, None)
                    });
            }
            _ => {
                let threads = search::Threads {
                    pool,
                    banded_contours: true,
                };
                for (k, (s, pass)) in searches.iter_mut().zip(&plan.passes).enumerate() {
                    let src = pyr.level(img, pass.level);
                    s.run(p, *pass, k, src, len, threads, debug.as_deref_mut());
                }
            }
        }
        // With a pool the passes' times are added up: CPU spent per stage, not wall time.
        for s in searches.iter() {
            self.candidates.extend_from_slice(&s.candidates);
            t.threshold += s.threshold_time;
            t.contours += s.contours_time;
            t.quads += s.quads_time;
        }
        if p.adaptive_thresh_win_size_min < p.adaptive_thresh_win_size_max {
            drop_repeats(&mut self.candidates);
        }
        t.candidates = self.candidates.len();

        // 4. Decode every candidate (in parallel when asked; the order of results is fixed).
        let t0 = Instant::now();
        let dp = decode_params(p);
        self.decoded.clear();
        self.decoded.resize(self.candidates.len(), None);
        let dicts = &self.dicts;
        let decode_one =
            |c: &Candidate| decode::decode(img, &decode::expand_half_pixel(&c.corners), dicts, &dp);
        match &self.pool {
            Some(pool) if self.candidates.len() > 8 => {
                use rayon::prelude::*;
                let cands = &self.candidates;
                pool.install(|| {
                    self.decoded
                        .par_iter_mut()
                        .zip(cands.par_iter())
                        .for_each(|(out, c)| *out = decode_one(c));
                });
            }
            _ => {
                for (out, c) in self.decoded.iter_mut().zip(&self.candidates) {
                    *out = decode_one(c);
                }
            }
        }
        self.retried.clear();
        self.retried.resize(self.candidates.len(), None);
        if p.decode_refined_retry && p.corner_refinement == CornerRefinement::Lines {
            retry_at_refined(
                img,
                &self.candidates,
                &mut self.decoded,
                &mut self.retried,
                dicts,
                p,
                &dp,
            );
        }
        self.found.clear();
        for ((c, d), r) in self.candidates.iter().zip(&self.decoded).zip(&self.retried) {
            if let Some(dec) = d {
                self.found.push(Found {
                    cand: *c,
                    dec: *dec,
                    keep: true,
                    start: *r,
                });
            }
        }
        resolve_overlaps(&mut self.found, p.min_marker_distance_rate);
        t.decode = t0.elapsed();
        if let Some(d) = debug {
            // `found` holds the decoded candidates in candidate order.
            let mut kept = self.found.iter().map(|f| f.keep);
            let fates = self
                .decoded
                .iter()
                .map(|dec| match (dec, dec.is_some().then(|| kept.next())) {
                    (Some(_), Some(Some(true))) => debug::CandidateFate::Kept,
                    (Some(_), _) => debug::CandidateFate::Duplicate,
                    (None, _) => debug::CandidateFate::Rejected,
                })
                .collect();
            let m = self.dicts[0].marker_size + 2 * p.marker_border_bits;
            d.candidates(img, &self.candidates, fates, m, &dp);
        }

        // 5. Canonical corner order, then sub-pixel refinement.
        let t0 = Instant::now();
        let border = p.marker_border_bits;
        let refine = p.corner_refinement;
        let gamma = p.edge_gamma as f32;
        let ruler = p.edge_ruler;
        let model = p.edge_ruler && p.edge_model;
        let (dicts, pyr) = (&self.dicts, &self.pyramid);
        let marker_of = |f: &Found| {
            let r = f.dec.rotation as usize % 4;
            let c = &f.cand.vertices;
            let mut corners: [[f32; 2]; 4] = std::array::from_fn(|i| c[(i + 4 - r) % 4]);
            let mut bias = Bias::default();
            if refine == CornerRefinement::Lines {
                let cells = dicts[f.dec.dict].marker_size + 2 * border;
                let mut start = decode::expand_half_pixel(&corners);
                let mut level = f.cand.level as usize;
                if let Some(s) = f.start {
                    // Already refined (one round, at full resolution) to decode it.
                    start = std::array::from_fn(|i| s[(i + 4 - r) % 4]);
                    level = 0;
                }
                // A candidate from level k ≥ 2 is a few full pixels off: refined on each finer
                // level in turn, so that each step starts within the reach of the line search.
                for k in (1..level).rev() {
                    if let Some(v) = pyr.level(img, k) {
                        let at = start.map(|c| pyramid::from_full(c, k));
                        let r = refine::refine_corners(v, &at, cells, !f.dec.inverted, gamma);
                        start = r.map(|c| pyramid::to_full(c, k));
                    }
                }
                corners = refine::refine_corners(img, &start, cells, !f.dec.inverted, gamma);
                if ruler {
                    let dict = &dicts[f.dec.dict];
                    let edges = EdgeReading {
                        cells,
                        inverted: f.dec.inverted,
                        gamma,
                        model,
                        border,
                    };
                    bias = edges.read(img, &mut corners, dict, f.dec.id);
                }
            }
            (
                Marker {
                    id: f.dec.id,
                    dict: f.dec.dict,
                    corners,
                    hamming: f.dec.hamming,
                    confidence: f.dec.confidence,
                },
                bias,
            )
        };
        self.biases.clear();
        // Markers are refined independently: in parallel when asked (in the same order).
        match &self.pool {
            Some(pool) if self.found.iter().filter(|f| f.keep).nth(1).is_some() => {
                use rayon::prelude::*;
                let found = &self.found;
                let both: Vec<(Marker, Bias)> =
                    pool.install(|| found.par_iter().filter(|f| f.keep).map(marker_of).collect());
                for (m, b) in both {
                    self.markers.push(m);
                    self.biases.push(b);
                }
            }
            _ => {
                for f in self.found.iter().filter(|f| f.keep) {
                    let (m, b) = marker_of(f);
                    self.markers.push(m);
                    self.biases.push(b);
                }
            }
        }
        if ruler {
            correct_edge_bias(&mut self.markers, &self.biases);
        }
        t.refine = t0.elapsed();
        self.timings = t;
    }
}

/// The second reading of candidates that nearly decoded (see
/// `DetectorParams::decode_refined_retry`): each is refined at full resolution from its
/// corners (the first, wide round of the refinement only) and decoded again there; `decoded[i]` and `retried[i]` (the
/// refined corners, outer edge) are set when that decodes. Candidates of a marker already
/// decoded (centroid within an eighth of its perimeter) are not tried. Sequential (few
/// candidates reach it), so the results do not depend on the thread count.
fn retry_at_refined(
    img: ImageView<'_>,
    candidates: &[Candidate],
    decoded: &mut [Option<Decoded>],
    retried: &mut [Option<[[f32; 2]; 4]>],
    dicts: &[Dictionary],
    p: &DetectorParams,
    dp: &DecodeParams,
) {
    let Some(first) = dicts.first() else {
        return;
    };
    let cells = first.marker_size + 2 * p.marker_border_bits;
    let gamma = p.edge_gamma as f32;
    // The gate reads one sample per cell: a quarter of a full reading's, on every candidate
    // that did not decode (most of them clutter).
    let gate = DecodeParams {
        samples_per_cell: 1,
        ..*dp
    };
    let centre = |c: &[[f32; 2]; 4]| {
        let s = c.iter().fold([0f32; 2], |a, q| [a[0] + q[0], a[1] + q[1]]);
        [s[0] / 4.0, s[1] / 4.0]
    };
    for i in 0..candidates.len() {
        let c = &candidates[i];
        if decoded[i].is_some() || c.level > 1 {
            continue;
        }
        let m = centre(&c.corners);
        let near_found = candidates.iter().zip(decoded.iter()).any(|(o, d)| {
            let q = centre(&o.corners);
            let lim = 0.125 * o.perimeter;
            d.is_some() && (q[0] - m[0]).powi(2) + (q[1] - m[1]).powi(2) < lim * lim
        });
        if near_found {
            continue;
        }
        let shortest = (0..4)
            .map(|k| {
                let (a, b) = (c.corners[k], c.corners[(k + 1) % 4]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .fold(f32::INFINITY, f32::min);
        if shortest > RETRY_MAX_CELL_PX * cells as f32 {
            continue;
        }
        let start = decode::expand_half_pixel(&c.corners);
        let close = match decode::diagnose(img, &start, first, &gate) {
            decode::Verdict::Border { white, allowed } => {
                white <= allowed + RETRY_MAX_BORDER_EXCESS
            }
            decode::Verdict::Code { hamming, max_err } => {
                hamming <= max_err.saturating_add(RETRY_MAX_CODE_EXCESS)
            }
            _ => false,
        };
        if !close {
            continue;
        }
        let dark_inside = !(c.hole && p.detect_inverted_marker);
        let r = refine::refine_corners_coarse(img, &start, cells, dark_inside, gamma);
        if r == start {
            continue;
        }
        if let Some(d) = decode::decode(img, &r, dicts, dp) {
            if d.inverted == dark_inside {
                continue;
            }
            decoded[i] = Some(d);
            retried[i] = Some(r);
        }
    }
}

/// The decode stage's settings from the detector's.
pub fn decode_params(p: &DetectorParams) -> DecodeParams {
    DecodeParams {
        border_bits: p.marker_border_bits,
        samples_per_cell: p.perspective_remove_pixel_per_cell,
        margin: p.perspective_remove_ignored_margin_per_cell as f32,
        max_border_error_rate: p.max_erroneous_bits_in_border_rate,
        min_std_dev: p.min_otsu_std_dev as f32,
        error_correction_rate: p.error_correction_rate,
        detect_inverted: p.detect_inverted_marker,
        min_confidence: p.min_confidence as f32,
        local_levels_min_clearance: p.local_levels_min_clearance as f32,
        local_levels_directional: p.local_levels_directional,
        sharpening: p.decode_sharpening as f32,
        sharpen_max_cell_px: p.sharpen_max_cell_px as f32,
    }
}

/// What the edge ruler ([`refine::edge_bias`]) read on one marker.
#[derive(Clone, Copy, Debug, Default)]
struct Bias {
    /// The corners were refined (and the ruler is on): they may be corrected.
    refined: bool,
    /// +1 when the dark side of the outer edge is inside (moving the sides outwards undoes the
    /// bias), −1 for inverted markers.
    outward: f32,
    /// `(b, weight)` measured on this marker, if its cells were large enough.
    measured: Option<(f32, f32)>,
    /// The corners refitted by the blurred-grid model (cells too small for the ruler): they
    /// replace the refined ones and take no further correction.
    refitted: bool,
}

/// How to read the edges of one refined marker for [`correct_edge_bias`].
struct EdgeReading {
    /// Cells across the marker, border included.
    cells: usize,
    inverted: bool,
    gamma: f32,
    /// Refit the corners of markers too small for the ruler ([`small_marker_corners`]).
    model: bool,
    border: usize,
}

impl EdgeReading {
    /// The ruler's reading of the marker, or (too small for it, dark-bordered and `model`) its
    /// corners refitted by the blurred-grid model in place.
    fn read(
        &self,
        img: ImageView<'_>,
        corners: &mut [[f32; 2]; 4],
        dict: &Dictionary,
        id: u32,
    ) -> Bias {
        let mut bias = Bias {
            refined: true,
            outward: if self.inverted { -1.0 } else { 1.0 },
            measured: refine::edge_bias(img, corners, self.cells, !self.inverted, self.gamma),
            refitted: false,
        };
        if self.model && bias.measured.is_none() && !self.inverted {
            if let Some(c) = small_marker_corners(img, corners, dict, id, self.border) {
                *corners = c;
                bias.refitted = true;
            }
        }
        bias
    }
}

/// The corners of a dark-bordered marker too small for the ruler, from the blurred-grid model
/// of its decoded cells ([`edge_model`]).
fn small_marker_corners(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    dict: &Dictionary,
    id: u32,
    border: usize,
) -> Option<[[f32; 2]; 4]> {
    let code = *dict.codes.get(id as usize)?;
    let (black, k) = edge_model::black_cells(code, dict.marker_size, border)?;
    edge_model::fitted_corners(img, corners, &black[..k * k], k)
}

/// Undo the edge bias: each marker's sides move by its own reading (the ruler's, or for cells
/// too small for it the blurred-grid model's), or, for markers with neither, by the weighted
/// mean of the ruler's readings of the frame's other markers (the bias follows the blur and the
/// gamma, which are the camera's, not the marker's). A frame with no reading leaves its
/// corners as refined.
fn correct_edge_bias(markers: &mut [Marker], biases: &[Bias]) {
    let (mut sw, mut swb) = (0f32, 0f32);
    for b in biases {
        if let Some((v, w)) = b.measured {
            sw += w;
            swb += w * v;
        }
    }
    let frame = (sw > 0.0).then(|| swb / sw);
    for (m, b) in markers.iter_mut().zip(biases) {
        if !b.refined || b.refitted {
            continue;
        }
        if let Some(v) = b.measured.map(|(v, _)| v).or(frame) {
            m.corners = refine::move_sides(&m.corners, b.outward * v);
        }
    }
}

/// Two decoded candidates closer than `rate` × the smaller perimeter (mean corner distance, best
/// cyclic alignment) are one marker seen twice: the outer and inner edge of its border, or two
/// threshold windows. Keep the one whose contour kind fits its polarity, then the clearly larger one; between near-equal ones, the lower Hamming
/// distance, then the larger.
fn resolve_overlaps(found: &mut [Found], rate: f64) {
    for i in 0..found.len() {
        for j in i + 1..found.len() {
            if !found[i].keep || !found[j].keep {
                continue;
            }
            let (a, b) = (&found[i].cand, &found[j].cand);
            let lim = rate as f32 * a.perimeter.min(b.perimeter);
            if mean_corner_dist2(&a.corners, &b.corners) >= lim * lim {
                continue;
            }
            let (pa, pb) = (a.perimeter, b.perimeter);
            let (ha, hb) = (found[i].dec.hamming, found[j].dec.hamming);
            // A dark-bordered marker's edge is an outer border, a light-bordered one's a hole.
            let (ra, rb) = (
                a.hole == found[i].dec.inverted,
                b.hole == found[j].dec.inverted,
            );
            let keep_a = if ra != rb {
                ra
            } else if pa > 1.1 * pb {
                true
            } else if pb > 1.1 * pa {
                false
            } else if ha != hb {
                ha < hb
            } else {
                pa >= pb
            };
            if keep_a {
                found[j].keep = false;
            } else {
                found[i].keep = false;
            }
        }
    }
}

/// Several threshold windows find the same quad again and again: keep the first of candidates
/// whose corners lie (on average) within 0.3 px of another's (decoding it twice would give the same).
fn drop_repeats(c: &mut Vec<Candidate>) {
    let mut kept = 0;
    for i in 0..c.len() {
        let dup = c[..kept].iter().any(|k| {
            k.hole == c[i].hole && mean_corner_dist2(&k.corners, &c[i].corners) < 0.3 * 0.3
        });
        if !dup {
            c[kept] = c[i];
            kept += 1;
        }
    }
    c.truncate(kept);
}

fn mean_corner_dist2(a: &[[f32; 2]; 4], b: &[[f32; 2]; 4]) -> f32 {
    (0..4)
        .map(|s| {
            (0..4)
                .map(|k| {
                    let (p, q) = (a[k], b[(k + s) % 4]);
                    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)
                })
                .sum::<f32>()
                / 4.0
        })
        .fold(f32::INFINITY, f32::min)
}
