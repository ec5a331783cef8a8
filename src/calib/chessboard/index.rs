//! Look-up structures of chessboard lattice growth. Growth asks, for every node and direction,
//! which eligible candidate lies nearest a predicted position; scanning every candidate for
//! that (and keeping the lattice in a hash map) was most of the detector's time. The answers
//! are exactly those of the scan: same distances, ties to the lowest candidate index.

/// The saddle candidates one seed's growth may take: those with a response at least `floor`.
pub struct Cands<'a> {
    pub pts: &'a [[f32; 2]],
    pub resp: &'a [f32],
    pub floor: f32,
    pub buckets: &'a Buckets,
}

/// Candidate indices bucketed in square cells of the image (counting sort, so each cell
/// lists its candidates in ascending index).
pub struct Buckets {
    nx: usize,
    ny: usize,
    start: Vec<usize>,
    items: Vec<usize>,
}

/// Cell side in pixels: a few cells cover the search radius of a typical lattice step.
const CELL: f32 = 16.0;

impl Buckets {
    pub fn new(pts: &[[f32; 2]], width: usize, height: usize) -> Self {
        let nx = width.div_ceil(CELL as usize).max(1);
        let ny = height.div_ceil(CELL as usize).max(1);
        let cell_of = |p: [f32; 2]| {
            let cx = ((p[0] / CELL).floor().max(0.0) as usize).min(nx - 1);
            let cy = ((p[1] / CELL).floor().max(0.0) as usize).min(ny - 1);
            cy * nx + cx
        };
        let mut start = vec![0usize; nx * ny + 1];
        for &p in pts {
            start[cell_of(p) + 1] += 1;
        }
        for c in 0..nx * ny {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut items = vec![0usize; pts.len()];
        for (k, &p) in pts.iter().enumerate() {
            let c = cell_of(p);
            items[fill[c]] = k;
            fill[c] += 1;
        }
        Buckets {
            nx,
            ny,
            start,
            items,
        }
    }

    /// The eligible candidate nearest `c` with squared distance below `r2` (ties: lowest
    /// index), and that squared distance.
    pub fn nearest(
        &self,
        pts: &[[f32; 2]],
        c: [f32; 2],
        r2: f32,
        eligible: impl Fn(usize) -> bool,
    ) -> Option<(usize, f32)> {
        // One pixel of margin so float rounding of the radius cannot drop a cell.
        let r = r2.sqrt() + 1.0;
        let range = |v: f32, n: usize| {
            let lo = ((v - r) / CELL).floor();
            let hi = ((v + r) / CELL).floor();
            if !(hi >= 0.0 && lo < n as f32) {
                return None;
            }
            Some((lo.max(0.0) as usize, (hi as usize).min(n - 1)))
        };
        let (x0, x1) = range(c[0], self.nx)?;
        let (y0, y1) = range(c[1], self.ny)?;
        let mut best: Option<(usize, f32)> = None;
        for cy in y0..=y1 {
            for cx in x0..=x1 {
                let cell = cy * self.nx + cx;
                for &k in &self.items[self.start[cell]..self.start[cell + 1]] {
                    if !eligible(k) {
                        continue;
                    }
                    let p = pts[k];
                    let d = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2);
                    if d < r2 && best.is_none_or(|(bk, bd)| d < bd || (d == bd && k < bk)) {
                        best = Some((k, d));
                    }
                }
            }
        }
        best
    }
}

/// Lattice nodes (candidate indices) by integer coordinates relative to the seed, in a dense
/// square: growth keeps every node within `maxside` of the seed along both axes.
pub struct Lattice {
    half: i32,
    side: i32,
    cells: Vec<Option<usize>>,
}

impl Lattice {
    pub fn new(maxside: i32) -> Self {
        let side = 2 * maxside + 1;
        Lattice {
            half: maxside,
            side,
            cells: vec![None; (side * side) as usize],
        }
    }

    fn index(&self, (i, j): (i32, i32)) -> Option<usize> {
        let (a, b) = (i + self.half, j + self.half);
        (a >= 0 && b >= 0 && a < self.side && b < self.side).then(|| (a * self.side + b) as usize)
    }

    pub fn get(&self, t: (i32, i32)) -> Option<usize> {
        self.cells[self.index(t)?]
    }

    /// Sets node `t` (ignored outside the square, which growth's bound never reaches).
    pub fn insert(&mut self, t: (i32, i32), k: usize) {
        if let Some(ix) = self.index(t) {
            self.cells[ix] = Some(k);
        }
    }

    /// Occupied coordinates in ascending (i, j) order.
    pub fn keys(&self) -> Vec<(i32, i32)> {
        let mut out = Vec::new();
        for a in 0..self.side {
            for b in 0..self.side {
                if self.cells[(a * self.side + b) as usize].is_some() {
                    out.push((a - self.half, b - self.half));
                }
            }
        }
        out
    }

    /// (min, max) of the occupied coordinates.
    pub fn extent(&self) -> ((i32, i32), (i32, i32)) {
        let mut mi = (i32::MAX, i32::MAX);
        let mut ma = (i32::MIN, i32::MIN);
        for (i, j) in self.keys() {
            mi = (mi.0.min(i), mi.1.min(j));
            ma = (ma.0.max(i), ma.1.max(j));
        }
        (mi, ma)
    }
}
