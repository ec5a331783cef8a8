//! Single-marker pose: detected corners → the marker's pose in the camera (OpenCV's `rvec`,
//! `tvec` convention), with the second IPPE solution, an ambiguity figure and a quality flag.
//!
//! Pipeline: undistort the corners (converged, not OpenCV's 5 fixed-point steps), IPPE on the
//! square (two candidate poses), Levenberg–Marquardt on both in pixels through the distortion
//! model, then keep the one with the lower reprojection error — unless the two are too close to
//! call and the caller knows the previous pose, in which case the one nearer that is kept.

pub use crate::geometry::se3::Pose;

use crate::detect::Marker;
use crate::geometry::camera::Camera;
use crate::geometry::ippe::{ippe_square, square_object_points};
use crate::geometry::lm::{inverse_spd6, pose_jacobian4, refine_pose, reprojection_rms};
use nalgebra::{Matrix2, Matrix6, SMatrix, Vector2, Vector3};
use serde::Serialize;

/// Tunables for [`estimate_marker_pose`].
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct PoseOptions {
    /// Refine with Levenberg–Marquardt (in pixels, with distortion). Default true.
    pub refine: bool,
    /// LM iteration cap. Default 20 (it converges in 3–6 from an IPPE start).
    pub max_iterations: usize,
    /// A pose whose RMS reprojection error (pixels) exceeds this is `flagged`. Default 2.0.
    pub max_reproj_px: f64,
    /// Above this `ambiguity` the choice by reprojection error is considered unsafe, and the
    /// previous pose (when given) decides. Default 0.6.
    pub ambiguity_threshold: f64,
    /// Pixel error added to both errors before taking their ratio, so that two solutions both
    /// fitting within the detector's noise count as ambiguous, and 0/0 is avoided. Default 0.1.
    pub ambiguity_floor_px: f64,
    /// Prior 1-σ corner noise per pixel coordinate, for the pose covariance, of a marker whose
    /// mean side is `pixel_sigma_ref_side_px`; other sizes scale by
    /// `pixel_sigma_side_exponent` (see [`PoseOptions::prior_pixel_sigma`]). Default 0.070 px at
    /// 40 px: the default detector's corner error on rendered frames with the held-out scenes'
    /// blur and noise, fitted by maximum likelihood on walks that are not fix_covariance's
    /// (tests/corner_noise.rs; docs/POSE.md "Covariance of a fix"). A recording made before
    /// the field existed replays with 0.09, the constant of then.
    #[serde(default = "default_pixel_sigma")]
    pub pixel_sigma_px: f64,
    /// The marker side (px, the quad's mean side) at which the prior is `pixel_sigma_px`.
    /// Default 40 px (about the median marker of the walk the model was fitted on).
    #[serde(default = "default_pixel_sigma_ref_side")]
    pub pixel_sigma_ref_side_px: f64,
    /// How the prior corner noise falls with the marker's side s: σ₀(s) = `pixel_sigma_px` ·
    /// (`pixel_sigma_ref_side_px` / s)^this. The detector's corners are intersections of lines
    /// fitted to the sides' edge points; a longer side has more of them, so its line (and both
    /// corners on it) is better placed. Default 0.82, the default detector's measured fall-off
    /// (0.20 px at 12–16 px, 0.14 at 16–23, 0.066 at 32–45, 0.050 at 64–90 px:
    /// tests/corner_noise.rs). A recording made before this field existed replays with 0
    /// (`#[serde(default)]`: one constant σ₀ whatever the size), as it was made.
    #[serde(default)]
    pub pixel_sigma_side_exponent: f64,
    /// Weight of that prior, in residual degrees of freedom: the σ used is
    /// √((ν₀·σ₀² + Σr²) / (ν₀ + 2)), pooling the prior with the marker's own 8 residuals
    /// (2 degrees of freedom after the 6 pose parameters). Default 8. A marker's own residuals
    /// alone would make the covariance useless (with 2 dof the estimate is 0.1× the truth one
    /// time in 100), the prior alone would miss a badly fitting marker.
    #[serde(default = "default_pixel_sigma_dof")]
    pub pixel_sigma_prior_dof: f64,
    /// When the two IPPE solutions refine into one minimum (the marker is seen near the fold
    /// where its mirror ambiguity closes), widen the covariance along the line to the mirror
    /// solution: see [`MERGED_BRANCH_SPREAD`]. Default true. A recording made before this
    /// field existed replays without it (`#[serde(default)]`: false), as it was made.
    #[serde(default)]
    pub merged_branch_spread: bool,
}

/// `pixel_sigma_px` of a recording made before the field existed: the constant of then.
fn default_pixel_sigma() -> f64 {
    0.09
}

/// `PoseOptions::default()`'s σ at the reference side (tests/corner_noise.rs).
const DEFAULT_PIXEL_SIGMA_PX: f64 = 0.070;

/// `PoseOptions::default()`'s fall-off with the side (tests/corner_noise.rs).
const DEFAULT_PIXEL_SIGMA_SIDE_EXPONENT: f64 = 0.82;

fn default_pixel_sigma_dof() -> f64 {
    8.0
}

fn default_pixel_sigma_ref_side() -> f64 {
    40.0
}

/// The prior's side is clamped to this range (px) before the power law is applied, so a
/// degenerate or huge quad cannot make σ₀ zero or infinite.
const PRIOR_SIDE_RANGE_PX: (f64, f64) = (4.0, 4096.0);

impl PoseOptions {
    /// The prior corner noise σ₀ (px per coordinate) for a marker of mean side `side_px`:
    /// `pixel_sigma_px` · (`pixel_sigma_ref_side_px` / side)^`pixel_sigma_side_exponent`,
    /// exactly `pixel_sigma_px` when the exponent is 0 (recordings made before the per-size
    /// model). Never negative; NaN only for a NaN option.
    pub fn prior_pixel_sigma(&self, side_px: f64) -> f64 {
        let s0 = self.pixel_sigma_px.max(0.0);
        if self.pixel_sigma_side_exponent == 0.0 {
            return s0;
        }
        let side = if side_px.is_finite() {
            side_px.clamp(PRIOR_SIDE_RANGE_PX.0, PRIOR_SIDE_RANGE_PX.1)
        } else {
            self.pixel_sigma_ref_side_px
        };
        s0 * (self.pixel_sigma_ref_side_px / side).powf(self.pixel_sigma_side_exponent)
    }
}

impl Default for PoseOptions {
    fn default() -> Self {
        Self {
            refine: true,
            max_iterations: 20,
            max_reproj_px: 2.0,
            ambiguity_threshold: 0.6,
            ambiguity_floor_px: 0.1,
            pixel_sigma_px: DEFAULT_PIXEL_SIGMA_PX,
            pixel_sigma_prior_dof: default_pixel_sigma_dof(),
            pixel_sigma_ref_side_px: default_pixel_sigma_ref_side(),
            pixel_sigma_side_exponent: DEFAULT_PIXEL_SIGMA_SIDE_EXPONENT,
            merged_branch_spread: true,
        }
    }
}

/// The pose of one marker in the camera frame.
#[derive(Clone, Debug, Serialize)]
pub struct MarkerPose {
    /// Rotation vector, marker → camera (as `cv::solvePnP`).
    pub rvec: [f64; 3],
    /// Marker centre in camera coordinates, in the unit of `length`.
    pub tvec: [f64; 3],
    /// The other IPPE solution, when it is a distinct minimum. Refined like the chosen one
    /// unless it was clear-cut worse (ambiguity < 0.3 before refinement), then IPPE's own.
    pub alt: Option<([f64; 3], [f64; 3])>,
    /// RMS reprojection error of the returned pose, pixels.
    pub reproj_px: f64,
    /// RMS reprojection error of `alt`, pixels (None with `alt`).
    pub alt_reproj_px: Option<f64>,
    /// `(e_best + floor) / (e_alt + floor)` with e = RMS pixel errors of the better and worse
    /// solutions and floor = `ambiguity_floor_px`: in (0, 1]; near 0 = clearly one solution,
    /// near 1 = both fit the corners equally well (the mirror ambiguity of a small or face-on
    /// marker). 0 when only one distinct solution exists.
    pub ambiguity: f64,
    /// True when the choice was made by consistency with the previous pose (the errors being
    /// too close to call); false when made by reprojection error.
    pub chose_previous_consistent: bool,
    /// True when the returned pose is not the one with the lower reprojection error.
    pub swapped: bool,
    /// Reprojection error above `max_reproj_px`: do not use silently.
    pub flagged: bool,
    /// Mean side length of the marker in the image, pixels (a size figure for weighting).
    pub side_px: f64,
    /// The pixel noise σ the covariances use (see `PoseOptions::pixel_sigma_px`).
    pub pixel_sigma_px: f64,
    /// First-order covariance of the returned pose, σ²·(JᵀJ)⁻¹ in the refinement's parameters
    /// (camera-frame rotation error δω then translation error δt, `R = exp([δω]×)·R̂`,
    /// `t = t̂ + δt`). NaN when the Jacobian is singular.
    #[serde(skip)]
    pub covariance: Matrix6<f64>,
    /// The same for `alt`, when that branch can matter: ambiguity above
    /// `PoseOptions::ambiguity_threshold` or [`alternative_probability`] above
    /// [`MIN_ALT_PROBABILITY`]; None otherwise (and when there is no `alt`).
    #[serde(skip)]
    pub alt_covariance: Option<Matrix6<f64>>,
}

impl MarkerPose {
    /// The chosen pose (marker → camera).
    pub fn pose(&self) -> Pose {
        Pose::from_rvec_tvec(self.rvec, self.tvec)
    }

    /// The alternative pose, if any.
    pub fn alt_pose(&self) -> Option<Pose> {
        self.alt.map(|(r, t)| Pose::from_rvec_tvec(r, t))
    }

    /// Distance from the camera to the marker centre, |t|.
    pub fn distance(&self) -> f64 {
        nalgebra::Vector3::from(self.tvec).norm()
    }
}

/// What a localiser knows about a marker before its pose is estimated: its side length and, from
/// the previous fix, the camera ← marker pose it expects (which resolves an ambiguous pose).
#[derive(Clone, Copy, Debug)]
pub struct PosePrior {
    pub length: f64,
    pub expected: Option<Pose>,
}

/// A detected marker as the localisers take it: its corners and its pose in the camera.
#[derive(Clone, Debug)]
pub struct ObservedMarker {
    pub id: u32,
    pub corners: [[f32; 2]; 4],
    /// False when the localiser had no prior for it (a marker not in the map): no pose estimated.
    pub known: bool,
    /// None: not known, or degenerate corners / no solution in front of the camera.
    pub pose: Option<MarkerPose>,
}

/// One marker's pose with the localiser's prior (none = not estimated).
pub fn observe_marker(
    id: u32,
    corners: &[[f32; 2]; 4],
    prior: Option<PosePrior>,
    camera: &Camera,
    opts: &PoseOptions,
) -> ObservedMarker {
    let pose = prior
        .and_then(|p| estimate_marker_pose(corners, p.length, camera, opts, p.expected.as_ref()));
    ObservedMarker {
        id,
        corners: *corners,
        known: prior.is_some(),
        pose,
    }
}

/// Every detected marker's pose, in detection order, into `out` (cleared first; its capacity is
/// reused, so the per-frame path does not allocate). The one place where marker poses are
/// estimated for both localisers; `prior` gives each id's side and expected pose.
pub fn estimate_poses(
    markers: &[Marker],
    camera: &Camera,
    opts: &PoseOptions,
    mut prior: impl FnMut(u32) -> Option<PosePrior>,
    out: &mut Vec<ObservedMarker>,
) {
    out.clear();
    out.extend(
        markers
            .iter()
            .map(|m| observe_marker(m.id, &m.corners, prior(m.id), camera, opts)),
    );
}

/// Two refined solutions closer than this (degrees) are the same minimum.
const SAME_SOLUTION_DEG: f64 = 0.5;

/// See [`estimate_marker_pose_f64`]: below this unrefined ambiguity the alternative is not refined.
const SKIP_ALT_RATIO: f64 = 0.3;

/// Pose of a square marker of side `length` from its four detected corners (pixels, detector
/// order: top-left, top-right, bottom-right, bottom-left as seen in the marker's canonical
/// orientation — OpenCV's order). `previous` is the same marker's pose in the previous frame,
/// used only when the two solutions are ambiguous. None for degenerate corners (collinear,
/// non-finite) or when no solution puts the marker in front of the camera.
pub fn estimate_marker_pose(
    corners: &[[f32; 2]; 4],
    length: f64,
    camera: &Camera,
    opts: &PoseOptions,
    previous: Option<&Pose>,
) -> Option<MarkerPose> {
    let c = corners.map(|p| [p[0] as f64, p[1] as f64]);
    estimate_marker_pose_f64(&c, length, camera, opts, previous)
}

/// [`estimate_marker_pose`] for f64 corners.
pub fn estimate_marker_pose_f64(
    corners: &[[f64; 2]; 4],
    length: f64,
    camera: &Camera,
    opts: &PoseOptions,
    previous: Option<&Pose>,
) -> Option<MarkerPose> {
    if corners.iter().flatten().any(|v| !v.is_finite()) || length.is_nan() || length <= 0.0 {
        return None;
    }
    let normalized = corners.map(|p| camera.undistort_point(p));
    let sols = ippe_square(&normalized, length)?;
    let obj = square_object_points(length);
    let floor = opts.ambiguity_floor_px.max(0.0);
    let refine = |p: &Pose| {
        let r = refine_pose(camera, &obj, corners, p, opts.max_iterations);
        (r.pose, r.rms_px)
    };
    let unrefined = |p: &Pose| (*p, reprojection_rms(camera, p, &obj, corners));
    let best = if opts.refine {
        refine(&sols[0].pose)
    } else {
        unrefined(&sols[0].pose)
    };
    // The second solution is refined only when it could matter: when, before refinement, it is
    // already within SKIP_ALT_RATIO of the best (refinement only lowers its error a little —
    // it sits near a local minimum already). Saves half the time for clear-cut markers.
    let mut alt = unrefined(&sols[1].pose);
    if opts.refine && alt.1.is_finite() && (best.1 + floor) / (alt.1 + floor) > SKIP_ALT_RATIO {
        alt = refine(&sols[1].pose);
    }
    // At most two candidates: a fixed-capacity vector, so the per-frame path does not allocate.
    let mut cand: heapless::Vec<(Pose, f64), 2> = [best, alt]
        .into_iter()
        .filter(|(_, e)| e.is_finite())
        .collect();
    if cand.is_empty() {
        return None;
    }
    // A stable sort of two: swap only when the second is strictly better.
    if cand.len() == 2 && cand[1].1.total_cmp(&cand[0].1).is_lt() {
        cand.swap(0, 1);
    }
    // Both branches in one minimum: the mirror IPPE solution (the unrefined one farther from
    // the kept pose) spans the fold the quadratic covariance cannot see.
    let mut merged_mirror = None;
    if cand.len() == 2 && cand[0].0.rotation_angle_to_deg(&cand[1].0) < SAME_SOLUTION_DEG {
        cand.truncate(1);
        let (a0, a1) = (
            cand[0].0.rotation_angle_to_deg(&sols[0].pose),
            cand[0].0.rotation_angle_to_deg(&sols[1].pose),
        );
        merged_mirror = Some(if a1 >= a0 { sols[1].pose } else { sols[0].pose });
    }
    let ambiguity = match cand.get(1) {
        Some(alt) if alt.1 + floor > 0.0 => (cand[0].1 + floor) / (alt.1 + floor),
        Some(_) => 1.0,
        None => 0.0,
    };
    let mut chosen = 0;
    let mut by_previous = false;
    if let (Some(prev), true) = (
        previous,
        cand.len() == 2 && ambiguity > opts.ambiguity_threshold,
    ) {
        by_previous = true;
        let d0 = prev.rotation_angle_to_deg(&cand[0].0);
        let d1 = prev.rotation_angle_to_deg(&cand[1].0);
        if d1 < d0 {
            chosen = 1;
        }
    }
    let (pose, err) = cand[chosen];
    let other = cand.get(1 - chosen).filter(|_| cand.len() == 2);
    let side_px = mean_side_px(corners);
    let cov = |p: &Pose| pose_covariance(camera, &obj, corners, side_px, p, opts);
    let (mut covariance, pixel_sigma_px) = cov(&pose);
    if let (true, Some(mirror)) = (opts.merged_branch_spread, merged_mirror) {
        covariance += merged_branch_covariance(&pose, &mirror);
    }
    // The other branch's covariance is read only where that branch can matter: by a map that may
    // switch to it (ambiguity above the threshold, `locate::WorldLocator`) or by the single-marker
    // mixture when its probability is not negligible (`locate::covariance`). Computing it for
    // every clear-cut marker cost a third of the pose time (docs/POSE.md §3).
    let alt_covariance = other
        .filter(|(_, alt_err)| {
            ambiguity > opts.ambiguity_threshold
                || alternative_probability(err, *alt_err, pixel_sigma_px) > MIN_ALT_PROBABILITY
        })
        .map(|(p, _)| cov(p).0);
    Some(MarkerPose {
        rvec: pose.rvec(),
        tvec: pose.tvec(),
        alt: other.map(|(p, _)| (p.rvec(), p.tvec())),
        reproj_px: err,
        alt_reproj_px: other.map(|(_, e)| *e),
        ambiguity,
        chose_previous_consistent: by_previous,
        swapped: chosen == 1,
        flagged: err.is_nan() || err > opts.max_reproj_px,
        side_px,
        pixel_sigma_px,
        covariance,
        alt_covariance,
    })
}

/// Mean side length (px) of a quad: `MarkerPose::side_px`, and the size the corner-noise prior
/// is a function of.
pub fn mean_side_px(corners: &[[f64; 2]; 4]) -> f64 {
    (0..4)
        .map(|i| {
            let (a, b) = (corners[i], corners[(i + 1) % 4]);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / 4.0
}

/// The share of d·dᵀ added to a merged marker's covariance, d the difference (δω, δt) from the
/// kept pose to the mirror IPPE solution: near the fold of the mirror ambiguity the cost is flat
/// (quartic) along d, so the first-order covariance, taken at the minimum, is far too small
/// there (the worst single-marker fixes of tests/fix_covariance.rs are such markers, 4–9° off
/// in tilt against a 1.3° σ). The true pose lies between the minimum and the mirror: taken as
/// uniform on that segment, its second moment about the minimum is d·dᵀ/3. Not fitted: on that
/// walk's 12 merged single-marker fixes the truth sat at a mean squared 0.15 of the way along d
/// (docs/POSE.md), so 1/3 errs on the safe side.
pub const MERGED_BRANCH_SPREAD: f64 = 1.0 / 3.0;

/// [`MERGED_BRANCH_SPREAD`]·d·dᵀ in the covariance's parameters (camera-frame δω, then δt).
fn merged_branch_covariance(kept: &Pose, mirror: &Pose) -> Matrix6<f64> {
    let w = crate::geometry::se3::rvec_from_rotation(&(mirror.rotation * kept.rotation.inverse()));
    let t = mirror.translation - kept.translation;
    let d = nalgebra::Vector6::new(w.x, w.y, w.z, t.x, t.y, t.z);
    let m = d * d.transpose() * MERGED_BRANCH_SPREAD;
    if m.iter().all(|v| v.is_finite()) {
        m
    } else {
        Matrix6::zeros()
    }
}

/// Below this posterior probability the other IPPE branch is ignored by the covariance.
pub const MIN_ALT_PROBABILITY: f64 = 1e-9;

/// Posterior probability of the other IPPE branch given the two fits' RMS reprojection errors
/// (4 corners each) and the pixel σ: `1 / (1 + exp((SSR_alt − SSR_chosen) / 2σ²))`, NaN when an
/// input is NaN. Used by the mixture covariance of an ambiguous marker (`locate::covariance`).
pub fn alternative_probability(reproj_px: f64, alt_reproj_px: f64, pixel_sigma_px: f64) -> f64 {
    let s2 = (pixel_sigma_px * pixel_sigma_px).max(1e-12);
    let (ssr_c, ssr_a) = (4.0 * reproj_px.powi(2), 4.0 * alt_reproj_px.powi(2));
    1.0 / (1.0 + ((ssr_a - ssr_c) / (2.0 * s2)).min(700.0).exp())
}

/// Correlation of the errors at the two ends of one side, along the side's normal. The
/// detector's corners are intersections of lines fitted to each side's edge points
/// (`detect::refine`): a line's offset error moves both ends the same way, its angle error moves
/// them opposite ways. For points spread evenly over the side the end variance is σ_o²·(1 + 3)
/// and the covariance σ_o²·(1 − 3), a correlation of −0.5; a marker looks 2–3 % farther only when
/// all four sides move outward together, which this makes rarer than independent corners would
/// (independent corners made the depth σ 1.7× too large: docs/POSE.md).
pub const SIDE_END_CORRELATION: f64 = -0.5;

/// The shape K (8×8, unit σ) of the corner noise covariance for a quad, C = σ²·K: each corner
/// coordinate of a square quad has variance σ², and the two ends of a side are correlated along
/// its normal by [`SIDE_END_CORRELATION`]. None for a degenerate quad.
pub fn corner_noise_shape(corners: &[[f64; 2]; 4]) -> Option<SMatrix<f64, 8, 8>> {
    // Unit normals of the sides j: corner j → corner j+1.
    let mut normals = [Vector2::zeros(); 4];
    for (j, n) in normals.iter_mut().enumerate() {
        let (a, b) = (corners[j], corners[(j + 1) % 4]);
        let d = Vector2::new(b[0] - a[0], b[1] - a[1]);
        let len = d.norm();
        if len.is_nan() || len <= 1e-9 {
            return None;
        }
        *n = Vector2::new(-d.y, d.x) / len;
    }
    // u: per side, the normal displacement at its start (2j) and end (2j+1) corner; corner k is
    // the start of side k and the end of side k−1, and d_k = M⁻¹·(u_start(k), u_end(k−1)).
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    for k in 0..4 {
        let prev = (k + 3) % 4;
        let m = Matrix2::new(normals[k].x, normals[k].y, normals[prev].x, normals[prev].y);
        let mi = m.try_inverse()?;
        for r in 0..2 {
            a[(2 * k + r, 2 * k)] = mi[(r, 0)];
            a[(2 * k + r, 2 * prev + 1)] = mi[(r, 1)];
        }
    }
    let mut u = SMatrix::<f64, 8, 8>::zeros();
    for j in 0..4 {
        u[(2 * j, 2 * j)] = 1.0;
        u[(2 * j + 1, 2 * j + 1)] = 1.0;
        u[(2 * j, 2 * j + 1)] = SIDE_END_CORRELATION;
        u[(2 * j + 1, 2 * j)] = SIDE_END_CORRELATION;
    }
    Some(a * u * a.transpose())
}

/// A whitening of the corner noise: `W` with `Wᵀ·W = K⁻¹` for K = [`corner_noise_shape`], as a
/// function applied to the 8 rows of `m` (a Jacobian or a residual), so the covariance needs
/// neither an 8×8 inversion nor 8×8 products on the per-marker path. K = A·U·Aᵀ with A⁻¹ = N, the
/// map from corner displacements to the sides' normal displacements (row 2j: n_j at side j's
/// start corner, row 2j+1: n_j at its end), so K⁻¹ = Nᵀ·U⁻¹·N; U⁻¹ per side is
/// [[1, −ρ], [−ρ, 1]] / (1 − ρ²) = Σ λ·vvᵀ over its eigenvectors v = (1, ±1)/√2 with λ = 1/(1 ± ρ),
/// so side j's two whitened rows are √(λ₊/2)·(y_s + y_e) and √(λ₋/2)·(y_s − y_e) of the rows
/// y = n_j·(the corner's two rows of `m`). None when a side is degenerate or two adjacent sides
/// are parallel (the corner is not defined by them: K is singular).
pub fn whiten_corner_rows<const C: usize>(
    corners: &[[f64; 2]; 4],
    m: &SMatrix<f64, 8, C>,
) -> Option<SMatrix<f64, 8, C>> {
    let mut normals = [Vector2::zeros(); 4];
    for (j, n) in normals.iter_mut().enumerate() {
        let (a, b) = (corners[j], corners[(j + 1) % 4]);
        let d = Vector2::new(b[0] - a[0], b[1] - a[1]);
        let len = d.norm();
        if len.is_nan() || len <= 1e-9 {
            return None;
        }
        *n = Vector2::new(-d.y, d.x) / len;
    }
    if (0..4).any(|k| normals[k].perp(&normals[(k + 3) % 4]).abs() < 1e-9) {
        return None;
    }
    let rho = SIDE_END_CORRELATION;
    let (c_sum, c_diff) = ((0.5 / (1.0 + rho)).sqrt(), (0.5 / (1.0 - rho)).sqrt());
    let mut w = SMatrix::<f64, 8, C>::zeros();
    for (j, n) in normals.iter().enumerate() {
        let end = (j + 1) % 4;
        for c in 0..C {
            let ys = n.x * m[(2 * j, c)] + n.y * m[(2 * j + 1, c)];
            let ye = n.x * m[(2 * end, c)] + n.y * m[(2 * end + 1, c)];
            w[(2 * j, c)] = c_sum * (ys + ye);
            w[(2 * j + 1, c)] = c_diff * (ys - ye);
        }
    }
    Some(w)
}

/// The pixel σ of a marker of mean side `side_px` from its whitened residuals `ssr` (rᵀ·K⁻¹·r
/// over the 8 corner coordinates, 2 degrees of freedom after the 6 pose parameters), pooled
/// with the prior [`PoseOptions::prior_pixel_sigma`] (see
/// [`PoseOptions::pixel_sigma_prior_dof`]).
pub fn pixel_sigma(opts: &PoseOptions, side_px: f64, ssr: f64) -> f64 {
    let nu0 = opts.pixel_sigma_prior_dof.max(0.0);
    let s0 = opts.prior_pixel_sigma(side_px);
    let ssr = if ssr.is_finite() { ssr.max(0.0) } else { 0.0 };
    ((nu0 * s0 * s0 + ssr) / (nu0 + 2.0)).sqrt()
}

/// (σ²·(Jᵀ·K⁻¹·J)⁻¹, σ) of a pose fitted to the corners, K the corner noise shape (NaN when
/// singular), through the whitened Jacobian: Jᵀ·K⁻¹·J = (W·J)ᵀ·(W·J).
fn pose_covariance(
    camera: &Camera,
    object: &[Vector3<f64>; 4],
    corners: &[[f64; 2]; 4],
    side_px: f64,
    pose: &Pose,
    opts: &PoseOptions,
) -> (Matrix6<f64>, f64) {
    let unknown = (Matrix6::from_element(f64::NAN), f64::NAN);
    let Some((j, r)) = pose_jacobian4(camera, object, corners, pose) else {
        return unknown;
    };
    let (Some(wj), Some(wr)) = (
        whiten_corner_rows(corners, &j),
        whiten_corner_rows(corners, &r),
    ) else {
        return unknown;
    };
    let sigma = pixel_sigma(opts, side_px, wr.norm_squared());
    match inverse_spd6(&wj.tr_mul(&wj)) {
        Some(c) => (c * (sigma * sigma), sigma),
        None => unknown,
    }
}

/// The marker's corners in its own frame (OpenCV's order), e.g. for drawing or `project_points`.
pub fn marker_object_points(length: f64) -> [[f64; 3]; 4] {
    square_object_points(length).map(|v| [v.x, v.y, v.z])
}

/// Pixel positions of the marker's origin and the ends of its x, y and z axes (each
/// `axis_length` long), for drawing as OpenCV's `drawFrameAxes` does (x red, y green, z blue).
pub fn axes_in_image(
    camera: &Camera,
    rvec: [f64; 3],
    tvec: [f64; 3],
    axis_length: f64,
) -> [[f64; 2]; 4] {
    let l = axis_length;
    let p = camera.project_points(
        rvec,
        tvec,
        &[[0.0, 0.0, 0.0], [l, 0.0, 0.0], [0.0, l, 0.0], [0.0, 0.0, l]],
    );
    [p[0], p[1], p[2], p[3]]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording made before the per-size prior and the merged-branch spread replays with one
    /// constant σ₀ of 0.09 px and no spread, bit-exact; today's default is the per-size model.
    #[test]
    fn a_recording_made_before_the_per_size_prior_replays_with_the_constant() {
        let live = PoseOptions::default();
        assert!(live.pixel_sigma_side_exponent > 0.0 && live.merged_branch_spread);
        // Smaller markers are noisier; at the reference side the prior is `pixel_sigma_px`.
        assert_eq!(
            live.prior_pixel_sigma(live.pixel_sigma_ref_side_px),
            live.pixel_sigma_px
        );
        assert!(live.prior_pixel_sigma(15.0) > 2.0 * live.prior_pixel_sigma(50.0));
        for s in [f64::NAN, f64::INFINITY, 0.0, -3.0, 1e9] {
            let p = live.prior_pixel_sigma(s);
            assert!(p.is_finite() && p > 0.0, "side {s}: {p}");
        }
        let mut old = serde_json::to_value(&live).unwrap();
        for k in [
            "pixel_sigma_px",
            "pixel_sigma_ref_side_px",
            "pixel_sigma_side_exponent",
            "merged_branch_spread",
        ] {
            old.as_object_mut().unwrap().remove(k);
        }
        let old: PoseOptions = serde_json::from_value(old).unwrap();
        assert!(!old.merged_branch_spread && old.pixel_sigma_side_exponent == 0.0);
        for s in [10.0, 40.0, 300.0] {
            assert_eq!(old.prior_pixel_sigma(s), 0.09);
        }
        // A recording of the 0.09 constant (the field present, the exponent not): the constant.
        let mut then = serde_json::to_value(&live).unwrap();
        then["pixel_sigma_px"] = 0.09.into();
        then.as_object_mut()
            .unwrap()
            .remove("pixel_sigma_side_exponent");
        let then: PoseOptions = serde_json::from_value(then).unwrap();
        assert_eq!(then.prior_pixel_sigma(17.0), 0.09);
        let back: PoseOptions =
            serde_json::from_str(&serde_json::to_string(&live).unwrap()).unwrap();
        assert_eq!(
            back.pixel_sigma_side_exponent,
            live.pixel_sigma_side_exponent
        );
        assert_eq!(back.merged_branch_spread, live.merged_branch_spread);
    }

    /// A 43 px marker seen nearly face-on at 2.2 m (frame 456 of tests/fix_covariance.rs's walk,
    /// its detected corners): both IPPE solutions refine into one minimum, and the spread widens
    /// the rotation covariance along the mirror direction (the truth was 8.7° off in tilt, the
    /// quadratic covariance alone gave 1.3°).
    #[test]
    fn merged_branches_widen_the_covariance() {
        let cam = Camera::new(640, 480, 544.0, 544.0, 319.5, 239.5, &[]).unwrap();
        let corners = [
            [80.17559, 54.38685],
            [124.50318, 54.90846],
            [128.58426, 97.24802],
            [85.58205, 97.66288],
        ];
        let on = PoseOptions::default();
        let off = PoseOptions {
            merged_branch_spread: false,
            ..PoseOptions::default()
        };
        let a = estimate_marker_pose(&corners, 0.16, &cam, &on, None).unwrap();
        let b = estimate_marker_pose(&corners, 0.16, &cam, &off, None).unwrap();
        assert!(a.alt.is_none() && b.alt.is_none(), "{:?}", a.alt);
        assert_eq!(a.rvec, b.rvec);
        let rot = |c: &Matrix6<f64>| c.fixed_view::<3, 3>(0, 0).trace().sqrt().to_degrees();
        let (wide, narrow) = (rot(&a.covariance), rot(&b.covariance));
        assert!(
            wide > 3.0 * narrow && wide > 4.0,
            "{wide:.2}° vs {narrow:.2}°"
        );
        // The spread only adds: the difference is positive semi-definite.
        let ev = (a.covariance - b.covariance).symmetric_eigenvalues();
        assert!(ev.iter().all(|&e| e > -1e-12), "{ev}");
    }

    /// For an axis-aligned square each corner coordinate has unit variance, the two ends of a
    /// side are correlated −0.5 along its normal, and nothing else is correlated.
    #[test]
    fn corner_noise_shape_of_a_square() {
        let c = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        let k = corner_noise_shape(&c).unwrap();
        for i in 0..8 {
            assert!((k[(i, i)] - 1.0).abs() < 1e-12, "{k}");
        }
        // Side 0 (corners 0 → 1) is horizontal: their y errors are correlated.
        assert!((k[(1, 3)] - SIDE_END_CORRELATION).abs() < 1e-12);
        // Side 1 (corners 1 → 2) is vertical: their x errors.
        assert!((k[(2, 4)] - SIDE_END_CORRELATION).abs() < 1e-12);
        assert!(k[(0, 2)].abs() < 1e-12 && k[(0, 4)].abs() < 1e-12 && k[(0, 1)].abs() < 1e-12);
        assert!(corner_noise_shape(&[[0.0, 0.0]; 4]).is_none());
        // The whitening is K's inverse square root, on a perspective quad too.
        for q in [c, [[3.0, 1.0], [41.0, 4.0], [37.0, 30.0], [6.0, 26.0]]] {
            let k = corner_noise_shape(&q).unwrap();
            let w = whiten_corner_rows(&q, &SMatrix::<f64, 8, 8>::identity()).unwrap();
            let e = (k * w.transpose() * w - SMatrix::<f64, 8, 8>::identity()).norm();
            assert!(e < 1e-9, "{e}");
        }
    }
}
