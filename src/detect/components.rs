//! The fast contour stage: outer borders only, and only of the dark components whose bounding
//! box could hold a marker's border.
//!
//! A (non-inverted) marker's edge is the outer border of its dark component; hole borders only
//! matter for inverted markers (measured: dropping hole candidates changes no detection on the
//! rendered sets). In clutter, most of the border pixels of a binary image belong to specks and
//! to sprawling blobs, and Suzuki's algorithm follows all of them. Here the dark pixels are
//! first grouped into 8-connected components by run-length union–find (work per run, not per
//! pixel), each component gets its bounding box, and only then is the outer border followed —
//! from the component's first pixel in raster order, which is exactly where Suzuki's scan starts
//! it, so the points and their order are the same as [`super::contours::Contours::find`]'s.
//!
//! The box bounds the border of a convex shape: an 8-connected closed border around a convex
//! region of `bw × bh` pixels has at most `2(bw + bh)` points. A component whose box cannot
//! give `min_len` points even with `slack` for ragged edges is skipped unfollowed, and a border
//! that grows past `slack · 2(bw + bh)` is abandoned: it is far from convex, so no quad.

use super::contours::{follow, neighbour_offsets, Contour, Contours};
use super::threshold::BinaryImage;

/// A run of dark pixels in padded coordinates: `x0..x1` on row `y`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Run {
    x0: u32,
    x1: u32,
    y: u32,
}

/// Reusable buffers of the component stage.
#[derive(Default)]
pub struct Components {
    runs: Vec<Run>,
    parent: Vec<u32>,
    /// Scratch: run starts and ends of one row.
    edges: Vec<u32>,
    /// Per root run: min x, max x (inclusive), max y of its component (min y is the root's row).
    bbox: Vec<[u32; 3]>,
}

/// Ratio of the longest quad border to the `2(bw + bh)` bound that is still followed. Measured
/// on the rendered 640x480 and 1280x720 sets: 1.0, 1.25 and 100 (no limit) find the same
/// markers; 1.25 leaves room for ragged edges.
pub const DEFAULT_SLACK: f32 = 1.25;

impl Components {
    /// Dark runs in the last labelled image (for profiling).
    pub fn run_count(&self) -> usize {
        self.runs.len()
    }

    /// Outer borders of `bin`'s dark components with `min_len..=max_len` points into `out`.
    pub fn find(
        &mut self,
        bin: BinaryImage<'_>,
        min_len: usize,
        max_len: usize,
        slack: f32,
        out: &mut Contours,
    ) {
        out.points.clear();
        out.contours.clear();
        let (w, h, stride) = (bin.width, bin.height, bin.stride);
        let data = bin.data;
        if w == 0 || h == 0 || data.len() < stride * (h + 2) || stride > u32::MAX as usize {
            return;
        }
        self.label(data, w, h, stride);
        let offs = neighbour_offsets(stride);
        for i in 0..self.runs.len() {
            if self.parent[i] as usize != i {
                continue;
            }
            let r = self.runs[i];
            let [x0, x1, y1] = self.bbox[i];
            let (bw, bh) = ((x1 - x0 + 1) as usize, (y1 - r.y + 1) as usize);
            // Fewest points any border of this box has: out to the far side and back.
            let least = 2 * bw.max(bh) - 2;
            let most = (slack * (2 * (bw + bh)) as f32) as usize;
            if most < min_len || least > max_len {
                continue;
            }
            let first = out.points.len();
            let start = r.y as usize * stride + r.x0 as usize;
            let ok = follow(
                data,
                start,
                false,
                &offs,
                stride,
                (max_len, most.max(1)),
                &mut out.points,
            );
            let n = out.points.len() - first;
            if ok && n >= min_len && n <= max_len {
                out.contours.push(Contour {
                    range: first..out.points.len(),
                    hole: false,
                });
            } else {
                out.points.truncate(first);
            }
        }
    }

    /// Runs of every row, union–find over 8-connected runs of neighbouring rows (the root of a
    /// component is its first run in raster order), and each root's bounding box.
    fn label(&mut self, data: &[u8], w: usize, h: usize, stride: usize) {
        self.runs.clear();
        self.parent.clear();
        self.edges.clear();
        self.edges.resize(w + 2, 0);
        let mut prev = 0..0;
        for y in 1..=h {
            let row = &data[y * stride..y * stride + w + 2];
            let start = self.runs.len();
            push_runs(row, y as u32, &mut self.edges, &mut self.runs);
            let cur = start..self.runs.len();
            self.parent.extend(cur.clone().map(|i| i as u32));
            // Two pointers over the previous row's runs and this row's.
            let (mut a, mut b) = (prev.start, cur.start);
            while a < prev.end && b < cur.end {
                let (ra, rb) = (self.runs[a], self.runs[b]);
                // 8-connected: the runs overlap once widened by one pixel.
                if ra.x0 <= rb.x1 && rb.x0 <= ra.x1 {
                    if self.parent[b] as usize == b {
                        // First contact of run b: it joins a's component. Pointing at `a`
                        // (earlier than b) is enough; the pass below resolves chains.
                        self.parent[b] = a as u32;
                    } else {
                        union(&mut self.parent, a, b);
                    }
                }
                // Advance whichever run ends first (branch-free: this is unpredictable).
                let step_a = (ra.x1 < rb.x1) as usize;
                a += step_a;
                b += 1 - step_a;
            }
            prev = cur;
        }
        // Every parent is an earlier run, so one forward pass turns each into its root (the
        // parent's parent is already a root when it is reached), and grows the roots' boxes.
        self.bbox.clear();
        self.bbox.resize(self.runs.len(), [0; 3]);
        for i in 0..self.runs.len() {
            let r = self.parent[self.parent[i] as usize] as usize;
            self.parent[i] = r as u32;
            let run = self.runs[i];
            if r == i {
                self.bbox[i] = [run.x0, run.x1 - 1, run.y];
            } else {
                let b = &mut self.bbox[r];
                b[0] = b[0].min(run.x0);
                b[1] = b[1].max(run.x1 - 1);
                b[2] = run.y;
            }
        }
        // `parent[i] == i` exactly for the roots.
    }
}

/// Append the runs of non-zero bytes of one padded row (its first and last byte are the zero
/// frame). 64 bytes at a time are packed into a 64-bit mask (eight bytes per multiply) and
/// only the bit transitions are visited: the work is per run, not per pixel, and there is no
/// data-dependent branch per byte. `edges` is scratch of at least `row.len()` entries.
fn push_runs(row: &[u8], y: u32, edges: &mut [u32], runs: &mut Vec<Run>) {
    const LOW: u64 = 0x0101_0101_0101_0101;
    // Byte k (0 or 1) of a little-endian word lands on bit 56 + k; no two products overlap.
    const PACK: u64 = 0x0102_0408_1020_4080;
    // Values above 1 (border marks) count as dark: bit 1 is folded into bit 0.
    let pack8 = |c: &[u8]| {
        let v = u64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
        (((v | v >> 1) & LOW).wrapping_mul(PACK)) >> 56
    };
    let mut n = 0usize;
    let mut carry = 0u64;
    let mut emit = |m: u64, base: usize, n: &mut usize| {
        // A set bit where the pixel differs from its left neighbour: a run starts or ends.
        let mut t = m ^ (m << 1 | carry);
        carry = m >> 63;
        while t != 0 {
            if let Some(e) = edges.get_mut(*n) {
                *e = (base + t.trailing_zeros() as usize) as u32;
            }
            *n += 1;
            t &= t - 1;
        }
    };
    let blocks = row.chunks_exact(64);
    let tail = blocks.remainder();
    for (bi, b) in blocks.enumerate() {
        let mut m = 0u64;
        for (k, c) in b.chunks_exact(8).enumerate() {
            m |= pack8(c) << (8 * k);
        }
        emit(m, bi * 64, &mut n);
    }
    let mut m = 0u64;
    for (k, &v) in tail.iter().enumerate() {
        m |= ((v != 0) as u64) << k;
    }
    emit(m, row.len() - tail.len(), &mut n);
    // The row ends light (the frame), so the edges pair up as start, end.
    for p in edges[..n.min(edges.len())].chunks_exact(2) {
        runs.push(Run {
            x0: p[0],
            x1: p[1],
            y,
        });
    }
}

fn find(parent: &mut [u32], mut x: usize) -> usize {
    while parent[x] as usize != x {
        let p = parent[x] as usize;
        parent[x] = parent[p];
        x = p;
    }
    x
}

/// Join the components of runs `a` and `b`; the smaller index (earlier in raster order) is the root.
fn union(parent: &mut [u32], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra < rb {
        parent[rb] = ra as u32;
    } else if rb < ra {
        parent[ra] = rb as u32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::contours::Contours;

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *seed >> 33
    }

    #[test]
    fn runs_equal_a_byte_by_byte_scan() {
        let mut seed = 5;
        for n in [2usize, 3, 9, 16, 17, 40, 63, 64, 65, 67, 128, 130, 200] {
            for density in [1u64, 3, 5, 8] {
                let mut row: Vec<u8> = (0..n)
                    .map(|_| (lcg(&mut seed) % 10 < density) as u8)
                    .collect();
                row[0] = 0;
                row[n - 1] = 0;
                let mut want = vec![];
                let mut x = 0;
                while x < n {
                    if row[x] != 0 {
                        let s = x;
                        while row[x] != 0 {
                            x += 1;
                        }
                        want.push(Run {
                            x0: s as u32,
                            x1: x as u32,
                            y: 7,
                        });
                    }
                    x += 1;
                }
                let mut got = vec![];
                push_runs(&row, 7, &mut vec![0; n], &mut got);
                assert_eq!(got, want, "{row:?}");
            }
        }
    }

    /// On random blobs the outer borders are exactly Suzuki's outer borders (same points, same
    /// order) for every component the box test keeps.
    #[test]
    fn outer_borders_equal_suzuki_outer_borders() {
        let mut seed = 11;
        let (w, h) = (61, 37);
        let stride = w + 2;
        for density in [2u64, 4, 6] {
            let mut img = vec![0u8; stride * (h + 2)];
            for y in 1..=h {
                for x in 1..=w {
                    img[y * stride + x] = (lcg(&mut seed) % 10 < density) as u8;
                }
            }
            let mut a = img.clone();
            let mut suzuki = Contours::default();
            suzuki.find(
                BinaryImage {
                    data: &mut a,
                    width: w,
                    height: h,
                    stride,
                },
                1,
                10_000,
            );
            let want: Vec<Vec<[i32; 2]>> = suzuki
                .contours
                .iter()
                .filter(|c| !c.hole)
                .map(|c| suzuki.points[c.range.clone()].to_vec())
                .collect();
            let mut b = img.clone();
            let mut out = Contours::default();
            Components::default().find(
                BinaryImage {
                    data: &mut b,
                    width: w,
                    height: h,
                    stride,
                },
                1,
                10_000,
                1000.0,
                &mut out,
            );
            let got: Vec<Vec<[i32; 2]>> = out
                .contours
                .iter()
                .map(|c| out.points[c.range.clone()].to_vec())
                .collect();
            assert_eq!(got, want, "density {density}");
            assert!(got.len() > 3);
        }
    }
}
