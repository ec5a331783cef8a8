//! Random scenes: N markers at random 3D poses chosen to hit a pixel-size range, fully inside
//! the image and not overlapping (quiet zones included).

use super::{Background, Effects, MarkerPlacement, Rng, SceneSpec, SynthCamera};
use crate::dictionary::Dictionary;
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

/// Knobs of `random_scene`.
#[derive(Clone, Debug)]
pub struct RandomSceneOptions {
    pub width: usize,
    pub height: usize,
    /// `None`: square pixels, f = 0.85 · width (≈ 61° horizontal field of view), centred.
    pub camera: Option<SynthCamera>,
    pub dictionary: Dictionary,
    /// Markers to place (fewer are placed if they do not fit after many tries).
    pub markers: usize,
    /// Marker side in pixels (perimeter / 4 of the border quad), drawn log-uniformly so small
    /// markers — the hard ones — are as common per octave as large ones.
    pub min_px: f64,
    pub max_px: f64,
    /// Distance of the marker centre (camera z), metres.
    pub min_dist_m: f64,
    pub max_dist_m: f64,
    /// If set, the printed length is drawn from this range and the distance follows from the
    /// pixel size (rejected if outside the distance range); otherwise the distance is drawn and
    /// the length follows.
    pub length_range_m: Option<(f64, f64)>,
    /// Largest angle between the marker normal and the line of sight to its centre.
    pub max_tilt_deg: f64,
    pub border_bits: u32,
    pub quiet_cells: f64,
    /// Sheets (quiet zone included) stay this far inside the image border…
    pub margin_px: f64,
    /// …and this far from each other.
    pub gap_px: f64,
    /// `None`: procedural clutter at `clutter`, seeded from the scene seed.
    pub background: Option<Background>,
    pub clutter: f64,
    /// Effects; their noise seed is replaced by one derived from the scene seed.
    pub effects: Effects,
    pub marker_levels: [u8; 2],
}

impl RandomSceneOptions {
    /// VGA-ish defaults: 4 markers, 15–300 px, 0.2–3 m, tilt ≤ 70°, moderate clutter, no effects.
    pub fn new(width: usize, height: usize, dictionary: Dictionary) -> Self {
        Self {
            width,
            height,
            camera: None,
            dictionary,
            markers: 4,
            min_px: 15.0,
            max_px: 300.0,
            min_dist_m: 0.2,
            max_dist_m: 3.0,
            length_range_m: None,
            max_tilt_deg: 70.0,
            border_bits: 1,
            quiet_cells: 1.0,
            margin_px: 3.0,
            gap_px: 4.0,
            background: None,
            clutter: 0.5,
            effects: Effects::default(),
            marker_levels: [20, 235],
        }
    }

    /// The camera these options use.
    pub fn camera(&self) -> SynthCamera {
        self.camera.unwrap_or_else(|| {
            SynthCamera::centred(self.width, self.height, 0.85 * self.width as f64)
        })
    }
}

/// A random scene, deterministic for `rng_seed`. Marker ids are distinct (drawn without
/// replacement). Each marker is retried up to 400 times; if it still does not fit (large markers
/// in a small image) the scene simply has fewer markers, so always read `spec.markers.len()`.
pub fn random_scene(rng_seed: u64, opts: &RandomSceneOptions) -> SceneSpec {
    let mut rng = Rng::new(Rng::derive(rng_seed, 1));
    let cam = opts.camera();
    let mut spec = SceneSpec::new(opts.width, opts.height, cam, opts.dictionary.clone());
    spec.background = opts.background.clone().unwrap_or(Background::Procedural {
        seed: Rng::derive(rng_seed, 3),
        clutter: opts.clutter,
    });
    spec.effects = opts.effects.clone();
    spec.effects.seed = Rng::derive(rng_seed, 2);
    spec.marker_levels = opts.marker_levels;

    let mut ids: Vec<u32> = (0..opts.dictionary.len() as u32).collect();
    for i in (1..ids.len()).rev() {
        ids.swap(i, rng.below(i + 1));
    }
    let mut placed_quads: Vec<[[f64; 2]; 4]> = Vec::new();
    let (lo, hi) = (opts.min_px.max(1.0), opts.max_px.max(opts.min_px.max(1.0)));
    'markers: for &id in ids.iter().take(opts.markers) {
        // Keep a drawn size for many pose tries before drawing another: redrawing the size on
        // every failure would bias the scene towards small markers (large ones fail more often).
        for _ in 0..20 {
            let target = rng.range(lo.ln(), hi.ln()).exp();
            for _ in 0..20 {
                if let Some((m, quad)) = try_place(&mut rng, opts, &cam, id, target) {
                    if placed_quads
                        .iter()
                        .all(|q| separated(q, &quad, opts.gap_px))
                    {
                        placed_quads.push(quad);
                        spec.markers.push(m);
                        continue 'markers;
                    }
                }
            }
        }
    }
    spec
}

/// One placement attempt: `None` if it breaks a constraint other than overlap.
fn try_place(
    rng: &mut Rng,
    o: &RandomSceneOptions,
    cam: &SynthCamera,
    id: u32,
    target: f64,
) -> Option<(MarkerPlacement, [[f64; 2]; 4])> {
    let (lo, hi) = (o.min_px.max(1.0), o.max_px.max(o.min_px.max(1.0)));
    let f = (cam.fx + cam.fy) / 2.0;
    let (z, mut length) = match o.length_range_m {
        Some((a, b)) => {
            let l = rng.range(a, b.max(a));
            (f * l / target, l)
        }
        None => {
            let z = rng.range(o.min_dist_m, o.max_dist_m.max(o.min_dist_m));
            (z, target * z / f)
        }
    };
    if z < o.min_dist_m * 0.999 || z > o.max_dist_m * 1.001 {
        return None;
    }
    // Centre drawn where a frontal sheet of this size would fit (tilt and rotation may still
    // push it out; that attempt is then rejected below).
    let n = o.dictionary.marker_size;
    let cells = n as f64 + 2.0 * o.border_bits.max(1) as f64;
    let r = target / 2.0 * (cells + 2.0 * o.quiet_cells.max(0.0)) / cells + o.margin_px;
    let span = |len: usize| {
        let hi = len as f64 - 1.0 - r;
        if hi > r {
            (r, hi)
        } else {
            (0.0, len as f64 - 1.0)
        }
    };
    let ((u0, u1), (v0, v1)) = (span(o.width), span(o.height));
    let u = rng.range(u0, u1);
    let v = rng.range(v0, v1);
    let ray = cam.pixel_ray(u, v)?;
    let ray = Vector3::from(ray);
    let t = ray * z;
    let tilt = rng.range(0.0, o.max_tilt_deg.clamp(0.0, 89.0)).to_radians();
    let psi = rng.range(0.0, std::f64::consts::TAU);
    let phi = rng.range(0.0, std::f64::consts::TAU);
    let rot = oriented(&ray, tilt, psi, phi);
    let mut m = MarkerPlacement::from_rotation(id, length, &rot, [t.x, t.y, t.z]);
    m.border_bits = o.border_bits.max(1);
    m.quiet_cells = o.quiet_cells.max(0.0);
    // The side in pixels is nearly proportional to the length at a fixed centre: a few fixed-point
    // steps land on the target to well under a percent.
    for _ in 0..4 {
        let side = side_px(cam, &m)?;
        length *= target / side;
        m.length_m = length;
    }
    let side = side_px(cam, &m)?;
    if side < lo * 0.995
        || side > hi * 1.005
        || o.length_range_m
            .is_some_and(|(a, b)| length < a * 0.9 || length > b * 1.1)
    {
        return None;
    }
    // Inside the image with margin, along the densely sampled (possibly curved) outline.
    let outer = m.square_camera(m.outer_half(n));
    let (w, h) = (o.width as f64, o.height as f64);
    for k in 0..4 {
        for s in 0..8 {
            let p = outer[k] + (outer[(k + 1) % 4] - outer[k]) * (s as f64 / 8.0);
            let [x, y] = cam.project([p.x, p.y, p.z])?;
            if x < o.margin_px
                || y < o.margin_px
                || x > w - 1.0 - o.margin_px
                || y > h - 1.0 - o.margin_px
            {
                return None;
            }
        }
    }
    let mut quad = [[0.0; 2]; 4];
    for (q, p) in quad.iter_mut().zip(outer.iter()) {
        *q = cam.project([p.x, p.y, p.z])?;
    }
    Some((m, quad))
}

/// Marker → camera rotation: facing back along `ray`, upright (marker y = image up), then turned
/// in-plane by `phi` and tilted by `tilt` about the in-plane axis at angle `psi`.
pub(crate) fn oriented(ray: &Vector3<f64>, tilt: f64, psi: f64, phi: f64) -> Matrix3<f64> {
    let a = -ray.normalize();
    let mut x0 = Vector3::x() - a * a.x;
    if x0.norm() < 1e-6 {
        x0 = Vector3::y() - a * a.y;
    }
    let x0 = x0.normalize();
    let y0 = a.cross(&x0);
    let r0 = Matrix3::from_columns(&[x0, y0, a]);
    let rz = *Rotation3::from_axis_angle(&Vector3::z_axis(), phi).matrix();
    let axis = Unit::new_normalize(x0 * psi.cos() + y0 * psi.sin());
    let rt = *Rotation3::from_axis_angle(&axis, tilt).matrix();
    rt * r0 * rz
}

fn side_px(cam: &SynthCamera, m: &MarkerPlacement) -> Option<f64> {
    let c = m.corners_camera();
    let mut p = [[0.0; 2]; 4];
    for (q, v) in p.iter_mut().zip(c.iter()) {
        *q = cam.project([v.x, v.y, v.z])?;
    }
    Some(
        (0..4)
            .map(|k| (p[k][0] - p[(k + 1) % 4][0]).hypot(p[k][1] - p[(k + 1) % 4][1]))
            .sum::<f64>()
            / 4.0,
    )
}

/// Separating-axis test for two convex quads with a required gap (pixels).
pub(crate) fn separated(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4], gap: f64) -> bool {
    for poly in [a, b] {
        for k in 0..4 {
            let (p, q) = (poly[k], poly[(k + 1) % 4]);
            let (nx, ny) = (q[1] - p[1], p[0] - q[0]);
            let len = nx.hypot(ny);
            if len < 1e-12 {
                continue;
            }
            let proj = |pt: &[f64; 2]| (pt[0] * nx + pt[1] * ny) / len;
            let (amin, amax) = minmax(a.iter().map(proj));
            let (bmin, bmax) = minmax(b.iter().map(proj));
            if amax + gap <= bmin || bmax + gap <= amin {
                return true;
            }
        }
    }
    false
}

fn minmax(it: impl Iterator<Item = f64>) -> (f64, f64) {
    it.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frontal_orientation_is_upright() {
        let r = oriented(&Vector3::new(0.0, 0.0, 1.0), 0.0, 0.0, 0.0);
        // Marker x → camera x (image right), marker y → camera −y (image up), z → towards camera.
        assert!((r.column(0) - Vector3::x()).norm() < 1e-12);
        assert!((r.column(1) + Vector3::y()).norm() < 1e-12);
        assert!((r.column(2) + Vector3::z()).norm() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn tilt_is_the_angle_to_the_line_of_sight() {
        let ray = Vector3::new(0.3, -0.2, 1.0);
        let r = oriented(&ray, 0.5, 1.1, 2.0);
        let cosang = r.column(2).dot(&(-ray.normalize()));
        assert!((cosang - 0.5f64.cos()).abs() < 1e-12);
    }

    #[test]
    fn separation_test() {
        let sq = |x: f64| [[x, 0.0], [x + 10.0, 0.0], [x + 10.0, 10.0], [x, 10.0]];
        assert!(separated(&sq(0.0), &sq(15.0), 4.0));
        assert!(!separated(&sq(0.0), &sq(12.0), 4.0));
        assert!(!separated(&sq(0.0), &sq(5.0), 0.0));
    }
}
