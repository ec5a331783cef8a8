//! Sub-pixel corners: a straight line is fitted to sub-pixel edge points along each side of the
//! marker, and each corner is the intersection of its two sides.
//!
//! Each edge point is where the intensity profile across the side crosses the level half way
//! between the dark and the light plateau (exact for a step blurred by any symmetric kernel,
//! and for bilinear interpolation between pixel centres). Points near the corners are skipped,
//! because there the other side's edge bends the profile; that is also why this beats a
//! corner-window method like `cornerSubPix` on blurred images. Two rounds are run (the second
//! with the normals of the first lines and a narrower profile); a corner that would move implausibly far keeps its
//! previous position.

use crate::image::ImageView;

/// Largest number of edge points per side.
const MAX_POINTS: usize = 32;
/// Largest number of edge points per side in the first round, which only has to bring the
/// lines within a fraction of a pixel for the second. Measured: 12 instead of 32 gives the same
/// recall and corners on the rendered sets (RMS 0.118 px at 640x480, 0.150 → 0.151 px at
/// 1280x720) and on the tutorial photos, in 0.64 of the refinement time; but 8 let an occluding
/// finger pull a corner of the occluded tutorial photo 2 px off (too few points for the outlier
/// rejection), and on the hardest frame of the synthetic `run` test the position error was
/// 0.0995 m with 32, 0.1004 m with 12 and 0.098 m with 16: 16 keeps a margin.
const FIRST_ROUND_POINTS: usize = 16;

/// Refine `corners` (clockwise on screen, on the marker's outer edge to within about a pixel).
/// `cells` is the number of cells per side (data + border), which bounds how far to search
/// without reaching the data cells. `dark_inside` is false for inverted markers.
pub fn refine_corners(
    img: ImageView<'_>,
    corners: &[[f32; 2]; 4],
    cells: usize,
    dark_inside: bool,
) -> [[f32; 2]; 4] {
    let mut c = *corners;
    for round in 0..2 {
        let side = (0..4)
            .map(|i| dist(c[i], c[(i + 1) % 4]))
            .fold(f32::INFINITY, f32::min);
        let cell = side / cells.max(1) as f32;
        let mut lines = [None; 4];
        for (i, line) in lines.iter_mut().enumerate() {
            *line = fit_side(
                img,
                c[i],
                c[(i + 1) % 4],
                centroid(&c),
                cell,
                dark_inside,
                round,
            );
        }
        let mut next = c;
        for i in 0..4 {
            // Corner i is where side i-1 (ending at it) meets side i (starting at it).
            if let (Some(a), Some(b)) = (lines[(i + 3) % 4], lines[i]) {
                if let Some(p) = intersect(a, b) {
                    let limit = (0.5 * cell).clamp(1.5, 4.0);
                    if dist(p, corners[i]) <= limit {
                        next[i] = p;
                    }
                }
            }
        }
        c = next;
    }
    c
}

/// A line as a point and a unit direction.
type Line = ([f32; 2], [f32; 2]);

fn fit_side(
    img: ImageView<'_>,
    a: [f32; 2],
    b: [f32; 2],
    center: [f32; 2],
    cell: f32,
    dark_inside: bool,
    round: usize,
) -> Option<Line> {
    let len = dist(a, b);
    if len < 3.0 || !len.is_finite() {
        return None;
    }
    let d = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
    let mut nrm = [d[1], -d[0]];
    let mid = [(a[0] + b[0]) * 0.5, (a[1] + b[1]) * 0.5];
    if (mid[0] - center[0]) * nrm[0] + (mid[1] - center[1]) * nrm[1] < 0.0 {
        nrm = [-nrm[0], -nrm[1]];
    }
    // Search half-width: enough for a pixel of error, never into the data cells or past the
    // quiet zone of a small marker.
    let range = (0.45 * cell).clamp(1.0, 3.0);
    // The second round starts within a fraction of a pixel of the edge: a narrower profile
    // is enough, and it keeps a neighbouring edge out (measured on the rendered sets: corner
    // RMS 0.145 → 0.118 px at 640x480, 0.155 → 0.150 px at 1280x720, same recall).
    let range = if round > 0 { range.min(1.5) } else { range };
    let steps = ((range / 0.25).round() as usize).clamp(4, 12);
    let ds = range / steps as f32;
    // Stay clear of the corners by a cell (and at least 2 px).
    let skip = (cell.min(len * 0.25)).max(2.0f32.min(len * 0.2));
    let usable = len - 2.0 * skip;
    if usable <= 0.5 {
        return None;
    }
    let cap = if round == 0 {
        FIRST_ROUND_POINTS
    } else {
        MAX_POINTS
    };
    let npts = ((usable / 1.5) as usize).clamp(3, cap);
    let mut pts = [[0f32; 2]; MAX_POINTS];
    let mut count = 0;
    let mut prof = [0f32; 2 * 12 + 1];
    for k in 0..npts {
        let t = skip + usable * (k as f32 + 0.5) / npts as f32;
        let base = [a[0] + d[0] * t, a[1] + d[1] * t];
        let np = 2 * steps + 1;
        for (j, v) in prof[..np].iter_mut().enumerate() {
            let s = (j as f32 - steps as f32) * ds;
            let mut val = super::decode::sample(&img, base[0] + nrm[0] * s, base[1] + nrm[1] * s);
            if !dark_inside {
                val = 255.0 - val;
            }
            *v = val;
        }
        let prof = &prof[..np];
        let lo = prof[..=steps].iter().cloned().fold(f32::INFINITY, f32::min);
        let hi = prof[steps..]
            .iter()
            .cloned()
            .fold(f32::NEG_INFINITY, f32::max);
        if hi - lo < 8.0 {
            continue;
        }
        let level = 0.5 * (lo + hi);
        // Crossing closest to the current edge estimate (the profile's centre).
        let mut best: Option<f32> = None;
        for j in 0..np - 1 {
            let (p0, p1) = (prof[j], prof[j + 1]);
            if p0 < level && p1 >= level {
                let f = (level - p0) / (p1 - p0);
                let s = (j as f32 + f - steps as f32) * ds;
                if best.is_none_or(|b: f32| s.abs() < b.abs()) {
                    best = Some(s);
                }
            }
        }
        if let Some(s) = best {
            pts[count] = [base[0] + nrm[0] * s, base[1] + nrm[1] * s];
            count += 1;
        }
    }
    if count < 3 {
        return None;
    }
    let mut line = fit_line(&pts[..count])?;
    // One round of outlier rejection (a speck of dirt or a neighbouring edge).
    let mut kept = [[0f32; 2]; MAX_POINTS];
    let mut nk = 0;
    for p in &pts[..count] {
        if point_line_dist(*p, line) <= 0.75 {
            kept[nk] = *p;
            nk += 1;
        }
    }
    if nk >= 3 && nk < count {
        line = fit_line(&kept[..nk])?;
    }
    Some(line)
}

/// Total least squares line through `pts`.
fn fit_line(pts: &[[f32; 2]]) -> Option<Line> {
    let n = pts.len() as f64;
    let (mut sx, mut sy) = (0.0f64, 0.0f64);
    for p in pts {
        sx += p[0] as f64;
        sy += p[1] as f64;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut xx, mut xy, mut yy) = (0.0f64, 0.0f64, 0.0f64);
    for p in pts {
        let (dx, dy) = (p[0] as f64 - mx, p[1] as f64 - my);
        xx += dx * dx;
        xy += dx * dy;
        yy += dy * dy;
    }
    let theta = 0.5 * (2.0 * xy).atan2(xx - yy);
    let dir = [theta.cos() as f32, theta.sin() as f32];
    if !dir[0].is_finite() || !dir[1].is_finite() {
        return None;
    }
    Some(([mx as f32, my as f32], dir))
}

fn point_line_dist(p: [f32; 2], (o, d): Line) -> f32 {
    ((p[0] - o[0]) * d[1] - (p[1] - o[1]) * d[0]).abs()
}

fn intersect((o1, d1): Line, (o2, d2): Line) -> Option<[f32; 2]> {
    let den = d1[0] * d2[1] - d1[1] * d2[0];
    if den.abs() < 1e-3 {
        return None;
    }
    let t = ((o2[0] - o1[0]) * d2[1] - (o2[1] - o1[1]) * d2[0]) / den;
    let p = [o1[0] + d1[0] * t, o1[1] + d1[1] * t];
    (p[0].is_finite() && p[1].is_finite()).then_some(p)
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn centroid(c: &[[f32; 2]; 4]) -> [f32; 2] {
    [
        (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
        (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    #[test]
    fn recovers_the_edges_of_an_axis_aligned_dark_square() {
        // Dark square covering pixels 20..=59 in x and 30..=69 in y: edges at 19.5 / 59.5 and
        // 29.5 / 69.5 in pixel-centre coordinates.
        let mut img = GrayImage::filled(100, 100, 230);
        for y in 30..70 {
            for x in 20..60 {
                img.set(x, y, 20);
            }
        }
        let start = [[20.3, 30.6], [59.0, 29.8], [58.7, 69.2], [20.5, 68.6]];
        let r = refine_corners(img.view().unwrap(), &start, 6, true);
        let want = [[19.5, 29.5], [59.5, 29.5], [59.5, 69.5], [19.5, 69.5]];
        for (g, w) in r.iter().zip(want) {
            assert!(dist(*g, w) < 0.05, "{g:?} vs {w:?}");
        }
    }
}
