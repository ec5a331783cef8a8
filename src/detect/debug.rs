//! Pictures of each stage of one detection, for `markerloc detect --debug DIR` — the first
//! thing to look at when a marker is not found (AprilTag's `debug` option does the same).
//!
//! [`super::Detector::detect_debug`] runs the very same stages as `detect` and hands this
//! collector each stage's output as it is produced; `detect` passes no collector, so the hot
//! path pays one branch per pass and allocates nothing for it. Images, in stage order:
//!
//! - `1-threshold-pP-LK-wW`: pass P's binary image (level K of the pyramid, window W):
//!   dark pixels black.
//! - `2-contours-pP`: the borders that pass P kept (outer cyan, holes magenta) over that level.
//! - `3-candidates`: every quad at full resolution: green = decoded and kept, yellow = decoded
//!   but the same marker as a better quad, red = not a code (border test, Otsu or dictionary).
//! - `4-cells`: each candidate's grid as decoding sampled it (cell means, 8 px per cell), framed
//!   in its candidate colour and numbered as in `3-candidates`.

use super::contours::Contours;
use super::decode::{self, DecodeParams, MAX_GRID};
use super::quads::Candidate;
use super::threshold::BinaryImage;
use crate::image::draw::{Canvas, Rgb, CYAN, GREEN, MAGENTA, RED, YELLOW};
use crate::image::ImageView;

/// One stage picture.
pub struct StageImage {
    /// File stem: stage number, stage name and pass (see the module doc).
    pub name: String,
    pub canvas: Canvas,
}

/// What happened to a candidate quad.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CandidateFate {
    /// Decoded and reported as a marker.
    Kept,
    /// Decoded, but another quad of the same marker was kept.
    Duplicate,
    /// Not a code.
    Rejected,
}

impl CandidateFate {
    fn colour(self) -> Rgb {
        match self {
            CandidateFate::Kept => GREEN,
            CandidateFate::Duplicate => YELLOW,
            CandidateFate::Rejected => RED,
        }
    }
}

/// The stage pictures of one frame, in the order the stages made them.
#[derive(Default)]
pub struct StageImages {
    pub images: Vec<StageImage>,
    /// Per candidate of `3-candidates`, what became of it.
    pub fates: Vec<CandidateFate>,
    /// The corners of every candidate of `3-candidates`, in the same order.
    pub quads: Vec<[[f32; 2]; 4]>,
}

/// Most candidates drawn in the cell mosaic (a cluttered 12 MP frame has thousands).
const MAX_MOSAIC: usize = 1024;
/// Pixels per cell in the mosaic.
const CELL_PX: usize = 8;

impl StageImages {
    pub(super) fn threshold(&mut self, pass: usize, level: usize, win: usize, bin: &BinaryImage) {
        let (w, h) = (bin.width, bin.height);
        let mut c = Canvas {
            width: w,
            height: h,
            rgb: vec![255; w * h * 3],
        };
        for y in 0..h {
            let row = &bin.data[(y + 1) * bin.stride + 1..][..w];
            for (x, &dark) in row.iter().enumerate() {
                if dark != 0 {
                    c.put(x as i64, y as i64, [0, 0, 0]);
                }
            }
        }
        self.push(format!("1-threshold-p{pass}-L{level}-w{win}"), c);
    }

    pub(super) fn contours(&mut self, pass: usize, src: ImageView<'_>, contours: &Contours) {
        let mut c = Canvas::from_gray(&src);
        // Dim the picture so the borders stand out.
        for v in &mut c.rgb {
            *v = *v / 3 + 40;
        }
        for k in &contours.contours {
            let colour = if k.hole { MAGENTA } else { CYAN };
            for p in contours.points.get(k.range.clone()).unwrap_or(&[]) {
                c.put(p[0] as i64, p[1] as i64, colour);
            }
        }
        self.push(format!("2-contours-p{pass}"), c);
    }

    /// The candidates over the full image, and the mosaic of their cells (grid side `m`).
    pub(super) fn candidates(
        &mut self,
        img: ImageView<'_>,
        candidates: &[Candidate],
        fates: Vec<CandidateFate>,
        m: usize,
        p: &DecodeParams,
    ) {
        let mut c = Canvas::from_gray(&img);
        let thick = (img.width().max(img.height()) as f64 / 640.0)
            .ceil()
            .max(1.0);
        // Kept quads last, so they are on top of the duplicates of the same marker.
        for shown in [
            CandidateFate::Rejected,
            CandidateFate::Duplicate,
            CandidateFate::Kept,
        ] {
            for (i, cand) in candidates.iter().enumerate() {
                if fates.get(i) != Some(&shown) {
                    continue;
                }
                let pts = cand.corners.map(|q| [q[0] as f64, q[1] as f64]);
                c.polygon(&pts, thick, shown.colour());
                let label = i.to_string();
                c.text(pts[0][0] + 2.0, pts[0][1] + 2.0, &label, 1, shown.colour());
            }
        }
        self.push("3-candidates".into(), c);
        self.push("4-cells".into(), cell_mosaic(img, candidates, &fates, m, p));
        self.fates = fates;
        self.quads = candidates.iter().map(|c| c.corners).collect();
    }

    fn push(&mut self, name: String, canvas: Canvas) {
        self.images.push(StageImage { name, canvas });
    }
}

/// Each candidate's `m × m` cell means as a tile, in rows.
fn cell_mosaic(
    img: ImageView<'_>,
    candidates: &[Candidate],
    fates: &[CandidateFate],
    m: usize,
    p: &DecodeParams,
) -> Canvas {
    let m = m.clamp(1, MAX_GRID);
    let label_h = 9;
    let tile = m * CELL_PX + 4;
    let (tw, th) = (tile + 4, tile + label_h + 4);
    let n = candidates.len().min(MAX_MOSAIC);
    let per_row = 16usize;
    let rows = n.div_ceil(per_row).max(1);
    let mut c = Canvas {
        width: per_row * tw,
        height: rows * th,
        rgb: vec![32; per_row * tw * rows * th * 3],
    };
    let mut cells = [0f32; MAX_GRID * MAX_GRID];
    for (i, (cand, fate)) in candidates.iter().zip(fates).take(n).enumerate() {
        let (x0, y0) = (((i % per_row) * tw) as f64, ((i / per_row) * th) as f64);
        c.text(x0 + 2.0, y0 + 1.0, &i.to_string(), 1, fate.colour());
        let (gx, gy) = (x0 + 2.0, y0 + label_h as f64);
        c.fill_rect(gx, gy, tile as f64, tile as f64, fate.colour());
        let corners = decode::expand_half_pixel(&cand.corners);
        if !decode::cell_means(img, &corners, m, p, &mut cells[..m * m]) {
            continue;
        }
        for r in 0..m {
            for col in 0..m {
                let v = cells[r * m + col].clamp(0.0, 255.0) as u8;
                c.fill_rect(
                    gx + 2.0 + (col * CELL_PX) as f64,
                    gy + 2.0 + (r * CELL_PX) as f64,
                    CELL_PX as f64,
                    CELL_PX as f64,
                    [v, v, v],
                );
            }
        }
    }
    c
}
