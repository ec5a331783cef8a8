//! Video mode: search where the last frame's markers were, at the scale that found them, and the
//! whole frame only at a bounded period (ArUco 3's tracking, Romero-Ramírez et al. 2018).
//!
//! Input: the previous frame's markers (kept here) and this frame's capture time; output: this
//! frame's markers. Each previous marker gives a region of interest — its bounding box moved by
//! its last motion and grown by `margin_rate` × its side — clamped to the image; overlapping
//! regions are merged, and each is searched by [`Detector::detect_region`] at the whole
//! frame's scale, or (`shrink_rate` > 0, ArUco 3's scale) with the smallest marker wanted set
//! to `shrink_rate` × the smallest marker tracked in it, so the search runs on the coarsest
//! pyramid level that marker allows (bits and corners are always read at full resolution).
//!
//! A full-frame search runs instead when nothing is tracked, when `full_search_ms` of *capture
//! time* have passed since the last one (so a newly visible marker waits at most that long),
//! when capture time went backwards (a restarted source), and right after a tracked search
//! that found fewer markers than the frame before (a marker lost by tracking is looked for in
//! the whole frame at once) — not counting markers predicted within a quarter of their side of
//! the image border, which may be leaving the view (the full search rejects markers cut by the
//! border too; a marker lost there is found by the next periodic full search). Every decision depends only on capture times and detections,
//! never on the wall clock, so a recording replays identically.
//!
//! A tracked marker is first refined in place (`refine_in_place`, default): its corners are
//! refined straight from where its motion predicts them and its cells read there
//! ([`Detector::refine_tracked`]), with no threshold, border following or quad fit; only when
//! that fails (cells read another marker, corners moved more than 1.5 px, the marker crossed
//! the border or size limits) is its region searched. The two refinements start from different
//! corners and end up to 0.23 px apart on the 450-frame walk, the in-place ones slightly nearer
//! the truth (`tests/track_video.rs`).
//!
//! Buffers are allocated in [`Tracker::new`] for [`MAX_TRACKED`] markers; more markers than
//! that are searched for in the whole frame (the buffers then grow once to the most markers
//! seen). No allocation after warm-up, no panics.

use super::{Detector, Marker, StageTimings};
use crate::image::ImageView;

/// Most markers tracked; a frame with more falls back to the full search.
pub const MAX_TRACKED: usize = 64;

/// Largest corner move (px, each axis) from the predicted position that an in-place refinement
/// accepts: within the line search's reach (at least 1.5 px, see `refine`), so the corners are
/// the ones the search around the marker would have refined to.
const IN_PLACE_MAX_SHIFT_PX: f32 = 1.5;

/// Settings of the tracker (config `[tracking]`, `run --tracking on|off`).
///
/// Stored in a recording's setup; a recording made before tracking existed has none and
/// replays with tracking off, as it was made ([`TrackParams::off`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TrackParams {
    /// Search around the previous markers (false: every frame is a full search).
    pub enabled: bool,
    /// Longest capture time between two full-frame searches (ms): the worst delay before a
    /// newly visible marker is found.
    pub full_search_ms: f64,
    /// Region of interest around a marker: its bounding box grown by this × its side on each
    /// side, plus its motion since the frame before.
    pub margin_rate: f64,
    /// 0 (default): regions are searched at the whole frame's scale (same pyramid levels and
    /// windows), so a tracked marker's corners are the full search's. Above 0, ArUco 3's
    /// scale: the smallest marker looked for in a region is this fraction of the smallest one
    /// tracked in it (markers shrink as the robot moves away), which moves the search of
    /// large markers to coarser levels — faster, but the refinement then starts from coarser
    /// corners and ends up to ~0.1 px from the full search's (`tests/track_video.rs`).
    pub shrink_rate: f64,
    /// With nothing tracked, search the whole frame every frame (true, default), or only at
    /// the period (false: a frame without markers then costs nothing, a marker coming into an
    /// empty view waits up to `full_search_ms`).
    pub idle_full_search: bool,
    /// Refine a tracked marker's corners straight from where its motion predicts them and read
    /// its cells there ([`Detector::refine_tracked`]), searching its region only when that
    /// fails (true in a live run; a recording's setup without the field, made before it
    /// existed, replays with false, as it was made).
    #[serde(default)]
    pub refine_in_place: bool,
    /// Undo the edge bias of markers refined in place as the full search does (the edge ruler
    /// and, when on, the grid fit: `DetectorParams::edge_ruler`, `edge_model`), so that a
    /// gamma-encoded camera's tracked frames do not see markers a third of a pixel smaller than
    /// its full searches (true in a live run; a recording made before it existed replays with
    /// false, as it was made).
    #[serde(default)]
    pub in_place_edge_correction: bool,
}

impl Default for TrackParams {
    fn default() -> Self {
        Self {
            enabled: true,
            full_search_ms: crate::defaults::FULL_SEARCH_MS,
            margin_rate: 0.5,
            shrink_rate: 0.0,
            idle_full_search: true,
            refine_in_place: true,
            in_place_edge_correction: true,
        }
    }
}

impl TrackParams {
    /// Tracking off (what a recording without tracking settings was made with).
    pub fn off() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }

    /// Check every field; the error names it and its range.
    pub fn validate(&self) -> Result<(), TrackError> {
        let check = |name: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(TrackError::OutOfRange { name, v, lo, hi })
            }
        };
        check("full_search_ms", self.full_search_ms, 0.0, 60_000.0)?;
        check("margin_rate", self.margin_rate, 0.1, 4.0)?;
        if self.shrink_rate == 0.0 {
            return Ok(());
        }
        check("shrink_rate", self.shrink_rate, 0.1, 1.0)
    }
}

/// Invalid tracker settings.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrackError {
    #[error("tracking.{name} must be in [{lo}, {hi}] (got {v})")]
    OutOfRange {
        name: &'static str,
        v: f64,
        lo: f64,
        hi: f64,
    },
}

/// How the last frame was searched.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Search {
    /// The whole frame (tracking off, nothing tracked, the period was up, or a restart).
    #[default]
    Full,
    /// Only around the previous markers.
    Tracked,
    /// Around the previous markers, which found fewer, then the whole frame.
    TrackedThenFull,
}

/// A rectangle of the frame, `x0..x1 × y0..y1` (pixels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Roi {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

/// A region to search and the smallest marker tracked in it.
#[derive(Clone, Copy, Debug)]
struct Region {
    // Float bounds while merging; rounded and aligned when searched.
    b: [f32; 4],
    smallest: f32,
}

/// The tracker: the previous frame's markers, their motion, and its own buffers.
pub struct Tracker {
    params: TrackParams,
    prev: Vec<Marker>,
    /// Centre motion of `prev[i]` in px per µs of capture time (0 when seen once).
    vel: Vec<[f32; 2]>,
    prev_t_us: Option<u64>,
    last_full_us: Option<u64>,
    regions: Vec<Region>,
    out: Vec<Marker>,
    scratch_vel: Vec<[f32; 2]>,
    search: Search,
    timings: StageTimings,
    counts: [u64; 3],
}

impl Tracker {
    pub fn new(params: TrackParams) -> Result<Self, TrackError> {
        params.validate()?;
        Ok(Self::build(params))
    }

    /// A tracker that searches every frame whole (`run --tracking off`).
    pub fn off() -> Self {
        Self::build(TrackParams::off())
    }

    fn build(params: TrackParams) -> Self {
        Self {
            params,
            prev: Vec::with_capacity(MAX_TRACKED),
            vel: Vec::with_capacity(MAX_TRACKED),
            prev_t_us: None,
            last_full_us: None,
            regions: Vec::with_capacity(MAX_TRACKED),
            out: Vec::with_capacity(MAX_TRACKED),
            scratch_vel: Vec::with_capacity(MAX_TRACKED),
            search: Search::Full,
            timings: StageTimings::default(),
            counts: [0; 3],
        }
    }

    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// How the last frame was searched.
    pub fn search(&self) -> Search {
        self.search
    }

    /// Frames searched so far by kind: full, tracked, tracked then full (`Search as usize`).
    pub fn counts(&self) -> [u64; 3] {
        self.counts
    }

    /// Capture time of the last full-frame search (this frame's own when it had one).
    pub fn last_full_us(&self) -> Option<u64> {
        self.last_full_us
    }

    /// The last frame's markers.
    pub fn markers(&self) -> &[Marker] {
        &self.out
    }

    /// Stage timings of the last frame, summed over its searches.
    pub fn timings(&self) -> &StageTimings {
        &self.timings
    }

    /// Forget everything tracked: the next frame is a full search (a replay after frames
    /// the recorder dropped, a new camera).
    pub fn reset(&mut self) {
        self.prev.clear();
        self.vel.clear();
        self.prev_t_us = None;
        self.last_full_us = None;
    }

    /// This frame's markers, captured at `t_us` (µs, any monotonic clock the frames carry).
    pub fn detect(&mut self, det: &mut Detector, img: ImageView<'_>, t_us: u64) -> &[Marker] {
        self.out.clear();
        self.timings = StageTimings::default();
        let due = match (self.last_full_us, self.prev_t_us) {
            (Some(full), Some(prev)) => {
                t_us < prev || t_us.saturating_sub(full) as f64 >= self.params.full_search_ms * 1e3
            }
            _ => true,
        };
        let idle = self.prev.is_empty() && self.params.idle_full_search;
        let tracked = !idle && self.prev.len() <= MAX_TRACKED;
        self.search = if !self.params.enabled || due || !tracked {
            Search::Full
        } else {
            let leaving = self.search_regions(det, img, t_us);
            if self.out.len() + leaving < self.prev.len() {
                Search::TrackedThenFull
            } else {
                Search::Tracked
            }
        };
        if self.search != Search::Tracked {
            self.out.clear();
            det.detect(img);
            add(&mut self.timings, det.timings());
            self.out.extend_from_slice(det.markers());
            self.last_full_us = Some(t_us);
        }
        self.remember(t_us);
        self.counts[self.search as usize] += 1;
        &self.out
    }

    /// Search the merged regions around the previous markers into `out`.
    /// Returns how many of the previous markers are predicted at the image border (leaving:
    /// the full search would not find them either).
    fn search_regions(&mut self, det: &mut Detector, img: ImageView<'_>, t_us: u64) -> usize {
        let dt = self
            .prev_t_us
            .map_or(0.0, |p| t_us.saturating_sub(p) as f32);
        let (w, h) = (img.width() as f32, img.height() as f32);
        self.regions.clear();
        let edge = det.params().min_distance_to_border as f32 + 1.0;
        let mut leaving = 0;
        for (m, v) in self.prev.iter().zip(&self.vel) {
            let (mut b, side) = bounds(&m.corners);
            let (dx, dy) = (v[0] * dt, v[1] * dt);
            if self.params.refine_in_place {
                let predicted = m.corners.map(|c| [c[0] + dx, c[1] + dy]);
                let correct = self.params.in_place_edge_correction;
                let found = det.refine_tracked(img, m, &predicted, IN_PLACE_MAX_SHIFT_PX, correct);
                add(&mut self.timings, det.timings());
                if let Some(found) = found {
                    self.out.push(found);
                    continue;
                }
            }
            // Within a quarter of its side of the border: may be cut off by the next frame.
            let e = edge + 0.25 * side;
            if b[0] + dx < e || b[1] + dy < e || b[2] + dx > w - e || b[3] + dy > h - e {
                leaving += 1;
            }
            let grow = self.params.margin_rate as f32 * side + 2.0;
            b = [
                b[0] + dx.min(0.0) - grow,
                b[1] + dy.min(0.0) - grow,
                b[2] + dx.max(0.0) + grow,
                b[3] + dy.max(0.0) + grow,
            ];
            self.regions.push(Region {
                b: [b[0].max(0.0), b[1].max(0.0), b[2].min(w), b[3].min(h)],
                smallest: side,
            });
        }
        merge(&mut self.regions);
        let whole = det.params().smallest_marker_px(img.width(), img.height());
        for r in &self.regions {
            // Aligned to 8 px so the region's pyramid blocks are the frame's.
            let roi = Roi {
                x0: (r.b[0].max(0.0) as usize) & !7,
                y0: (r.b[1].max(0.0) as usize) & !7,
                x1: (r.b[2].ceil().max(0.0) as usize).min(img.width()),
                y1: (r.b[3].ceil().max(0.0) as usize).min(img.height()),
            };
            let min_px = if self.params.shrink_rate > 0.0 {
                f64::from(r.smallest) * self.params.shrink_rate
            } else {
                whole
            };
            det.detect_region(img, roi, min_px);
            add(&mut self.timings, det.timings());
            for m in det.markers() {
                let dup = self
                    .out
                    .iter()
                    .any(|o| o.id == m.id && o.dict == m.dict && corner_dist2(o, m) < 4.0);
                if !dup {
                    self.out.push(*m);
                }
            }
        }
        leaving
    }

    /// Keep this frame's markers (and their motion) for the next frame. After a full search
    /// the motion is forgotten, so that what follows a full search depends on that frame
    /// alone: a replay that lost the frames before (a gap in the recording) is exact again
    /// from the next full search on (`record::track_sync`).
    fn remember(&mut self, t_us: u64) {
        let dt = match self.prev_t_us {
            Some(p) if self.search == Search::Tracked => t_us.saturating_sub(p) as f32,
            _ => 0.0,
        };
        self.scratch_vel.clear();
        for m in &self.out {
            let c = centre(m);
            let v = self
                .prev
                .iter()
                .position(|p| p.id == m.id && p.dict == m.dict)
                .filter(|_| dt > 0.0)
                .map_or([0.0, 0.0], |i| {
                    let p = centre(&self.prev[i]);
                    [(c[0] - p[0]) / dt, (c[1] - p[1]) / dt]
                });
            self.scratch_vel.push(v);
        }
        self.prev.clear();
        self.prev.extend_from_slice(&self.out);
        std::mem::swap(&mut self.vel, &mut self.scratch_vel);
        self.prev_t_us = Some(t_us);
    }
}

fn add(sum: &mut StageTimings, t: &StageTimings) {
    sum.threshold += t.threshold;
    sum.contours += t.contours;
    sum.quads += t.quads;
    sum.decode += t.decode;
    sum.refine += t.refine;
    sum.candidates += t.candidates;
}

/// Bounding box `[x0, y0, x1, y1]` of the corners and the marker's side (mean edge length).
fn bounds(c: &[[f32; 2]; 4]) -> ([f32; 4], f32) {
    let mut b = [
        f32::INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NEG_INFINITY,
    ];
    let mut side = 0.0;
    for (i, p) in c.iter().enumerate() {
        b = [
            b[0].min(p[0]),
            b[1].min(p[1]),
            b[2].max(p[0]),
            b[3].max(p[1]),
        ];
        let q = c[(i + 1) % 4];
        side += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() / 4.0;
    }
    (b, side)
}

fn centre(m: &Marker) -> [f32; 2] {
    let c = &m.corners;
    [
        (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
        (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
    ]
}

fn corner_dist2(a: &Marker, b: &Marker) -> f32 {
    (0..4)
        .map(|k| {
            let (p, q) = (a.corners[k], b.corners[k]);
            (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)
        })
        .sum::<f32>()
        / 4.0
}

/// Merge overlapping regions (union box, smaller marker) until none overlap, in place.
fn merge(r: &mut Vec<Region>) {
    let overlap = |a: &Region, b: &Region| {
        a.b[0] < b.b[2] && b.b[0] < a.b[2] && a.b[1] < b.b[3] && b.b[1] < a.b[3]
    };
    let mut changed = true;
    while changed {
        changed = false;
        let mut i = 0;
        while i < r.len() {
            let mut j = i + 1;
            while j < r.len() {
                if overlap(&r[i], &r[j]) {
                    let b = r.swap_remove(j);
                    let a = &mut r[i];
                    a.b = [
                        a.b[0].min(b.b[0]),
                        a.b[1].min(b.b[1]),
                        a.b[2].max(b.b[2]),
                        a.b[3].max(b.b[3]),
                    ];
                    a.smallest = a.smallest.min(b.smallest);
                    changed = true;
                } else {
                    j += 1;
                }
            }
            i += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn region(b: [f32; 4], s: f32) -> Region {
        Region { b, smallest: s }
    }

    #[test]
    fn overlapping_regions_merge_into_their_union_and_keep_the_smaller_marker() {
        let mut r = vec![
            region([0.0, 0.0, 10.0, 10.0], 5.0),
            region([50.0, 50.0, 60.0, 60.0], 7.0),
            region([8.0, 8.0, 20.0, 20.0], 3.0),
            // Touches the merged first two only after the first merge.
            region([19.0, 0.0, 30.0, 5.0], 9.0),
        ];
        merge(&mut r);
        r.sort_by(|a, b| a.b[0].total_cmp(&b.b[0]));
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].b, [0.0, 0.0, 30.0, 20.0]);
        assert_eq!(r[0].smallest, 3.0);
        assert_eq!(r[1].b, [50.0, 50.0, 60.0, 60.0]);
    }

    #[test]
    fn settings_out_of_range_are_named() {
        assert!(TrackParams::default().validate().is_ok());
        let p = TrackParams {
            full_search_ms: f64::NAN,
            ..TrackParams::default()
        };
        assert!(p
            .validate()
            .unwrap_err()
            .to_string()
            .contains("full_search_ms"));
        let p = TrackParams {
            margin_rate: 0.0,
            ..TrackParams::default()
        };
        assert!(p.validate().is_err());
    }

    #[test]
    fn settings_recorded_before_in_place_refinement_replay_without_it() {
        // A recording's setup from before the field existed: replayed as it was made.
        let old: TrackParams = serde_json::from_str(
            r#"{"enabled":true,"full_search_ms":200.0,"margin_rate":0.5,"shrink_rate":0.0,"idle_full_search":true}"#,
        )
        .unwrap();
        assert!(old.enabled && !old.refine_in_place && !old.in_place_edge_correction);
        assert!(TrackParams::default().refine_in_place);
        assert!(TrackParams::default().in_place_edge_correction);
        let back: TrackParams =
            serde_json::from_str(&serde_json::to_string(&TrackParams::default()).unwrap()).unwrap();
        assert_eq!(back, TrackParams::default());
    }

    #[test]
    fn bounds_and_side_of_a_square() {
        let (b, s) = bounds(&[[1.0, 2.0], [11.0, 2.0], [11.0, 12.0], [1.0, 12.0]]);
        assert_eq!(b, [1.0, 2.0, 11.0, 12.0]);
        assert!((s - 10.0).abs() < 1e-6);
    }
}
