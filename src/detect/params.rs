//! Detector parameters: OpenCV's `DetectorParameters` names where the meaning is the same, with
//! defaults chosen (and measured) for this detector rather than copied.

/// How corners are refined after a candidate has been decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum CornerRefinement {
    /// Corners of the polygon fitted to the pixel contour (integer pixel centres of the border
    /// pixels, like OpenCV's `CORNER_REFINE_NONE`).
    None,
    /// Fit a straight line to sub-pixel edge points along each side and intersect neighbouring
    /// sides. Uses every pixel of the edge rather than a small window around the corner, so it
    /// is more accurate than `cornerSubPix` and unaffected by the blur of the corner itself.
    #[default]
    Lines,
}

/// Parameters of [`super::Detector`]. All rates are relative to the larger image side or to the
/// candidate's perimeter exactly as in OpenCV.
///
/// A recording's setup stores these; a field missing there (a recording made before the field
/// existed) takes its default, which is how the detector behaved before it existed.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DetectorParams {
    /// Smallest adaptive-threshold window (odd, ≥ 3). The image is thresholded once per window
    /// size from min to max in `step` increments (OpenCV: 3, 13, 23). Here two windows, 5 and
    /// 21, the 5 px one at full resolution and the 21 px one on the half-resolution frame (see
    /// `half_resolution_min_window`): one full-resolution pass is what makes this detector five
    /// times faster than OpenCV. Measured (recall on the rendered sets of 500 DICT_4X4_50
    /// markers at 640x480 / 200 DICT_6X6_250 at 1280x720, in brackets markers under 30 px; GT
    /// tags found on the three AprilTag photos): these defaults 0.972 (0.908) / 0.940 (0.774),
    /// 37 tags; OpenCV 0.954 (0.850) / 0.940 (0.774), 36; three windows 5, 15, 25 (the
    /// previous default, 1.2× the time) the same recall and corners, 38 tags; a second window
    /// of 15 instead of 21 36 tags, of 17–27 37; OpenCV's windows with 3 and 13 at full
    /// resolution 0.976 (0.922) / 0.950 (0.811), 40 tags, for about 1.5× the time; 3 full +
    /// 13, 23 half 0.970 / 0.935 (below OpenCV); a 7 px full-resolution window 0.964 (0.882),
    /// 34 tags. The full-resolution window decides the small markers; more half-resolution
    /// windows (5, 11, 17, 23 or 5, 13, 21, 29) change nothing on the rendered sets.
    pub adaptive_thresh_win_size_min: usize,
    /// Largest adaptive-threshold window (odd, ≤ 255; box sums are kept in 16 bits).
    pub adaptive_thresh_win_size_max: usize,
    /// Step between window sizes (≥ 1).
    pub adaptive_thresh_win_size_step: usize,
    /// A pixel is dark (candidate border) when it is at least this much below its local mean.
    pub adaptive_thresh_constant: f64,
    /// Lower the constant where the local contrast is low (faint prints, shadowed markers):
    /// per pixel, `clamp(rate · (max − min of the 2×2 block means around it),
    /// adaptive_thresh_constant_min, adaptive_thresh_constant)` (see `threshold::Constant`).
    /// 0 = the fixed constant everywhere. Default 0.05 with min 2 and flat 15
    /// (`scripts/hard_light.py --count 40`): faint prints 0.640 → 0.930 (OpenCV 0.775), shadows
    /// 0.710 → 0.720, glare 0.880 → 0.890, no more false detections; the standard sets 0.988
    /// (unchanged) and 0.960 → 0.965; about 19 % more detection time on the 640x480 set
    /// (threshold 0.10 → 0.20 ms, border following +0.05 ms: `markerloc bench detect`, A/B).
    /// Flat 10 finds 0.950 of the faint prints but costs border following another 0.1 ms.
    /// A recording made before this was on by default has no such field and replays without
    /// it (`#[serde(default)]` here: 0, off), as it was made.
    #[serde(default)]
    pub adaptive_thresh_contrast_rate: f64,
    /// The least constant a low-contrast window gets (with `adaptive_thresh_contrast_rate`).
    pub adaptive_thresh_constant_min: f64,
    /// Windows whose grey-level range is below this are flat (noise) and keep the full
    /// constant (with `adaptive_thresh_contrast_rate`).
    pub adaptive_thresh_flat_range: f64,
    /// Threshold windows at least this wide (px) search for candidates on the half-resolution
    /// (2×2 mean) frame with a window of half the size, a quarter of the pixels to label; their
    /// corners are mapped back, and bits and refined corners are always read at full
    /// resolution. Small windows find small markers and need full resolution: every window at
    /// half resolution loses a third of the markers under 30 px (a small marker's one-cell
    /// quiet zone blurs into the clutter at half resolution). See the window sizes above.
    pub half_resolution_min_window: usize,
    /// Minimum contour length as a fraction of the larger image side (OpenCV: 0.03), unless
    /// `min_marker_px` is set.
    pub min_marker_perimeter_rate: f64,
    /// Smallest marker side to find, in full-resolution pixels; 0 (the default) = a quarter of
    /// `min_marker_perimeter_rate` × the larger image side, OpenCV's limit (4.8 px at 640x480,
    /// 35 px at 4608x3456). Smaller values find smaller markers in large frames, and keep the
    /// search on finer pyramid levels (slower).
    pub min_marker_px: f64,
    /// The candidate search runs on the coarsest level of the 2×2-mean pyramid at which the
    /// smallest wanted marker is still at least this wide (level pixels), its wide threshold
    /// windows one level coarser (see `src/detect/pyramid.rs`). The fixed windows then keep
    /// their measured proportion to the markers at every image size. With the default 12 the
    /// search stays at full resolution up to 2559 px wide frames (so 640x480 and 1280x720 run
    /// exactly the windows measured below) and moves one level down for 4K, 12 MP and 16 MP.
    pub search_marker_px: f64,
    /// Wide windows also run on every further level down while the level before is wider
    /// than this (shorter side, level pixels): a marker filling a 16 MP frame has a border too
    /// thick for the wide window on the first coarse level. 600 keeps one coarse level for
    /// everything up to 1920x1080.
    pub coarse_search_max_side: usize,
    /// Maximum contour length as a fraction of the larger image side (OpenCV: 4.0).
    pub max_marker_perimeter_rate: f64,
    /// Douglas–Peucker tolerance as a fraction of the contour length (OpenCV: 0.03).
    pub polygonal_approx_accuracy_rate: f64,
    /// Minimum side of a quad as a fraction of its contour length (OpenCV: 0.05).
    pub min_corner_distance_rate: f64,
    /// Most polygon vertices (Douglas–Peucker, `polygonal_approx_accuracy_rate`) a contour may
    /// have and still become a candidate, reduced to its four straightest sides (see
    /// `quads`): a sheared marker's fit puts a vertex in the middle of a side, blurred or
    /// notched corners of small markers add one or two. 4 (or 0) is OpenCV's test: exactly
    /// four vertices. Default 6: measured (`scripts/bench_peers.py`'s sets, the standard sets,
    /// the AprilTag photos) 5, 6 and 8 find the same markers; each vertex more costs the quad
    /// fit time in clutter (640x480 standard set, `markerloc bench detect`: quad stage 0.105 ms
    /// at 4, 0.151 at 5, 0.158 at 6, 0.170 at 8, of about 1.05 ms in all).
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: 0, off), as it was made.
    #[serde(default)]
    pub quad_max_vertices: usize,
    /// Measure the smallest marker (`min_marker_px`, or OpenCV's `min_marker_perimeter_rate`
    /// as a side) on the candidate quad's sides rather than as a contour point count: an
    /// 8-connected contour has 4(s − 1) points for an axis-aligned square of side s, so the
    /// count limit (OpenCV's) dropped markers up to a pixel over the size asked for (at
    /// 1280x720, 9.6 px: tag36h11 markers of 10–10.6 px, `scripts/bench_peers.py`). Rotated
    /// markers have fewer points still (2√2(s − 1) at 45°) and keep that limit: taking them
    /// too doubled the quad fit's time in clutter.
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: false), as it was made.
    #[serde(default)]
    pub min_size_by_side: bool,
    /// Candidate corners where lines fitted to each side's contour points cross, rather than
    /// at the polygon's vertices (contour points, which a blurred or rounded corner puts up to
    /// a pixel inside the corner: half a cell of a 16 px tag36h11 marker, enough to read the
    /// wrong cells). Only the cells are read there: the corner refinement starts from the
    /// vertices, as without it (started from the crossings, it left corners 0.23 px inside on
    /// blurred (σ 1.5) gamma renders with `edge_gamma` 2.2 and no edge ruler,
    /// `tests/detect_gamma.rs`, and moved one AprilTag photo tag's corner 5 px out along a
    /// wavy border).
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: false), as it was made.
    #[serde(default)]
    pub quad_line_corners: bool,
    /// A contour that the quad fit refuses (a side with a notch several pixels deep, a spur at
    /// a corner: see `quads`) becomes a candidate from its convex hull when it fills at least
    /// this fraction of the hull's quad (its solidity); 0 = off. Needs `quad_max_vertices` > 4
    /// (contours of 40 points or more only, as the reduction). Default 0.9; measured
    /// (`scripts/bench_peers.py --sets t36-1280,photos,free`, the standard sets): the AprilTag
    /// photos 41 → 42 of 47 tags with it alone, the rest unchanged; 0.85 and 0.8 find the same.
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: 0, off), as it was made.
    #[serde(default)]
    pub quad_hull_solidity: f64,
    /// Minimum distance in pixels of any corner to the image border (OpenCV: 3).
    pub min_distance_to_border: usize,
    /// Two candidates whose corners are, on average, closer than this fraction of the smaller
    /// perimeter are the same marker (e.g. outer edge and inner edge of the black border); the
    /// larger one is kept. OpenCV's `minMarkerDistanceRate` (0.125 in OpenCV 5).
    pub min_marker_distance_rate: f64,
    /// Width of the marker border in cells (OpenCV: 1).
    pub marker_border_bits: usize,
    /// Samples per cell side when reading bits (the cell is read through the homography at
    /// `n × n` points, no warped image is built). OpenCV warps 4 px per cell. Measured on the
    /// rendered sets and the AprilTag photos: 2 finds exactly what 3 does (and no marker on 50
    /// rendered marker-free clutter images in three dictionaries), at 4/9 of the samples.
    pub perspective_remove_pixel_per_cell: usize,
    /// Fraction of the cell ignored on each side when reading it (OpenCV: 0.13).
    pub perspective_remove_ignored_margin_per_cell: f64,
    /// Fraction of border cells that may read white. OpenCV 5 allows 0.35, which lets many
    /// textured non-markers through to the id lookup; 0.04 (one wrong cell of a 6x6 border)
    /// is enough for real blur and keeps false positives out.
    pub max_erroneous_bits_in_border_rate: f64,
    /// Minimum standard deviation of the cell intensities; flatter candidates are rejected
    /// (OpenCV: 5).
    pub min_otsu_std_dev: f64,
    /// Fraction of the dictionary's correctable bits that is corrected (`⌊rate · max_correction_bits⌋`).
    /// OpenCV's 0.6 is known to produce wrong ids with its lax border test (0.35). Measured here
    /// (`scripts/bench_detect_vs_opencv.py`, `examples/detect_bench.rs`) with the strict border
    /// test above: 18 marker-free backgrounds × 10 dictionaries give 0 detections for every rate
    /// from 0 to 1 (1 with OpenCV's border rate 0.35 and 0.6); 144 markers in cluttered scenes
    /// give 0 wrong ids at 0.34, 0.6 and 1.0; on the real photos 0.5 finds the 2 AprilTags that
    /// need 2 corrected bits, which 0.34 misses. 0.5 is the default: it corrects those, and a
    /// wrong id then needs about three quarters of the minimum distance in bit errors.
    pub error_correction_rate: f64,
    /// When a candidate does not decode against one threshold, read it again against black and
    /// white levels that vary across it (the border cells and the quiet zone, for a shadow
    /// edge or glare across the marker; `decode::local_grid`), accepting it only if every
    /// data cell is at least this fraction of the local half-contrast from its threshold.
    /// 0 = off. Default 0.15 (`scripts/hard_light.py --count 40`: shadows 0.685 → 0.710,
    /// glare 0.855 → 0.880, no false detection; the standard sets 0.972 → 0.974 and 0.940,
    /// for under 1 % of the detection time).
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: off), as it was made.
    #[serde(default)]
    pub local_levels_min_clearance: f64,
    /// With local levels on, a candidate they do not decode is read once more against levels
    /// constant along one direction across the marker, the one along which the border's
    /// levels agree (a cast shadow's edge at any angle; `decode::directional_bits`). With
    /// `dark_hole_candidates`, `scripts/hard_light.py --count 40` shadows 0.765 → 0.800 (holes
    /// on, same run), no false detection, about 1 % of the detection time.
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: false), as it was made.
    #[serde(default)]
    pub local_levels_directional: bool,
    /// Candidates whose cells separate less cleanly than this are rejected (the confidence
    /// of `Marker::confidence`, 0..=1; 0 keeps everything that decodes).
    pub min_confidence: f64,
    /// Small candidates (cells at most `sharpen_max_cell_px` wide) whose cells decode to no
    /// code are read a second time with the cell means sharpened by this weight (AprilTag 3's
    /// `decode_sharpening`, same default 0.25): blur greys a 1.5–2.5 px cell towards its
    /// neighbours, and most small markers lost were lost there (their quads were found; the
    /// border test or the code failed even at the true corners: `examples/loss_stages.rs`).
    /// 0 turns the second reading off. Measured (`markerloc detect`, 0 against 0.25): the
    /// standard sets 0.972 (< 30 px 0.908) → 0.988 (0.961) at 640x480 and 0.940 (0.774) →
    /// 0.960 (0.849) at 1280x720, `scripts/bench_peers.py`'s tag36h11 640x480 set 0.867
    /// (< 20 px 0.38) → 0.922 (0.62), 0 wrong ids, for 3–5 % more CPU; 0.5 the same within a
    /// marker. Marker-free clutter (68 images × 6 dictionaries): one more detection, in
    /// DICT_4X4_1000 (1000 codes of 16 bits: the densest dictionary).
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: off), as it was made.
    #[serde(default)]
    pub decode_sharpening: f64,
    /// Largest cell (px) given the sharpened second reading: 4 finds what 8 finds; 2 loses
    /// most of the gain (tag36h11 640x480 0.883, the 640x480 standard set 0.972).
    pub sharpen_max_cell_px: f64,
    /// A candidate that does not decode but nearly does (a few border cells or code bits
    /// over the limits) is refined as a marker would be and read again at the refined
    /// corners: a small or strongly foreshortened marker's quad corners can be half a cell
    /// off, enough to read the wrong cells (`examples/loss_stages.rs`: "quad border /
    /// refined ok"). Needs `corner_refinement` `Lines`. Measured with the hull quads
    /// (`scripts/bench_peers.py --sets t36-1280,photos,free`): tag36h11 1280x720 94 → 95 of 100,
    /// the photos 42 → 43 of 47 (and 2 real tags their truth file does not list), the standard
    /// sets 0.990 → 0.996 and 0.975 → 0.985, no detection on marker-free images; about 3 % more
    /// instructions per 1280x720 frame, 8 % on the photos (valgrind, see README).
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: false), as it was made.
    #[serde(default)]
    pub decode_refined_retry: bool,
    /// Corner refinement method (on by default).
    pub corner_refinement: CornerRefinement,
    /// Gamma the image was stored with, for reading edges in light (see `refine`): 1 reads the
    /// stored values as light (default; right for linear images and the older renders), 2.2
    /// for cameras with an sRGB-like curve, whose blurred edges otherwise come out 0.4–1.4 px
    /// inside the marker (blur σ 0.5–2 px, `scripts/corner_bias.py`). Range 1..=3.
    pub edge_gamma: f64,
    /// Undo the edge bias measured on each marker's own cells (`refine::edge_bias`, on by
    /// default): blur followed by gamma encoding moves every edge towards its dark side, so
    /// corners come out inside the marker unless the gamma is known; the interior cell
    /// transitions of the (regular) grid tell by how much, without knowing the gamma. With
    /// `edge_gamma` given the edges are read in light and the ruler then measures (and removes)
    /// only what is left.
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: off), as it was made.
    #[serde(default)]
    pub edge_ruler: bool,
    /// For markers whose cells are too small for the ruler (under
    /// `refine::RULER_MIN_CELL_PX`), fit a blurred-grid model of the decoded marker to its
    /// pixels (`edge_model`: black and white, blur σ, gamma, edge offset) and undo the offset
    /// it finds (with `edge_ruler`): the far markers whose corners a gamma-encoded camera puts
    /// a third of a pixel inside. Off by default: it costs +15–30 % of detection time, and on
    /// `tests/map_measure.rs`'s γ 2.2 room (read with `edge_gamma` 2.2) the built map's shape
    /// is worse with it (6.1 mm aligned RMS against 3.8 mm; not yet understood). Opt in with
    /// `[detector] edge_model = true` or `--edge-model`.
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: off), as it was made.
    #[serde(default)]
    pub edge_model: bool,
    /// Also accept markers with a white border on a dark background.
    pub detect_inverted_marker: bool,
    /// Hole borders become candidates for dark-bordered markers too (moved out to where the
    /// marker's edge is, `search::dark_hole_expansion`): a cast shadow's edge or a glare spot's
    /// clipped side reaches the marker's outer edge in the threshold image and joins its
    /// outer border to its surroundings, which is then no quad, while the light inside of
    /// the black border, a hole of the same dark region, keeps the marker's shape. Only holes
    /// of wide enough borders, and not just inside a quad already found (`search.rs`).
    /// `scripts/hard_light.py --count 40`: shadows 0.715 → 0.765 (directional reading off).
    /// A recording made before this existed has no such field and replays without it
    /// (`#[serde(default)]` here: false), as it was made.
    #[serde(default)]
    pub dark_hole_candidates: bool,
    /// Worker threads for one frame (1 = run on the caller's thread, allocation-free; more:
    /// threshold, border following, decoding and refinement split over a pool, which
    /// allocates). Results do not depend on the number of threads (bit-identical corners).
    pub threads: usize,
}

impl Default for DetectorParams {
    fn default() -> Self {
        Self {
            adaptive_thresh_win_size_min: 5,
            adaptive_thresh_win_size_max: 21,
            adaptive_thresh_win_size_step: 16,
            adaptive_thresh_constant: 7.0,
            adaptive_thresh_contrast_rate: 0.05,
            adaptive_thresh_constant_min: 2.0,
            adaptive_thresh_flat_range: 15.0,
            half_resolution_min_window: 15,
            min_marker_perimeter_rate: 0.03,
            min_marker_px: 0.0,
            search_marker_px: 12.0,
            coarse_search_max_side: 600,
            max_marker_perimeter_rate: 4.0,
            polygonal_approx_accuracy_rate: 0.03,
            min_corner_distance_rate: 0.05,
            quad_max_vertices: 6,
            min_size_by_side: true,
            quad_line_corners: true,
            quad_hull_solidity: 0.9,
            min_distance_to_border: 3,
            min_marker_distance_rate: 0.125,
            marker_border_bits: 1,
            perspective_remove_pixel_per_cell: 2,
            perspective_remove_ignored_margin_per_cell: 0.2,
            max_erroneous_bits_in_border_rate: 0.04,
            min_otsu_std_dev: 5.0,
            error_correction_rate: 0.5,
            local_levels_min_clearance: 0.15,
            local_levels_directional: true,
            min_confidence: 0.0,
            decode_sharpening: 0.25,
            sharpen_max_cell_px: 4.0,
            decode_refined_retry: true,
            corner_refinement: CornerRefinement::Lines,
            edge_gamma: 1.0,
            edge_ruler: true,
            edge_model: false,
            detect_inverted_marker: false,
            dark_hole_candidates: true,
            threads: 1,
        }
    }
}

impl DetectorParams {
    /// Check every field; the error names the field and the allowed range.
    pub fn validate(&self) -> crate::Result<()> {
        let (lo, hi, st) = (
            self.adaptive_thresh_win_size_min,
            self.adaptive_thresh_win_size_max,
            self.adaptive_thresh_win_size_step,
        );
        if !(3..=255).contains(&lo) || hi > 255 || hi < lo {
            crate::fail!("adaptive_thresh_win_size_min/max must satisfy 3 <= min <= max <= 255 (got {lo}, {hi})");
        }
        if st == 0 {
            crate::fail!("adaptive_thresh_win_size_step must be >= 1");
        }
        let finite = |name: &str, v: f64, min: f64, max: f64| -> crate::Result<()> {
            if !v.is_finite() || v < min || v > max {
                crate::fail!("{name} must be in [{min}, {max}] (got {v})");
            }
            Ok(())
        };
        finite(
            "adaptive_thresh_constant",
            self.adaptive_thresh_constant,
            -255.0,
            255.0,
        )?;
        finite(
            "adaptive_thresh_contrast_rate",
            self.adaptive_thresh_contrast_rate,
            0.0,
            10.0,
        )?;
        finite(
            "adaptive_thresh_constant_min",
            self.adaptive_thresh_constant_min,
            -255.0,
            255.0,
        )?;
        finite(
            "adaptive_thresh_flat_range",
            self.adaptive_thresh_flat_range,
            0.0,
            256.0,
        )?;
        finite(
            "local_levels_min_clearance",
            self.local_levels_min_clearance,
            0.0,
            1.0,
        )?;
        finite(
            "min_marker_perimeter_rate",
            self.min_marker_perimeter_rate,
            0.0,
            16.0,
        )?;
        finite(
            "max_marker_perimeter_rate",
            self.max_marker_perimeter_rate,
            0.0,
            16.0,
        )?;
        finite("min_marker_px", self.min_marker_px, 0.0, 8192.0)?;
        finite("search_marker_px", self.search_marker_px, 1.0, 8192.0)?;
        if self.coarse_search_max_side < 16 {
            crate::fail!(
                "coarse_search_max_side must be >= 16 (got {})",
                self.coarse_search_max_side
            );
        }
        if self.max_marker_perimeter_rate < self.min_marker_perimeter_rate {
            crate::fail!("max_marker_perimeter_rate must be >= min_marker_perimeter_rate");
        }
        finite(
            "polygonal_approx_accuracy_rate",
            self.polygonal_approx_accuracy_rate,
            0.0,
            1.0,
        )?;
        finite(
            "min_corner_distance_rate",
            self.min_corner_distance_rate,
            0.0,
            1.0,
        )?;
        finite(
            "min_marker_distance_rate",
            self.min_marker_distance_rate,
            0.0,
            1.0,
        )?;
        if self.marker_border_bits == 0 || self.marker_border_bits > 4 {
            crate::fail!(
                "marker_border_bits must be 1..=4 (got {})",
                self.marker_border_bits
            );
        }
        if self.perspective_remove_pixel_per_cell == 0
            || self.perspective_remove_pixel_per_cell > 16
        {
            crate::fail!(
                "perspective_remove_pixel_per_cell must be 1..=16 (got {})",
                self.perspective_remove_pixel_per_cell
            );
        }
        finite(
            "perspective_remove_ignored_margin_per_cell",
            self.perspective_remove_ignored_margin_per_cell,
            0.0,
            0.45,
        )?;
        finite(
            "max_erroneous_bits_in_border_rate",
            self.max_erroneous_bits_in_border_rate,
            0.0,
            1.0,
        )?;
        finite("min_otsu_std_dev", self.min_otsu_std_dev, 0.0, 255.0)?;
        finite(
            "error_correction_rate",
            self.error_correction_rate,
            0.0,
            1.0,
        )?;
        finite("min_confidence", self.min_confidence, 0.0, 1.0)?;
        finite("quad_hull_solidity", self.quad_hull_solidity, 0.0, 1.0)?;
        finite("decode_sharpening", self.decode_sharpening, 0.0, 4.0)?;
        finite("sharpen_max_cell_px", self.sharpen_max_cell_px, 0.0, 1024.0)?;
        finite("edge_gamma", self.edge_gamma, 1.0, 3.0)?;
        if self.quad_max_vertices > super::quads::MAX_FIT_VERTICES {
            crate::fail!(
                "quad_max_vertices must be 0..={} (got {})",
                super::quads::MAX_FIT_VERTICES,
                self.quad_max_vertices
            );
        }
        if self.threads == 0 || self.threads > 256 {
            crate::fail!("threads must be 1..=256 (got {})", self.threads);
        }
        Ok(())
    }

    /// The smallest marker side wanted in a `w × h` frame (full-resolution pixels).
    pub fn smallest_marker_px(&self, w: usize, h: usize) -> f64 {
        if self.min_marker_px > 0.0 {
            self.min_marker_px
        } else {
            self.min_marker_perimeter_rate * w.max(h) as f64 / 4.0
        }
    }

    /// The odd window sizes to threshold with, OpenCV's loop (even sizes are rounded up).
    pub(crate) fn window_sizes(&self) -> impl Iterator<Item = usize> + '_ {
        (self.adaptive_thresh_win_size_min..=self.adaptive_thresh_win_size_max)
            .step_by(self.adaptive_thresh_win_size_step.max(1))
            .map(|w| (w | 1).min(255))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_are_named() {
        DetectorParams::default().validate().unwrap();
        let p = DetectorParams {
            error_correction_rate: f64::NAN,
            ..Default::default()
        };
        assert!(p
            .validate()
            .unwrap_err()
            .to_string()
            .contains("error_correction_rate"));
        let p = DetectorParams {
            adaptive_thresh_win_size_min: 2,
            ..Default::default()
        };
        assert!(p.validate().is_err());
        let p = DetectorParams {
            threads: 0,
            ..Default::default()
        };
        assert!(p.validate().unwrap_err().to_string().contains("threads"));
    }

    #[test]
    fn window_sizes_follow_opencv_loop() {
        let p = DetectorParams {
            adaptive_thresh_win_size_min: 3,
            adaptive_thresh_win_size_max: 23,
            adaptive_thresh_win_size_step: 10,
            ..Default::default()
        };
        assert_eq!(p.window_sizes().collect::<Vec<_>>(), vec![3, 13, 23]);
    }

    #[test]
    fn a_setup_recorded_before_the_new_decode_threshold_and_ruler_stages_replays_without_them() {
        let live = DetectorParams::default();
        assert!(live.edge_ruler && live.decode_sharpening > 0.0);
        assert!(live.local_levels_min_clearance > 0.0);
        assert!(live.local_levels_directional && live.dark_hole_candidates);
        assert!(live.adaptive_thresh_contrast_rate > 0.0);
        assert!(live.quad_max_vertices > 4 && live.min_size_by_side && live.quad_line_corners);
        assert!(live.quad_hull_solidity > 0.0 && live.decode_refined_retry);
        // An older recording's detector: every field it knew, none of the newer ones.
        let mut old = serde_json::to_value(&live).unwrap();
        for k in [
            "edge_ruler",
            "edge_model",
            "decode_sharpening",
            "local_levels_min_clearance",
            "adaptive_thresh_contrast_rate",
            "quad_max_vertices",
            "min_size_by_side",
            "quad_line_corners",
            "local_levels_directional",
            "dark_hole_candidates",
            "quad_hull_solidity",
            "decode_refined_retry",
        ] {
            old.as_object_mut().unwrap().remove(k);
        }
        let old: DetectorParams = serde_json::from_value(old).unwrap();
        assert!(!old.edge_ruler && !old.edge_model);
        assert_eq!(old.decode_sharpening, 0.0);
        assert_eq!(old.local_levels_min_clearance, 0.0);
        assert!(!old.local_levels_directional && !old.dark_hole_candidates);
        assert_eq!(old.adaptive_thresh_contrast_rate, 0.0);
        // OpenCV's quad test: exactly four vertices, a contour length limit, vertex corners.
        assert_eq!(old.quad_max_vertices, 0);
        assert!(!old.min_size_by_side && !old.quad_line_corners);
        assert_eq!(old.quad_hull_solidity, 0.0);
        assert!(!old.decode_refined_retry);
        let back: DetectorParams =
            serde_json::from_str(&serde_json::to_string(&live).unwrap()).unwrap();
        assert_eq!(back, live);
    }
}
