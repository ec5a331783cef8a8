//! IPPE — Infinitesimal Plane-based Pose Estimation (Collins & Bartoli, IJCV 2014) for a square,
//! as OpenCV's `SOLVEPNP_IPPE_SQUARE`: the homography from the square to the undistorted
//! normalized corners, its Jacobian at the square's centre, and from that the two rotations
//! that a plane seen under (near-)affine projection cannot tell apart. Both are returned; which
//! is right is decided by reprojection error by the caller ([`crate::pose`]).

use super::se3::Pose;
use nalgebra::{Matrix2, Matrix3, Rotation3, Vector3};

/// One IPPE solution with its reprojection error in normalized image coordinates
/// (sum of squared distances over the four corners).
#[derive(Clone, Copy, Debug)]
pub struct IppeSolution {
    pub pose: Pose,
    pub sq_error: f64,
}

/// The four corners of a square of side `length` in OpenCV's marker frame (origin at the centre,
/// x right, y up, z out of the marker), in the detector's order: top-left, top-right,
/// bottom-right, bottom-left.
pub fn square_object_points(length: f64) -> [Vector3<f64>; 4] {
    let h = length / 2.0;
    [
        Vector3::new(-h, h, 0.0),
        Vector3::new(h, h, 0.0),
        Vector3::new(h, -h, 0.0),
        Vector3::new(-h, -h, 0.0),
    ]
}

/// Homography H (H₂₂ = 1) with `H·(x, y, 1) ∝ (u, v, 1)` from the unit square's corners
/// (−1, 1), (1, 1), (1, −1), (−1, −1) to `img`. Exact 4-point DLT; None when degenerate.
fn unit_square_homography(img: &[[f64; 2]; 4]) -> Option<Matrix3<f64>> {
    const SQ: [[f64; 2]; 4] = [[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]];
    crate::geometry::homography::homography_4pt(&SQ, img)
}

/// Both IPPE poses of a square of side `length` whose corners (marker order) are at the given
/// undistorted normalized image points; sorted by normalized reprojection error, best first.
/// None when the corners are degenerate (collinear, non-finite, not in front of the camera).
pub fn ippe_square(normalized: &[[f64; 2]; 4], length: f64) -> Option<[IppeSolution; 2]> {
    if length.is_nan() || length <= 0.0 || normalized.iter().flatten().any(|v| !v.is_finite()) {
        return None;
    }
    let hu = unit_square_homography(normalized)?;
    // Model coordinates are the unit square scaled by L/2: H = Hu·diag(2/L, 2/L, 1).
    let s = 2.0 / length;
    let h = Matrix3::new(
        hu[(0, 0)] * s,
        hu[(0, 1)] * s,
        hu[(0, 2)],
        hu[(1, 0)] * s,
        hu[(1, 1)] * s,
        hu[(1, 2)],
        hu[(2, 0)] * s,
        hu[(2, 1)] * s,
        1.0,
    );
    // Image of the centre and the Jacobian of the homography there.
    let (p, q) = (h[(0, 2)], h[(1, 2)]);
    let j = Matrix2::new(
        h[(0, 0)] - h[(2, 0)] * p,
        h[(0, 1)] - h[(2, 1)] * p,
        h[(1, 0)] - h[(2, 0)] * q,
        h[(1, 1)] - h[(2, 1)] * q,
    );
    let [r1, r2] = ippe_rotations(&j, p, q)?;
    let obj = square_object_points(length);
    let mut sols = [r1, r2].map(|r| {
        let t = plane_translation(&r, &obj, normalized);
        let pose = Pose::new(r, t);
        IppeSolution {
            pose,
            sq_error: normalized_error(&pose, &obj, normalized),
        }
    });
    if sols.iter().all(|s| !s.sq_error.is_finite()) {
        return None;
    }
    if sols[1].sq_error < sols[0].sq_error {
        sols.swap(0, 1);
    }
    Some(sols)
}

/// The two rotations of IPPE (paper §3, eqs. 21–27): `Rv` turns the optical axis onto the ray
/// through the centre's image (p, q, 1); in that rotated frame the plane's 2×2 Jacobian `A`
/// divided by its largest singular value is the top-left block of the rotation, and the
/// remaining third-row entries are fixed up to one shared sign — the two solutions.
fn ippe_rotations(j: &Matrix2<f64>, p: f64, q: f64) -> Option<[Rotation3<f64>; 2]> {
    let v = Vector3::new(p, q, 1.0).normalize();
    let rv = Rotation3::rotation_between(&Vector3::z(), &v).unwrap_or_else(Rotation3::identity);
    let m = rv.matrix();
    let b = Matrix2::new(
        m[(0, 0)] - p * m[(2, 0)],
        m[(0, 1)] - p * m[(2, 1)],
        m[(1, 0)] - q * m[(2, 0)],
        m[(1, 1)] - q * m[(2, 1)],
    );
    let a = b.try_inverse()? * j;
    // Largest singular value of the 2×2 A, closed form.
    let ata00 = a[(0, 0)].powi(2) + a[(1, 0)].powi(2);
    let ata01 = a[(0, 0)] * a[(0, 1)] + a[(1, 0)] * a[(1, 1)];
    let ata11 = a[(0, 1)].powi(2) + a[(1, 1)].powi(2);
    let gamma2 = 0.5 * (ata00 + ata11 + ((ata00 - ata11).powi(2) + 4.0 * ata01 * ata01).sqrt());
    let gamma = gamma2.sqrt();
    if !gamma.is_finite() || gamma <= f32::EPSILON as f64 {
        return None;
    }
    let rt = a / gamma;
    let b0 = (1.0 - rt[(0, 0)].powi(2) - rt[(1, 0)].powi(2))
        .max(0.0)
        .sqrt();
    let mut b1 = (1.0 - rt[(0, 1)].powi(2) - rt[(1, 1)].powi(2))
        .max(0.0)
        .sqrt();
    if -(rt[(0, 0)] * rt[(0, 1)] + rt[(1, 0)] * rt[(1, 1)]) < 0.0 {
        b1 = -b1;
    }
    let make = |sign: f64| {
        let c1 = Vector3::new(rt[(0, 0)], rt[(1, 0)], sign * b0);
        let c2 = Vector3::new(rt[(0, 1)], rt[(1, 1)], sign * b1);
        // Columns are orthonormal up to rounding; Gram–Schmidt makes the result a rotation.
        let c1 = c1.normalize();
        let c2 = (c2 - c1 * c1.dot(&c2)).normalize();
        let c3 = c1.cross(&c2);
        rv * Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[c1, c2, c3]))
    };
    Some([make(1.0), make(-1.0)])
}

/// Least-squares translation for a known rotation from the linear projection equations
/// `(r₁·X + tx) − u (r₃·X + tz) = 0`, `(r₂·X + ty) − v (r₃·X + tz) = 0`.
fn plane_translation(
    r: &Rotation3<f64>,
    obj: &[Vector3<f64>; 4],
    img: &[[f64; 2]; 4],
) -> Vector3<f64> {
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for (x, uv) in obj.iter().zip(img) {
        let rx = r * x;
        for (k, w) in [(0usize, uv[0]), (1usize, uv[1])] {
            let mut row = Vector3::zeros();
            row[k] = 1.0;
            row[2] = -w;
            let rhs = w * rx.z - rx[k];
            ata += row * row.transpose();
            atb += row * rhs;
        }
    }
    ata.try_inverse()
        .map(|m| m * atb)
        .unwrap_or_else(Vector3::zeros)
}

fn normalized_error(pose: &Pose, obj: &[Vector3<f64>; 4], img: &[[f64; 2]; 4]) -> f64 {
    let mut s = 0.0;
    for (x, uv) in obj.iter().zip(img) {
        let p = pose.transform_point(x);
        if p.z <= 0.0 {
            return f64::INFINITY;
        }
        s += (p.x / p.z - uv[0]).powi(2) + (p.y / p.z - uv[1]).powi(2);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_corners_give_exact_pose_and_a_distinct_twin() {
        let truth = Pose::from_rvec_tvec([0.4, -0.3, 0.2], [0.05, -0.02, 0.6]);
        let obj = square_object_points(0.1);
        let img = obj.map(|x| {
            let p = truth.transform_point(&x);
            [p.x / p.z, p.y / p.z]
        });
        let [best, alt] = ippe_square(&img, 0.1).unwrap();
        assert!(best.sq_error < 1e-24);
        assert!(truth.rotation_angle_to_deg(&best.pose) < 1e-8);
        assert!((truth.translation - best.pose.translation).norm() < 1e-10);
        assert!(alt.sq_error > best.sq_error && truth.rotation_angle_to_deg(&alt.pose) > 1.0);
        assert!(ippe_square(&[[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0]], 0.1).is_none());
    }
}
