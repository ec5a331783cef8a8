//! The image pyramid and the plan of the candidate search, so that the search follows the image
//! size and the smallest marker wanted instead of fixed pixel windows.
//!
//! Level `k` is the image decimated `k` times by 2×2 means (`decimate::half`), `2^k` full
//! pixels per level pixel. The search runs its small threshold window on the *base* level, the
//! coarsest one at which the smallest wanted marker is still [`DetectorParams::search_marker_px`]
//! wide, and its wide windows one level coarser (and coarser still for very large frames, so
//! that the thick border of a marker filling the frame is still thin against the window):
//! ArUco 3's scheme (Romero-Ramírez et al. 2018), candidates found at a coarse level, their bits
//! read and their corners refined at full resolution. At 640x480 and 1280x720 with the default
//! parameters the base level is the image itself and the plan is the fixed two-window search
//! these sizes were tuned with (windows 5 at full and 21 at half resolution); at 4056x3040
//! (Raspberry Pi HQ camera) or 4608x3456 (phone) it runs one or two levels down.

use super::decimate;
use super::params::DetectorParams;
use crate::image::ImageView;

/// Most levels above the frame (level 7 of a 8192-pixel frame is 64 pixels wide).
pub const MAX_LEVEL: usize = 7;
/// Most threshold passes per frame.
pub const MAX_PASSES: usize = 16;

/// One threshold pass: a window (odd, in level pixels) on a level.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pass {
    pub level: usize,
    pub win: usize,
}

/// The passes of one frame, coarsest level needed first built.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Plan {
    /// The level of the small windows.
    pub base: usize,
    pub passes: heapless::Vec<Pass, MAX_PASSES>,
}

impl Plan {
    /// The coarsest level any pass runs on.
    pub fn top(&self) -> usize {
        self.passes.iter().map(|p| p.level).max().unwrap_or(0)
    }
}

/// Size of level `k` of a `w × h` frame.
pub fn level_size(w: usize, h: usize, k: usize) -> (usize, usize) {
    (w >> k, h >> k)
}

/// A level can be searched when the level it is decimated from is at least 16 pixels each way
/// (the frame itself always can).
fn usable(w: usize, h: usize, k: usize) -> bool {
    if k == 0 {
        return true;
    }
    let (pw, ph) = level_size(w, h, k - 1);
    k <= MAX_LEVEL && pw >= 16 && ph >= 16
}

/// The search plan for a `w × h` frame (allocation-free).
pub fn plan(p: &DetectorParams, w: usize, h: usize) -> Plan {
    let smallest = p.smallest_marker_px(w, h);
    let mut base = 0;
    while usable(w, h, base + 1) && smallest / f64::from(1u32 << (base + 1)) >= p.search_marker_px {
        base += 1;
    }
    let mut out = Plan {
        base,
        passes: heapless::Vec::new(),
    };
    let coarse_ok = usable(w, h, base + 1);
    for win in p.window_sizes() {
        if !(coarse_ok && win >= p.half_resolution_min_window) {
            if out.passes.push(Pass { level: base, win }).is_err() {
                break;
            }
            continue;
        }
        let win = ((win / 2) | 1).max(3);
        // The wide window on one level down, and on every further level while the one
        // before is still large.
        let mut level = base + 1;
        while out.passes.push(Pass { level, win }).is_ok() {
            let (lw, lh) = level_size(w, h, level);
            if lw.min(lh) <= p.coarse_search_max_side || !usable(w, h, level + 1) {
                break;
            }
            level += 1;
        }
    }
    out
}

/// Reusable levels `1..` of the pyramid (level 0 is the caller's frame).
#[derive(Default)]
pub struct Pyramid {
    levels: Vec<Vec<u8>>,
    sizes: [(usize, usize); MAX_LEVEL + 1],
}

impl Pyramid {
    /// Build levels `1..=top` of `img` (each the 2×2 mean of the one before). Allocates only
    /// when a level grows past what it held before. With a pool, level 1 (which reads the
    /// whole frame: most of the time at 4K) is made by row bands at the same time, with the
    /// same bytes.
    pub fn build(&mut self, img: ImageView<'_>, top: usize, pool: Option<&rayon::ThreadPool>) {
        let top = top.min(MAX_LEVEL);
        if self.levels.len() < top {
            self.levels.resize_with(top, Vec::new);
        }
        self.sizes[0] = (img.width(), img.height());
        for k in 1..=top {
            let (done, rest) = self.levels.split_at_mut(k - 1);
            let (pw, ph) = self.sizes[k - 1];
            let prev = if k == 1 {
                Some(img)
            } else {
                ImageView::from_packed(&done[k - 2], pw, ph).ok()
            };
            self.sizes[k] = match (prev, pool) {
                (Some(v), Some(pool)) if k == 1 => decimate::half_par(v, &mut rest[0], pool),
                (Some(v), _) => decimate::half(v, &mut rest[0]),
                (None, _) => (0, 0),
            };
        }
    }

    /// Level `k` (`0` = `img` itself), or `None` when it was not built or is empty.
    pub fn level<'a>(&'a self, img: ImageView<'a>, k: usize) -> Option<ImageView<'a>> {
        if k == 0 {
            return Some(img);
        }
        let (w, h) = *self.sizes.get(k)?;
        let data = self.levels.get(k - 1)?;
        ImageView::from_packed(data.get(..w * h)?, w, h).ok()
    }
}

/// A point of level `k` in full-resolution coordinates (pixel centres at integers on every
/// level): `2^k·u + (2^k − 1)/2`, written as `k` exact halving steps.
pub fn to_full(mut c: [f32; 2], k: usize) -> [f32; 2] {
    for _ in 0..k {
        c = decimate::to_full(c);
    }
    c
}

/// The inverse of [`to_full`].
pub fn from_full(mut c: [f32; 2], k: usize) -> [f32; 2] {
    for _ in 0..k {
        c = [(c[0] - 0.5) * 0.5, (c[1] - 0.5) * 0.5];
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::GrayImage;

    fn passes(p: &DetectorParams, w: usize, h: usize) -> Vec<(usize, usize)> {
        plan(p, w, h)
            .passes
            .iter()
            .map(|q| (q.level, q.win))
            .collect()
    }

    #[test]
    fn vga_and_720p_keep_the_two_window_search() {
        let p = DetectorParams::default();
        for (w, h) in [(640, 480), (1280, 720), (480, 640), (320, 240)] {
            assert_eq!(passes(&p, w, h), vec![(0, 5), (1, 11)], "{w}x{h}");
        }
        // A tiny frame has no half level: both windows at full resolution.
        assert_eq!(passes(&p, 20, 12), vec![(0, 5), (0, 21)]);
    }

    #[test]
    fn large_frames_search_lower_levels() {
        let p = DetectorParams::default();
        // 4608 px: the smallest marker (0.03 · 4608 / 4 = 34.6 px) is 17.3 px on level 1.
        let pl = plan(&p, 4608, 3456);
        assert_eq!(pl.base, 1);
        assert_eq!(pl.passes[0], Pass { level: 1, win: 5 });
        assert!(pl.passes[1..].iter().all(|q| q.win == 11 && q.level >= 2));
        // Asking for smaller markers keeps the search at full resolution.
        let small = DetectorParams {
            min_marker_px: 12.0,
            ..Default::default()
        };
        assert_eq!(plan(&small, 4608, 3456).base, 0);
    }

    #[test]
    fn level_coordinates_round_trip_and_match_block_centres() {
        // Level-2 pixel 0 covers full pixels 0..=3: its centre is 1.5.
        assert_eq!(to_full([0.0, 1.0], 2), [1.5, 5.5]);
        for k in 0..4 {
            let p = [12.25, 7.5];
            let q = from_full(to_full(p, k), k);
            assert!((q[0] - p[0]).abs() < 1e-5 && (q[1] - p[1]).abs() < 1e-5);
        }
    }

    #[test]
    fn pyramid_levels_are_repeated_block_means() {
        let data: Vec<u8> = (0..64 * 40).map(|i| (i * 37 % 251) as u8).collect();
        let img = GrayImage::from_vec(64, 40, data).unwrap();
        let v = img.view().unwrap();
        let mut pyr = Pyramid::default();
        pyr.build(v, 3, None);
        let mut want = vec![];
        let (w1, h1) = decimate::half(v, &mut want);
        let l1 = pyr.level(v, 1).unwrap();
        assert_eq!((l1.width(), l1.height()), (w1, h1));
        assert_eq!(l1.data(), &want[..]);
        let mut want2 = vec![];
        let l1v = ImageView::from_packed(&want, w1, h1).unwrap();
        assert_eq!(decimate::half(l1v, &mut want2), (16, 10));
        assert_eq!(pyr.level(v, 2).unwrap().data(), &want2[..]);
        assert_eq!(pyr.level(v, 3).unwrap().width(), 8);
        assert!(pyr.level(v, 4).is_none());
    }
}
