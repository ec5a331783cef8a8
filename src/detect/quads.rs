//! From contours to marker candidates: Douglas–Peucker polygon fit, then OpenCV's tests (four
//! vertices, convex, no short side, away from the image border), corners ordered clockwise on
//! screen.
//!
//! Douglas–Peucker alone loses quads it should keep: its first two anchors are the contour's
//! two most distant points, and when those are *adjacent* corners (a sheared marker: the
//! diagonal is shorter than a side) the opposite side is parallel to the chord, so its farthest
//! point is anywhere along it, not at a corner, and the fit comes out with five vertices, one
//! in the middle of a straight side (a 113 px tag36h11 marker at 1280x720 was lost so). Blurred
//! or notched corners of small markers likewise give five to eight vertices. With
//! [`QuadLimits::max_vertices`] above 4 such a polygon is reduced to four vertices, dropping
//! each time the vertex whose removal leaves the straightest side, and kept when every contour
//! point is within [`QuadLimits::fit_tolerance`] of its side (the fit of four lines that
//! AprilTag's `fit_quad` does, on the Douglas–Peucker vertices).
//!
//! Both tests above ask every contour point to lie near its side, which a real photo's threshold
//! does not always give: a shadowed marker's grey cells next to its border break the border
//! and leave a notch several pixels deep in a side, and dark clutter touching a corner adds a
//! spur (a 35 px tag on the AprilTag photos and a 17 px tag36h11 marker at 1280x720 were lost
//! so, their cells decoding at the true corners). AprilTag 3 accepts a side by the mean squared
//! error of its line fit (`max_line_fit_mse`), not by its worst point. Here, when the fit
//! refuses a long enough contour, [`QuadLimits::hull_solidity`] tries the convex hull of its
//! polygon instead: notches are inside the hull, a thin spur at a corner becomes the corner;
//! the hull must reduce to four sides that no contour point lies outside of by more than the
//! tolerance, and the contour must fill most of the quad (its solidity), which an L, a T or a
//! ring of clutter does not. Decoding then judges the cells as for any quad.

use super::contours::Contours;

/// A convex quadrilateral that may be a marker: corners clockwise on screen (y down), at the
/// pixel centres of the contour; `perimeter` is the contour's point count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Where its cells are read: the polygon's vertices, or where its sides' lines cross
    /// (`QuadLimits::line_corners`).
    pub corners: [[f32; 2]; 4],
    /// The polygon's vertices in the same order, where corner refinement starts (from the
    /// lines' crossings it was measured to end worse: see `DetectorParams::quad_line_corners`).
    pub vertices: [[f32; 2]; 4],
    pub perimeter: f32,
    /// From a hole border (light region in a dark one): where an inverted marker's edge is.
    pub hole: bool,
    /// The pyramid level it was found on (its corners are in full-resolution coordinates).
    pub level: u8,
}

/// Limits of the quad test, from [`super::DetectorParams`].
#[derive(Clone, Copy, Debug)]
pub struct QuadLimits {
    pub accuracy_rate: f64,
    /// Most Douglas–Peucker vertices a contour may have and still be reduced to a quad (4: only
    /// polygons that come out with four, OpenCV's test).
    pub max_vertices: usize,
    /// Largest distance (level pixels) of a contour point from its side in a reduced quad is
    /// `max(fit_tolerance, accuracy_rate · n)` (`n` the contour's point count).
    pub fit_tolerance: f64,
    /// Smallest perimeter (level pixels) of the quad's outer edge (its corners half a pixel
    /// out from the border pixel centres); 0: no such test (the contour length limit only).
    pub min_perimeter: f64,
    /// Fewest contour points for a reduction from more than four vertices (small blobs of
    /// clutter become quads too easily at a pixel of tolerance).
    pub min_reduce_len: usize,
    /// Corners where lines fitted to each side's contour points cross, instead of the
    /// polygon's vertices (contour points; a blurred corner's is inside the corner).
    pub line_corners: bool,
    /// Least solidity (the contour's area over its quad's) of a quad taken from the convex
    /// hull of a contour that the fit above refused (a notch in a side, a spur at a corner:
    /// see [`Quads::hull_quad`]); 0 turns that fallback off.
    pub hull_solidity: f64,
    pub min_corner_distance_rate: f64,
    pub min_distance_to_border: usize,
    pub width: usize,
    pub height: usize,
}

/// Reusable buffers of the quad stage.
#[derive(Default)]
pub struct Quads {
    stack: Vec<(usize, usize)>,
}

/// Most Douglas–Peucker vertices [`QuadLimits::max_vertices`] may ask for.
pub const MAX_FIT_VERTICES: usize = 16;

impl Quads {
    /// Append every contour of `contours` that passes as a quad to `out`.
    pub fn extract(&mut self, contours: &Contours, lim: &QuadLimits, out: &mut Vec<Candidate>) {
        for r in &contours.contours {
            let pts = &contours.points[r.range.clone()];
            if let Some(mut c) = self.quad(pts, lim) {
                c.hole = r.hole;
                out.push(c);
            }
        }
    }

    fn quad(&mut self, pts: &[[i32; 2]], lim: &QuadLimits) -> Option<Candidate> {
        let n = pts.len();
        if n < 4 {
            return None;
        }
        let eps = n as f64 * lim.accuracy_rate;
        let mut all = [0usize; MAX_FIT_VERTICES];
        // Short contours (most of clutter's) stop at four vertices as before: no reduction for
        // them, so no point in fitting more.
        let max = if n >= lim.min_reduce_len {
            lim.max_vertices.clamp(4, MAX_FIT_VERTICES)
        } else {
            4
        };
        // With the hull fallback, Douglas–Peucker may go on to more vertices; the fit above
        // sees the same vertices as without it (the fit is the same up to `max` vertices).
        let hull = lim.hull_solidity > 0.0 && n >= lim.min_reduce_len;
        let room = if hull { HULL_MAX_VERTICES } else { max };
        let k = approx_closed(pts, eps, &mut self.stack, &mut all[..room])?;
        if k < 4 {
            return None;
        }
        let vs = &mut all[..k];
        vs.sort_unstable();
        let tol = eps.max(lim.fit_tolerance);
        let fitted = if k == 4 {
            Some([vs[0], vs[1], vs[2], vs[3]])
        } else if k <= max {
            // `reduce_to_quad` drops vertices from its slice: the hull needs them all.
            let mut copy = [0usize; MAX_FIT_VERTICES];
            copy[..k].copy_from_slice(vs);
            reduce_to_quad(pts, &mut copy[..k], tol)
        } else {
            None
        };
        let (v, band) = match fitted {
            Some(v) => (v, f64::INFINITY),
            None if hull => (
                hull_quad(pts, vs, tol, lim.hull_solidity)?,
                HULL_LINE_BAND_PX,
            ),
            None => return None,
        };
        let q: [[f64; 2]; 4] = std::array::from_fn(|i| [pts[v[i]][0] as f64, pts[v[i]][1] as f64]);
        // Convex: all turns the same way and none flat.
        let mut sign = 0.0f64;
        for i in 0..4 {
            let a = q[i];
            let b = q[(i + 1) % 4];
            let c = q[(i + 2) % 4];
            let cr = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
            if cr == 0.0 || (sign != 0.0 && cr.signum() != sign) {
                return None;
            }
            sign = cr.signum();
        }
        let min_d2 = (0..4)
            .map(|i| {
                let (a, b) = (q[i], q[(i + 1) % 4]);
                (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
            })
            .fold(f64::INFINITY, f64::min);
        let min_side = n as f64 * lim.min_corner_distance_rate;
        if min_d2 < min_side * min_side {
            return None;
        }
        let m = lim.min_distance_to_border as f64;
        let (maxx, maxy) = (lim.width as f64 - 1.0 - m, lim.height as f64 - 1.0 - m);
        if q.iter()
            .any(|p| p[0] < m || p[1] < m || p[0] > maxx || p[1] > maxy)
        {
            return None;
        }
        if lim.min_perimeter > 0.0 {
            let out: [[f32; 2]; 4] = super::decode::expand_half_pixel(&std::array::from_fn(|i| {
                [q[i][0] as f32, q[i][1] as f32]
            }));
            let per: f64 = (0..4)
                .map(|i| {
                    let (a, b) = (out[i], out[(i + 1) % 4]);
                    f64::from(a[0] - b[0]).hypot(f64::from(a[1] - b[1]))
                })
                .sum();
            if per < lim.min_perimeter {
                return None;
            }
        }
        let mut vertices: [[f32; 2]; 4] = std::array::from_fn(|i| [q[i][0] as f32, q[i][1] as f32]);
        let mut corners = if lim.line_corners {
            line_corners(pts, &v, &q, band)
        } else {
            vertices
        };
        // OpenCV's _reorderCandidatesCorners: make the order clockwise on screen.
        let (d1, d2) = (sub(vertices[1], vertices[0]), sub(vertices[2], vertices[0]));
        if d1[0] * d2[1] - d1[1] * d2[0] < 0.0 {
            corners.swap(1, 3);
            vertices.swap(1, 3);
        }
        Some(Candidate {
            corners,
            vertices,
            perimeter: n as f32,
            hole: false,
            level: 0,
        })
    }
}

fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

/// Corners of the quad with vertices `v` (indices into the closed contour `pts`, sorted; `q`
/// their points) where total-least-squares lines through each side's points cross. Each side
/// leaves out the points next to its ends (an eighth of its points plus one: a blurred or
/// rounded corner bends there); a corner stays at its vertex when its two lines are near
/// parallel, a side has too few points, or the crossing is farther from the vertex than a
/// tenth of the shortest side (at least 1.5 px): something else than a straight side. (A
/// twentieth lost a tag on the AprilTag photos and did not bring back the one corner these
/// lines make worse there: a 45 px tag's, 2 px off at its vertex, 7 px after refinement.)
fn line_corners(pts: &[[i32; 2]], v: &[usize; 4], q: &[[f64; 2]; 4], band: f64) -> [[f32; 2]; 4] {
    let n = pts.len();
    // Per side: point on the line, unit direction, or None.
    let lines: [Option<([f64; 2], [f64; 2])>; 4] = std::array::from_fn(|i| {
        let (s, e) = (v[i], v[(i + 1) % 4]);
        let len = (e + n - s) % n;
        let skip = len / 8 + 1;
        if len < 2 * skip + 3 {
            return None;
        }
        // A hull quad's side lines leave out its notches: the points farther than `band`
        // from the chord of the side (every point when `band` is infinite).
        let (a, b) = (q[i], q[(i + 1) % 4]);
        let (cx, cy) = (b[0] - a[0], b[1] - a[1]);
        let lim2 = band * band * (cx * cx + cy * cy);
        let near = |p: [i32; 2]| {
            let cr = (p[0] as f64 - a[0]) * cy - (p[1] as f64 - a[1]) * cx;
            band.is_infinite() || cr * cr <= lim2
        };
        let (mut sx, mut sy, mut c) = (0f64, 0f64, 0f64);
        for t in skip..=len - skip {
            let p = pts[wrap(s + t, n)];
            if !near(p) {
                continue;
            }
            sx += p[0] as f64;
            sy += p[1] as f64;
            c += 1.0;
        }
        if c < 3.0 {
            return None;
        }
        let (mx, my) = (sx / c, sy / c);
        let (mut xx, mut xy, mut yy) = (0f64, 0f64, 0f64);
        for t in skip..=len - skip {
            let p = pts[wrap(s + t, n)];
            if !near(p) {
                continue;
            }
            let (dx, dy) = (p[0] as f64 - mx, p[1] as f64 - my);
            xx += dx * dx;
            xy += dx * dy;
            yy += dy * dy;
        }
        // Principal direction of the scatter matrix.
        let th = 0.5 * (2.0 * xy).atan2(xx - yy);
        Some(([mx, my], [th.cos(), th.sin()]))
    });
    let side = |i: usize| {
        let (a, b) = (q[i], q[(i + 1) % 4]);
        (a[0] - b[0]).hypot(a[1] - b[1])
    };
    let shortest = (0..4).map(side).fold(f64::INFINITY, f64::min);
    let reach = (0.1 * shortest).max(1.5);
    std::array::from_fn(|i| {
        let keep = [q[i][0] as f32, q[i][1] as f32];
        // Corner i is where side i−1 (ending at it) and side i (starting at it) cross.
        let (Some((p, d)), Some((r, e))) = (lines[(i + 3) % 4], lines[i]) else {
            return keep;
        };
        let den = d[0] * e[1] - d[1] * e[0];
        if den.abs() < 0.2 {
            return keep;
        }
        let t = ((r[0] - p[0]) * e[1] - (r[1] - p[1]) * e[0]) / den;
        let x = [p[0] + t * d[0], p[1] + t * d[1]];
        if !(x[0].is_finite() && x[1].is_finite()) || (x[0] - q[i][0]).hypot(x[1] - q[i][1]) > reach
        {
            return keep;
        }
        [x[0] as f32, x[1] as f32]
    })
}

/// The square of the largest distance of the points of `pts` strictly between indices `s` and
/// `e` (going forwards, wrapping at the end) from the line through `pts[s]` and `pts[e]`.
fn side_error2(pts: &[[i32; 2]], s: usize, e: usize) -> f64 {
    let n = pts.len();
    let (p, q) = (pts[s], pts[e]);
    let (dx, dy) = ((q[0] - p[0]) as f64, (q[1] - p[1]) as f64);
    let norm2 = dx * dx + dy * dy;
    let (first, second) = if s < e {
        (s + 1..e, 0..0)
    } else {
        (s + 1..n, 0..e)
    };
    let mut best = 0.0f64;
    for i in first.chain(second) {
        let (rx, ry) = ((pts[i][0] - p[0]) as f64, (pts[i][1] - p[1]) as f64);
        let d = if norm2 > 0.0 {
            let c = rx * dy - ry * dx;
            c * c
        } else {
            rx * rx + ry * ry
        };
        best = best.max(d);
    }
    if norm2 > 0.0 {
        best / norm2
    } else {
        best
    }
}

/// Four of the (sorted) polygon vertices `v` of the closed contour `pts`: the vertex whose
/// removal leaves the straightest side (the smallest largest distance of the contour points it
/// spans from it) is dropped until four are left; `None` as soon as that side has a contour
/// point farther than `tol` from it, or a side of the four left does (the contour is no quad:
/// a real corner would have had to go). Bounded work: at most [`MAX_FIT_VERTICES`] vertices, each side's points scanned
/// once per removal next to it.
fn reduce_to_quad(pts: &[[i32; 2]], v: &mut [usize], tol: f64) -> Option<[usize; 4]> {
    let mut k = v.len();
    let tol2 = tol * tol;
    // A vertex can only go if it is itself within `tol` of the chord of its neighbours (it is
    // one of the points that chord spans): most polygons of clutter have none such, and are
    // dropped here without scanning their points.
    let removable = (0..k).any(|i| {
        let (a, b, c) = (pts[v[(i + k - 1) % k]], pts[v[i]], pts[v[(i + 1) % k]]);
        let (dx, dy) = ((c[0] - a[0]) as f64, (c[1] - a[1]) as f64);
        let (rx, ry) = ((b[0] - a[0]) as f64, (b[1] - a[1]) as f64);
        let cr = rx * dy - ry * dx;
        cr * cr <= tol2 * (dx * dx + dy * dy)
    });
    if !removable {
        return None;
    }
    let mut err = [0f64; MAX_FIT_VERTICES];
    let span =
        |v: &[usize], k: usize, i: usize| side_error2(pts, v[(i + k - 1) % k], v[(i + 1) % k]);
    for (i, e) in err[..k].iter_mut().enumerate() {
        *e = span(v, k, i);
    }
    while k > 4 {
        let (j, _) =
            err[..k].iter().enumerate().fold(
                (0, f64::INFINITY),
                |b, (i, &e)| if e < b.1 { (i, e) } else { b },
            );
        if err[j] > tol2 {
            // Even the straightest merge bends: a real corner would have to go.
            return None;
        }
        v.copy_within(j + 1..k, j);
        err.copy_within(j + 1..k, j);
        k -= 1;
        let (a, b) = ((j + k - 1) % k, j % k);
        err[a] = span(v, k, a);
        err[b] = span(v, k, b);
    }
    if (0..4).any(|i| side_error2(pts, v[i], v[(i + 1) % 4]) > tol2) {
        return None;
    }
    Some([v[0], v[1], v[2], v[3]])
}

/// Most Douglas–Peucker vertices the hull fallback looks at (a notch or a spur adds two or
/// three to a quad's four; more is a shape with more than one defect, or no quad). Measured:
/// 12 finds the same markers on `scripts/bench_peers.py`'s tag36h11 1280x720 set and the
/// AprilTag photos, and passes half as many contours again to the hull.
const HULL_MAX_VERTICES: usize = 8;
/// The polygon's own solidity may fall this much below [`QuadLimits::hull_solidity`] before
/// the contour's is measured (the polygon cuts across a notch's curve, which the contour
/// follows).
const HULL_POLYGON_SLACK: f64 = 0.1;
/// A hull quad's side lines ([`line_corners`]) are fitted to the contour points within this
/// distance of the side's chord (a digital straight line keeps within a pixel of it): the
/// points of a notch, even its shallow ends, would pull the line inwards.
const HULL_LINE_BAND_PX: f64 = 1.0;

/// The quad of the convex hull of the polygon `v` (sorted vertex indices into the closed
/// contour `pts`), for a contour the fit refused: the hull's vertices (in contour order) are
/// reduced to four, each time dropping the one nearest the chord of its neighbours; `None`
/// when that distance exceeds `tol` (a real corner would go), when a contour point lies more
/// than `tol` outside a side of the four, or when the contour's area is less than
/// `solidity` × the quad's (an L, a T, a ring: not a marker with a notch).
fn hull_quad(pts: &[[i32; 2]], v: &[usize], tol: f64, solidity: f64) -> Option<[usize; 4]> {
    let k = v.len();
    let at = |i: usize| [pts[i][0] as f64, pts[i][1] as f64];
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    // The polygon's orientation (signed area of its vertices; the contour's winding).
    let area2 = |idx: &[usize]| {
        (0..idx.len())
            .map(|i| {
                let (a, b) = (at(idx[i]), at(idx[(i + 1) % idx.len()]));
                a[0] * b[1] - b[0] * a[1]
            })
            .sum::<f64>()
    };
    let orient = area2(v).signum();
    if orient == 0.0 {
        return None;
    }
    // Hull of a simple polygon given in order: drop reflex vertices until none is left (a
    // vertex that turns against the winding, or not at all, is inside its neighbours' chord).
    let mut h = [0usize; HULL_MAX_VERTICES];
    let mut m = k.min(HULL_MAX_VERTICES);
    h[..m].copy_from_slice(&v[..m]);
    let mut changed = true;
    while changed && m >= 3 {
        changed = false;
        let mut i = 0;
        while i < m && m >= 3 {
            let (a, b, c) = (at(h[(i + m - 1) % m]), at(h[i]), at(h[(i + 1) % m]));
            if cross(a, b, c) * orient <= 0.0 {
                h.copy_within(i + 1..m, i);
                m -= 1;
                changed = true;
            } else {
                i += 1;
            }
        }
    }
    if m < 4 {
        return None;
    }
    // Down to four: the vertex nearest its neighbours' chord goes first.
    while m > 4 {
        let dist = |i: usize| {
            let (a, b, c) = (at(h[(i + m - 1) % m]), at(h[i]), at(h[(i + 1) % m]));
            cross(a, c, b).abs() / (c[0] - a[0]).hypot(c[1] - a[1]).max(1e-9)
        };
        let (j, d) = (0..m)
            .map(|i| (i, dist(i)))
            .fold((0, f64::INFINITY), |b, x| if x.1 < b.1 { x } else { b });
        if d > tol {
            return None;
        }
        h.copy_within(j + 1..m, j);
        m -= 1;
    }
    let q = [h[0], h[1], h[2], h[3]];
    // Solidity first on the polygon (a few vertices, where the contour takes n points): the
    // polygon of a notched or spurred marker fills its quad about as its contour does, most
    // clutter's falls short here already.
    let n = pts.len();
    let quad_area = area2(&q).abs();
    if area2(v).abs() < (solidity - HULL_POLYGON_SLACK) * quad_area {
        return None;
    }
    // No contour point far outside a side (inside is the notch the hull bridges).
    for i in 0..4 {
        let (s, e) = (q[i], q[(i + 1) % 4]);
        let (a, b) = (at(s), at(e));
        let len = (b[0] - a[0]).hypot(b[1] - a[1]).max(1e-9);
        let mut t = wrap(s + 1, n);
        while t != e {
            // Outside: on the far side of the chord from the polygon's interior.
            if -cross(a, b, at(t)) * orient / len > tol {
                return None;
            }
            t = wrap(t + 1, n);
        }
    }
    let contour_area = (0..n)
        .map(|i| {
            let (a, b) = (pts[i], pts[wrap(i + 1, n)]);
            (a[0] as i64 * b[1] as i64 - b[0] as i64 * a[1] as i64) as f64
        })
        .sum::<f64>()
        .abs();
    if quad_area <= 0.0 || contour_area < solidity * quad_area {
        return None;
    }
    Some(q)
}

/// `k` (below `2n`) as an index into a closed contour of `n` points: `k % n` without the
/// division, which per contour point was a visible part of the quad stage (perf, 640x480 set).
#[inline(always)]
fn wrap(k: usize, n: usize) -> usize {
    if k >= n {
        k - n
    } else {
        k
    }
}

/// Douglas–Peucker on a closed contour. Writes up to `out.len()` vertex indices into `out` and
/// returns the vertex count, or `None` as soon as more are needed (not a quad, no point going
/// on).
fn approx_closed(
    pts: &[[i32; 2]],
    eps: f64,
    stack: &mut Vec<(usize, usize)>,
    out: &mut [usize],
) -> Option<usize> {
    let n = pts.len();
    let d2 = |a: [i32; 2], b: [i32; 2]| {
        let (dx, dy) = ((a[0] - b[0]) as i64, (a[1] - b[1]) as i64);
        dx * dx + dy * dy
    };
    // Two far-apart anchors: the point farthest from point 0, then the one farthest from it
    // (the last of equally far ones, as `max_by_key` picks; a plain loop over the slice, which
    // the compiler keeps free of bounds checks).
    let farthest = |from: [i32; 2]| {
        let mut best = (-1i64, 0usize);
        for (i, &q) in pts.iter().enumerate() {
            let d = d2(q, from);
            if d >= best.0 {
                best = (d, i);
            }
        }
        best.1
    };
    let a = farthest(*pts.first()?);
    let b = farthest(pts[a]);
    if a == b {
        return None;
    }
    let mut count = 0usize;
    let max = out.len();
    let mut push = |i: usize, count: &mut usize| -> Option<()> {
        if *count >= max {
            return None;
        }
        out[*count] = i;
        *count += 1;
        Some(())
    };
    push(a, &mut count)?;
    push(b, &mut count)?;
    stack.clear();
    stack.push((a, b));
    stack.push((b, a));
    let eps2 = eps * eps;
    while let Some((s, e)) = stack.pop() {
        let len = (e + n - s) % n;
        if len < 2 {
            continue;
        }
        let (p, q) = (pts[s], pts[e]);
        let (dx, dy) = ((q[0] - p[0]) as f64, (q[1] - p[1]) as f64);
        let norm2 = dx * dx + dy * dy;
        // The farthest point strictly between s and e (wrapping at the end: two ranges, no
        // division per point). Distances are compared before dividing by the constant |pq|²;
        // all values are integers, exact in f64.
        let mut best = 0.0f64;
        let mut bi = s;
        let (first, second) = if s < e {
            (s + 1..e, 0..0)
        } else {
            (s + 1..n, 0..e)
        };
        // The two ranges one after the other as plain slice loops (a chained iterator
        // tested which half it was in at every point).
        let mut farthest = |range: std::ops::Range<usize>| {
            for (i, q) in pts[range.clone()].iter().enumerate() {
                let (rx, ry) = ((q[0] - p[0]) as f64, (q[1] - p[1]) as f64);
                let d = if norm2 > 0.0 {
                    let c = rx * dy - ry * dx;
                    c * c
                } else {
                    rx * rx + ry * ry
                };
                if d > best {
                    best = d;
                    bi = range.start + i;
                }
            }
        };
        farthest(first);
        farthest(second);
        if norm2 > 0.0 {
            best /= norm2;
        }
        if best > eps2 {
            push(bi, &mut count)?;
            stack.push((s, bi));
            stack.push((bi, e));
        }
    }
    Some(count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::contours::Contour;

    fn square_contour(x0: i32, y0: i32, s: i32) -> Vec<[i32; 2]> {
        let mut v = vec![];
        for y in y0..y0 + s {
            v.push([x0, y]);
        }
        for x in x0..x0 + s {
            v.push([x, y0 + s]);
        }
        for y in (y0 + 1..=y0 + s).rev() {
            v.push([x0 + s, y]);
        }
        for x in (x0 + 1..=x0 + s).rev() {
            v.push([x, y0]);
        }
        v
    }

    #[test]
    fn square_becomes_clockwise_candidate() {
        let pts = square_contour(10, 20, 30);
        let mut c = Contours::default();
        c.contours.push(Contour {
            range: 0..pts.len(),
            hole: false,
        });
        c.points = pts;
        let lim = QuadLimits {
            accuracy_rate: 0.03,
            max_vertices: 4,
            fit_tolerance: 0.0,
            min_perimeter: 0.0,
            min_reduce_len: 0,
            line_corners: false,
            hull_solidity: 0.0,
            min_corner_distance_rate: 0.05,
            min_distance_to_border: 3,
            width: 100,
            height: 100,
        };
        let mut out = vec![];
        Quads::default().extract(&c, &lim, &mut out);
        assert_eq!(out.len(), 1);
        let k = out[0].corners;
        let mut sorted = k.to_vec();
        sorted.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(
            sorted,
            vec![[10.0, 20.0], [10.0, 50.0], [40.0, 20.0], [40.0, 50.0]]
        );
        // Clockwise on screen: positive cross product of consecutive edges (y down).
        let (d1, d2) = (sub(k[1], k[0]), sub(k[2], k[1]));
        assert!(d1[0] * d2[1] - d1[1] * d2[0] > 0.0);
        // Too close to the border of a 45-pixel image.
        let mut out = vec![];
        Quads::default().extract(&c, &QuadLimits { width: 42, ..lim }, &mut out);
        assert!(out.is_empty());
    }

    /// The contours of a binary image whose dark pixels are those whose centres lie inside the
    /// convex polygon `poly` (clockwise on screen), as the border follower gives them.
    fn filled_polygon_contours(w: usize, h: usize, poly: &[[f64; 2]]) -> Contours {
        raster_contours_with(w, h, 1.0, |x, y| {
            (0..poly.len()).all(|k| {
                let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
                (b[0] - a[0]) * (y as f64 - a[1]) - (b[1] - a[1]) * (x as f64 - a[0]) >= 0.0
            })
        })
    }

    fn limits(w: usize, h: usize, max_vertices: usize, line_corners: bool) -> QuadLimits {
        QuadLimits {
            accuracy_rate: 0.03,
            max_vertices,
            fit_tolerance: 1.5,
            min_perimeter: 0.0,
            min_reduce_len: 40,
            line_corners,
            hull_solidity: 0.0,
            min_corner_distance_rate: 0.05,
            min_distance_to_border: 3,
            width: w,
            height: h,
        }
    }

    fn max_corner_error(c: &[[f32; 2]; 4], truth: &[[f64; 2]]) -> f64 {
        truth
            .iter()
            .map(|t| {
                c.iter()
                    .map(|p| (p[0] as f64 - t[0]).hypot(p[1] as f64 - t[1]))
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn sheared_marker_whose_farthest_points_are_adjacent_corners_is_a_quad() {
        // The outline of a 113 px tag36h11 marker at 1280x720 that was lost (bench_peers'
        // t36 1280x720 set, scene 1, id 453): its longest diagonal is shorter than its long
        // sides, so Douglas–Peucker anchors on two adjacent corners and puts a fifth vertex
        // anywhere along the opposite side, which is parallel to the chord.
        let poly = [[79.2, 23.6], [205.4, 68.3], [162.1, 137.5], [20.3, 87.2]];
        let c = filled_polygon_contours(230, 160, &poly);
        assert_eq!(c.contours.len(), 1);
        let mut out = vec![];
        Quads::default().extract(&c, &limits(230, 160, 4, false), &mut out);
        assert!(out.is_empty(), "OpenCV's test finds no quad here: {out:?}");
        Quads::default().extract(&c, &limits(230, 160, 8, false), &mut out);
        assert_eq!(out.len(), 1);
        // Vertices are border pixel centres: a pixel or two inside the polygon's corners (the
        // acute ones most), and the crossings of the sides' lines closer still.
        let at_vertices = max_corner_error(&out[0].corners, &poly);
        assert!(at_vertices < 2.5, "{out:?}");
        out.clear();
        Quads::default().extract(&c, &limits(230, 160, 8, true), &mut out);
        let at_lines = max_corner_error(&out[0].corners, &poly);
        assert!(
            at_lines < 1.5 && at_lines <= at_vertices,
            "{at_lines} {out:?}"
        );
    }

    #[test]
    fn a_pentagon_is_not_reduced_to_a_quad() {
        // One corner cut off by a side a fifth as long as the others: no four sides fit it.
        let poly = [
            [20.0, 20.0],
            [100.0, 20.0],
            [100.0, 85.0],
            [85.0, 100.0],
            [20.0, 100.0],
        ];
        let c = filled_polygon_contours(120, 120, &poly);
        let mut out = vec![];
        Quads::default().extract(&c, &limits(120, 120, 8, true), &mut out);
        assert!(out.is_empty(), "{out:?}");
    }

    /// The contours of a square (border pixel centres 10..=`last`) whose corners are cut by
    /// `cut` pixels (those within `cut` steps of a corner are light), as a threshold leaves a
    /// blurred corner.
    fn cut_square_contours(last: usize, cut: usize) -> Contours {
        let (w, h) = (last + 14, last + 14);
        let stride = w + 2;
        let mut data = vec![0u8; stride * (h + 2)];
        for y in 10..=last {
            for x in 10..=last {
                let (cx, cy) = ((x - 10).min(last - x), (y - 10).min(last - y));
                let corner = cx + cy < cut;
                data[(y + 1) * stride + x + 1] = !corner as u8;
            }
        }
        let bin = crate::detect::threshold::BinaryImage {
            data: &mut data,
            width: w,
            height: h,
            stride,
        };
        let mut c = Contours::default();
        let f = crate::detect::contours::BorderFilter {
            min_len: 8,
            max_len: 1000,
            holes: false,
            slack: 1.0,
        };
        c.find(bin, &f);
        c
    }

    #[test]
    fn line_corners_of_a_rounded_small_square_are_at_its_corners() {
        // One pixel cut: the polygon vertices are a pixel inside the corner (a third of a cell
        // of an 8-cell marker of this size), the crossing of the sides' lines is not.
        let (w, h) = (40, 40);
        let c = cut_square_contours(26, 1);
        let truth = [[10.0, 10.0], [26.0, 10.0], [26.0, 26.0], [10.0, 26.0]];
        let mut out = vec![];
        Quads::default().extract(&c, &limits(w, h, 4, false), &mut out);
        assert_eq!(out.len(), 1);
        let at_vertices = max_corner_error(&out[0].corners, &truth);
        out.clear();
        Quads::default().extract(&c, &limits(w, h, 4, true), &mut out);
        assert_eq!(out.len(), 1);
        let at_lines = max_corner_error(&out[0].corners, &truth);
        assert!(at_vertices >= 0.7, "{at_vertices}");
        assert!(at_lines < 0.25, "{at_lines} ({out:?})");
        // Two pixels cut off a 25 px square: vertices two pixels from the corners.
        let c = cut_square_contours(34, 2);
        let truth = [[10.0, 10.0], [34.0, 10.0], [34.0, 34.0], [10.0, 34.0]];
        out.clear();
        Quads::default().extract(&c, &limits(48, 48, 4, false), &mut out);
        assert_eq!(out.len(), 1);
        assert!(max_corner_error(&out[0].corners, &truth) >= 1.9, "{out:?}");
        out.clear();
        Quads::default().extract(&c, &limits(48, 48, 4, true), &mut out);
        let e = max_corner_error(&out[0].corners, &truth);
        assert!(e < 0.25, "{e} ({out:?})");
    }

    /// The contours of a `w × h` binary image whose dark pixels are those for which `dark(x, y)`.
    fn raster_contours(w: usize, h: usize, dark: impl Fn(i64, i64) -> bool) -> Contours {
        raster_contours_with(w, h, 2.0, dark)
    }

    /// [`raster_contours`] with the border filter's convexity `slack`.
    fn raster_contours_with(
        w: usize,
        h: usize,
        slack: f32,
        dark: impl Fn(i64, i64) -> bool,
    ) -> Contours {
        let stride = w + 2;
        let mut data = vec![0u8; stride * (h + 2)];
        for y in 0..h {
            for x in 0..w {
                data[(y + 1) * stride + x + 1] = dark(x as i64, y as i64) as u8;
            }
        }
        let bin = crate::detect::threshold::BinaryImage {
            data: &mut data,
            width: w,
            height: h,
            stride,
        };
        let mut c = Contours::default();
        c.find(
            bin,
            &crate::detect::contours::BorderFilter {
                min_len: 8,
                max_len: 10_000,
                holes: false,
                slack,
            },
        );
        c
    }

    #[test]
    fn a_square_with_a_notched_side_is_a_quad_from_its_hull() {
        // A 31 px square (pixels 10..=40) with a notch 5 px deep and 10 long in its left side,
        // as a threshold breaks the border of a shadowed marker (a 35 px tag of the AprilTag
        // photo 34139872896 was lost so): the fit of four sides refuses it.
        let square = |x: i64, y: i64| (10..=40).contains(&x) && (10..=40).contains(&y);
        let c = raster_contours(52, 52, |x, y| {
            square(x, y) && !(x - 10 < 5 - (y - 25).abs() && (20..30).contains(&y))
        });
        let truth = [[10.0, 10.0], [40.0, 10.0], [40.0, 40.0], [10.0, 40.0]];
        assert_eq!(c.contours.len(), 1);
        let mut out = vec![];
        Quads::default().extract(&c, &limits(52, 52, 6, true), &mut out);
        assert!(out.is_empty(), "the fit took it: {out:?}");
        let hull = QuadLimits {
            hull_solidity: 0.9,
            ..limits(52, 52, 6, true)
        };
        Quads::default().extract(&c, &hull, &mut out);
        assert_eq!(out.len(), 1);
        // The notch's points stay out of the side lines: the corners are the square's.
        let e = max_corner_error(&out[0].corners, &truth);
        assert!(e < 0.5, "{e} {out:?}");
    }

    #[test]
    fn an_l_or_a_ring_of_clutter_is_no_hull_quad() {
        let hull = QuadLimits {
            hull_solidity: 0.9,
            ..limits(60, 60, 6, true)
        };
        // An L: two 12 px wide bars of a 40 px square (solidity about 0.5).
        let l = raster_contours(60, 60, |x, y| {
            (10..50).contains(&x) && (10..50).contains(&y) && (x < 22 || y >= 38)
        });
        // A square with a quarter bitten out of a corner (solidity 0.75).
        let bitten = raster_contours(60, 60, |x, y| {
            (10..50).contains(&x) && (10..50).contains(&y) && !(x >= 30 && y < 30)
        });
        for (name, c) in [("L", &l), ("bitten", &bitten)] {
            let mut out = vec![];
            Quads::default().extract(c, &hull, &mut out);
            assert!(out.is_empty(), "{name}: {out:?}");
        }
    }

    #[test]
    fn triangle_and_line_are_rejected() {
        let tri: Vec<[i32; 2]> = (0..20)
            .map(|i| [i, 0])
            .chain((0..20).map(|i| [20 - i, i]))
            .chain((0..20).map(|i| [0, 20 - i]))
            .collect();
        let line: Vec<[i32; 2]> = (0..40).map(|i| [i, 5]).collect();
        let mut stack = vec![];
        let mut v = [0; 4];
        assert_eq!(approx_closed(&tri, 1.0, &mut stack, &mut v), Some(3));
        assert_ne!(approx_closed(&line, 1.0, &mut stack, &mut v), Some(4));
    }
}
