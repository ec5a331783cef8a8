//! Chessboard detection: the inner corners of a COLSxROWS board, row by row as OpenCV's
//! `findChessboardCorners` + `cornerSubPix` return them.
//!
//! Route: saddle points instead of OpenCV's quad dilation, because a saddle survives blur,
//! strong perspective and uneven light where binarised squares merge or break. (1) Gaussian blur
//! (σ = 2 px) and the Hessian; the response −det H is large only at X-junctions. (2) Local maxima
//! above a fraction of the strongest. (3) Grid growing from a seed: the two nearest non-parallel
//! neighbours give the lattice directions, then each node predicts its neighbours by linear
//! extrapolation and takes the nearest candidate within 35% of the local spacing. A seed
//! succeeds only when the grown lattice is exactly cols×rows (either way round), so clutter
//! saddles around the board cannot be taken in. (4) `cornerSubPix` with a window bounded by the
//! spacing. The order is fixed so that columns run along the row direction with the board's
//! handedness preserved (object x × y points into the image), first corner nearest the top left.
//!
//! Only X-junctions (dark, bright, dark, bright around the point) enter the lattice: the outer
//! corners of the border squares against the paper are L-junctions whose saddle response is a
//! quarter of an inner corner's, strong enough to pass the response floor, and a lattice that
//! took them in could lose a true row at the far (weaker, foreshortened) end and still be
//! complete — every correspondence of that view shifted by one square. Growth visits the
//! nodes in a fixed order, so the same image always gives the same corners.

use super::subpix::{corner_subpix, SubpixCriteria};
use crate::image::ImageView;
mod index;

use index::{Buckets, Cands, Lattice};

/// Inner corners of a `cols`×`rows` chessboard, row by row, or `None` ("board not found").
pub fn find_chessboard(img: &ImageView, cols: usize, rows: usize) -> Option<Vec<[f32; 2]>> {
    if cols < 2 || rows < 2 || img.width() < 16 || img.height() < 16 {
        return None;
    }
    let cands = saddle_candidates(img, cols * rows);
    let mut order: Vec<usize> = (0..cands.len()).collect();
    order.sort_by(|&a, &b| cands[b].2.total_cmp(&cands[a].2));
    // Every complete lattice the seeds lead to; the largest is the board. A background can
    // hold a small printed checker of the same size (a sticker, a patterned object), and its
    // high-contrast small squares give the strongest saddles, so the first success is not
    // necessarily the calibration target.
    let mut found: Vec<Vec<[f32; 2]>> = Vec::new();
    let pts: Vec<[f32; 2]> = cands.iter().map(|c| [c.0, c.1]).collect();
    let resp: Vec<f32> = cands.iter().map(|c| c.2).collect();
    let buckets = Buckets::new(&pts, img.width(), img.height());
    for &seed in order.iter().take(200) {
        if found.iter().any(|g| g.contains(&pts[seed])) {
            continue;
        }
        // Board corners have similar contrast; weak saddles (mid-edge blips, texture) are
        // left out relative to the seed, so they cannot be taken into the lattice.
        let c = Cands {
            pts: &pts,
            resp: &resp,
            floor: 0.2 * resp[seed],
            buckets: &buckets,
        };
        if let Some(grid) = grow(img, &c, seed, cols, rows) {
            found.push(grid);
        }
    }
    let grid = found
        .into_iter()
        .max_by(|a, b| quad_area(a, cols, rows).total_cmp(&quad_area(b, cols, rows)))?;
    let spacing = min_spacing(&grid, cols, rows);
    let half = ((0.4 * spacing) as usize).clamp(2, 11);
    let crit = SubpixCriteria {
        max_iter: 30,
        eps: 0.001,
    };
    Some(
        grid.iter()
            .map(|&p| corner_subpix(img, p, half, crit))
            .collect(),
    )
}

/// Area of the quadrilateral of a lattice's four outer corners (pixels²).
fn quad_area(g: &[[f32; 2]], cols: usize, rows: usize) -> f32 {
    let q = [g[0], g[cols - 1], g[cols * rows - 1], g[(rows - 1) * cols]];
    let mut a = 0.0;
    for i in 0..4 {
        let (p, r) = (q[i], q[(i + 1) % 4]);
        a += p[0] * r[1] - p[1] * r[0];
    }
    0.5 * f32::abs(a)
}

fn min_spacing(g: &[[f32; 2]], cols: usize, rows: usize) -> f32 {
    let mut m = f32::INFINITY;
    for r in 0..rows {
        for c in 0..cols {
            let p = g[r * cols + c];
            for q in [
                (c + 1 < cols).then(|| g[r * cols + c + 1]),
                (r + 1 < rows).then(|| g[(r + 1) * cols + c]),
            ]
            .into_iter()
            .flatten()
            {
                m = m.min(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt());
            }
        }
    }
    m
}

fn gaussian_blur(img: &ImageView, sigma: f32) -> Vec<f32> {
    let (w, h) = (img.width(), img.height());
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|v| v / s).collect();
    let mut tmp = vec![0f32; w * h];
    let ru = r as usize;
    let mut rowf = vec![0f32; w + 2 * ru];
    for y in 0..h {
        // The row padded by edge replication, so every output takes the same taps in the same
        // order as the clamped form (bit-identical sums) without a clamp per tap.
        let row = img.row(y);
        for (xx, v) in rowf.iter_mut().enumerate() {
            *v = row[xx.saturating_sub(ru).min(w - 1)] as f32;
        }
        // Tap by tap over the whole row (vectorises); each output still sums its taps in
        // order starting from 0.0.
        let dst = &mut tmp[y * w..y * w + w];
        for (i, kv) in k.iter().enumerate() {
            for (t, v) in dst.iter_mut().zip(&rowf[i..i + w]) {
                *t += kv * v;
            }
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for (i, kv) in k.iter().enumerate() {
            let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
            let src = &tmp[yy * w..yy * w + w];
            let dst = &mut out[y * w..y * w + w];
            for x in 0..w {
                dst[x] += kv * src[x];
            }
        }
    }
    out
}

/// Saddle points (x, y, response) after non-maximum suppression.
fn saddle_candidates(img: &ImageView, expected: usize) -> Vec<(f32, f32, f32)> {
    let (w, h) = (img.width(), img.height());
    let b = gaussian_blur(img, 2.0);
    let mut resp = vec![0f32; w * h];
    let mut max = 0f32;
    for y in 2..h - 2 {
        for x in 2..w - 2 {
            let i = y * w + x;
            let ixx = b[i + 2] - 2.0 * b[i] + b[i - 2];
            let iyy = b[i + 2 * w] - 2.0 * b[i] + b[i - 2 * w];
            let ixy =
                (b[i + 2 * w + 2] - b[i + 2 * w - 2] - b[i - 2 * w + 2] + b[i - 2 * w - 2]) / 4.0;
            let r = ixy * ixy - ixx * iyy;
            if r > 0.0 {
                resp[i] = r;
                max = max.max(r);
            }
        }
    }
    let thr = 0.01 * max;
    let nms = 4usize;
    let mut out = Vec::new();
    for y in nms..h.saturating_sub(nms) {
        for x in nms..w - nms {
            let v = resp[y * w + x];
            if v <= thr {
                continue;
            }
            let mut is_max = true;
            'n: for yy in y - nms..=y + nms {
                for xx in x - nms..=x + nms {
                    let u = resp[yy * w + xx];
                    if u > v || (u == v && (yy, xx) < (y, x)) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                out.push((x as f32, y as f32, v));
            }
        }
    }
    out.sort_by(|a, b| b.2.total_cmp(&a.2));
    out.truncate((expected * 20).max(500));
    out
}

fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// Whether the image on a circle of radius `r` around `p` alternates dark, bright, dark,
/// bright — an X-junction of a chessboard, not an L-junction (one or three dark quadrants), an
/// edge or a blob. Samples in the grey band around the mid level keep the previous state, so
/// noise at a boundary cannot add transitions.
pub fn is_x_junction(img: &ImageView, p: [f32; 2], r: f32) -> bool {
    const N: usize = 32;
    static RING: std::sync::OnceLock<[[f32; 2]; N]> = std::sync::OnceLock::new();
    let ring = RING.get_or_init(|| {
        std::array::from_fn(|k| {
            let a = k as f32 * std::f32::consts::TAU / N as f32;
            [a.cos(), a.sin()]
        })
    });
    let mut v = [0f32; N];
    for (s, cs) in v.iter_mut().zip(ring) {
        *s = img.sample_bilinear(p[0] + r * cs[0], p[1] + r * cs[1]);
    }
    let lo = v.iter().cloned().fold(f32::INFINITY, f32::min);
    let hi = v.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    if hi - lo <= 8.0 {
        return false;
    }
    let (mid, band) = (0.5 * (lo + hi), 0.15 * (hi - lo));
    let mut states = [false; N];
    let mut n = 0;
    for &x in v.iter().filter(|&&x| (x - mid).abs() > band) {
        states[n] = x > mid;
        n += 1;
    }
    n > 0 && (0..n).filter(|&k| states[k] != states[(k + 1) % n]).count() == 4
}

/// Ring radius for the X-junction test of a node whose lattice step is `len` pixels: inside
/// the squares around it, clear of the blur at the junction.
fn ring_radius(len: f32) -> f32 {
    (0.3 * len).clamp(2.0, 10.0)
}

/// Grow a lattice from `seed`; `Some(corners row by row)` when it is exactly cols×rows.
fn grow(
    img: &ImageView,
    c: &Cands,
    seed: usize,
    cols: usize,
    rows: usize,
) -> Option<Vec<[f32; 2]>> {
    let (pts, resp) = (c.pts, c.resp);
    let p0 = pts[seed];
    // The 8 nearest eligible candidates, nearer first, equal distances by index.
    let mut near: Vec<(f32, usize)> = (0..pts.len())
        .filter(|&i| i != seed && resp[i] >= c.floor)
        .map(|i| (dist2(pts[i], p0), i))
        .collect();
    let by = |x: &(f32, usize), y: &(f32, usize)| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1));
    if near.len() > 8 {
        near.select_nth_unstable_by(7, by);
        near.truncate(8);
    }
    near.sort_unstable_by(by);
    let near: Vec<usize> = near.into_iter().map(|(_, i)| i).collect();
    let a = *near.first()?;
    let da = [pts[a][0] - p0[0], pts[a][1] - p0[1]];
    let la = dist2(pts[a], p0).sqrt();
    let b = *near.iter().skip(1).find(|&&i| {
        let d = [pts[i][0] - p0[0], pts[i][1] - p0[1]];
        let l = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let cos = (d[0] * da[0] + d[1] * da[1]) / (l * la);
        cos.abs() < 0.85 && l < 2.0 * la
    })?;
    let lb = dist2(pts[b], p0).sqrt();
    let r0 = ring_radius(la.min(lb));
    if ![seed, a, b].iter().all(|&i| is_x_junction(img, pts[i], r0)) {
        return None;
    }
    // Growth may run past the board (outer L-junctions of the border squares, clutter saddles
    // beyond the paper); it is bounded to a window a little larger than the board (growth into
    // a node outside it is skipped, not fatal — failing there lost boards next to clutter) and
    // cut back to the best complete cols×rows window below.
    let maxside = cols.max(rows) as i32 + 3;
    let mut grid = Lattice::new(maxside);
    let mut used = vec![false; pts.len()];
    for (k, i) in [((0, 0), seed), ((1, 0), a), ((0, 1), b)] {
        grid.insert(k, i);
        used[i] = true;
    }
    let mut changed = true;
    while changed {
        changed = false;
        let keys = grid.keys();
        let mut extent_now = grid.extent();
        for (i, j) in keys {
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let t = (i + di, j + dj);
                if grid.get(t).is_some() || !within(&extent_now, t, maxside) {
                    continue;
                }
                let Some(n) = grid.get((i, j)) else { continue };
                let p = pts[n];
                // Step along this axis: from the node behind, else from a neighbouring line.
                let step = if let Some(q) = grid.get((i - di, j - dj)) {
                    Some([p[0] - pts[q][0], p[1] - pts[q][1]])
                } else {
                    [(dj, di), (-dj, -di)].iter().find_map(|&(oi, oj)| {
                        let s = grid.get((i + oi, j + oj))?;
                        let e = grid.get((i + oi + di, j + oj + dj))?;
                        Some([pts[e][0] - pts[s][0], pts[e][1] - pts[s][1]])
                    })
                };
                let Some(step) = step else { continue };
                let pred = [p[0] + step[0], p[1] + step[1]];
                let len2 = step[0] * step[0] + step[1] * step[1];
                let tol2 = 0.35f32.powi(2) * len2;
                let best = c
                    .buckets
                    .nearest(pts, pred, tol2, |k| !used[k] && resp[k] >= c.floor)
                    .filter(|&(k, _)| is_x_junction(img, pts[k], ring_radius(len2.sqrt())));
                if let Some((k, _)) = best {
                    grid.insert(t, k);
                    used[k] = true;
                    changed = true;
                    let (mi, ma) = &mut extent_now;
                    *mi = (mi.0.min(t.0), mi.1.min(t.1));
                    *ma = (ma.0.max(t.0), ma.1.max(t.1));
                }
            }
        }
    }
    let (mi, ma) = grid.extent();
    // The complete window (either orientation) with the strongest total response.
    let mut best: Option<(f32, i32, i32, bool)> = None;
    for transposed in [false, true] {
        let (ww, wh) = if transposed {
            (rows, cols)
        } else {
            (cols, rows)
        };
        let (ww, wh) = (ww as i32, wh as i32);
        for i0 in mi.0..=ma.0 - ww + 1 {
            for j0 in mi.1..=ma.1 - wh + 1 {
                let mut sum = 0f32;
                let mut full = true;
                'w: for i in i0..i0 + ww {
                    for j in j0..j0 + wh {
                        match grid.get((i, j)) {
                            Some(k) => sum += resp[k],
                            None => {
                                full = false;
                                break 'w;
                            }
                        }
                    }
                }
                if full && best.is_none_or(|b| sum > b.0) {
                    best = Some((sum, i0, j0, transposed));
                }
            }
        }
    }
    let (_, i0, j0, transposed) = best?;
    // Every node of the chosen window was checked present above.
    let at = |i: usize, j: usize| pts[grid.get((i0 + i as i32, j0 + j as i32)).unwrap_or(seed)];
    // Rows of `cols` corners: along grid i, or along j when the window is transposed.
    let mut out: Vec<[f32; 2]> = if !transposed {
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (c, r)))
            .map(|(c, r)| at(c, r))
            .collect()
    } else {
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(i, j)| at(i, j))
            .collect()
    };
    // Keep the board's handedness: row direction × column direction > 0 in image coordinates.
    let x = [out[cols - 1][0] - out[0][0], out[cols - 1][1] - out[0][1]];
    let y = [
        out[(rows - 1) * cols][0] - out[0][0],
        out[(rows - 1) * cols][1] - out[0][1],
    ];
    if x[0] * y[1] - x[1] * y[0] < 0.0 {
        for r in 0..rows {
            out[r * cols..(r + 1) * cols].reverse();
        }
    }
    // Of the two remaining (180°-rotated) orders, start nearest the image's top-left.
    let (f, l) = (out[0], out[out.len() - 1]);
    if l[0] + l[1] < f[0] + f[1] {
        out.reverse();
    }
    Some(out)
}

/// Whether node `t` keeps the lattice within `maxside` nodes along both axes.
fn within(e: &((i32, i32), (i32, i32)), t: (i32, i32), maxside: i32) -> bool {
    let (mi, ma) = e;
    ma.0.max(t.0) - mi.0.min(t.0) < maxside && ma.1.max(t.1) - mi.1.min(t.1) < maxside
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    /// 40×40 image around a corner at (20, 20): `dark(qx, qy)` says which quadrants are black.
    fn corner(dark: impl Fn(bool, bool) -> bool) -> GrayImage {
        let mut img = GrayImage::new(40, 40);
        for y in 0..40 {
            for x in 0..40 {
                img.set(x, y, if dark(x >= 20, y >= 20) { 30 } else { 220 });
            }
        }
        img
    }

    #[test]
    fn x_junctions_pass_and_l_junctions_and_edges_do_not() {
        let x = corner(|a, b| a == b);
        let l = corner(|a, b| a && b);
        let three = corner(|a, b| a || b);
        let edge = corner(|a, _| a);
        let p = [19.5, 19.5];
        for r in [3.0, 6.0] {
            assert!(is_x_junction(&x.view().unwrap(), p, r));
            assert!(!is_x_junction(&l.view().unwrap(), p, r));
            assert!(!is_x_junction(&three.view().unwrap(), p, r));
            assert!(!is_x_junction(&edge.view().unwrap(), p, r));
        }
        assert!(!is_x_junction(
            &GrayImage::new(40, 40).view().unwrap(),
            p,
            4.0
        ));
    }
}
