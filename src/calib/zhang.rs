//! Closed-form start for calibration (Zhang 2000): one plane-to-image homography per view
//! (normalised DLT), intrinsics from the constraints each homography puts on the image of the
//! absolute conic, then each view's pose from K⁻¹H. Distortion starts at zero; `refine` does
//! the rest. The start used is OpenCV's `initIntrinsicParams2D` (principal point at the image
//! centre, focal lengths solved), with Zhang's full solution as the fallback (see below why).

use super::View;
use crate::geometry::Pose;
use nalgebra::{DMatrix, Matrix3, Rotation3, SMatrix, SVector, SymmetricEigen, Vector3};

pub use crate::geometry::homography::homography_4pt;

/// Similarity that moves points to zero mean and mean distance √2 (Hartley normalisation).
fn normaliser(p: &[[f64; 2]]) -> Matrix3<f64> {
    let n = p.len().max(1) as f64;
    let mx = p.iter().map(|q| q[0]).sum::<f64>() / n;
    let my = p.iter().map(|q| q[1]).sum::<f64>() / n;
    let d = p
        .iter()
        .map(|q| ((q[0] - mx).powi(2) + (q[1] - my).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    let s = if d > 1e-12 { 2f64.sqrt() / d } else { 1.0 };
    Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
}

/// Least-squares homography object → image from ≥ 4 pairs (normalised DLT).
pub fn homography_dlt(obj: &[[f64; 2]], img: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    if obj.len() < 4 || obj.len() != img.len() {
        return None;
    }
    let (tn, un) = (normaliser(obj), normaliser(img));
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (o, i) in obj.iter().zip(img) {
        let p = tn * Vector3::new(o[0], o[1], 1.0);
        let q = un * Vector3::new(i[0], i[1], 1.0);
        let (x, y, u, v) = (p.x, p.y, q.x, q.y);
        let r1 = SVector::<f64, 9>::from([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u]);
        let r2 = SVector::<f64, 9>::from([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v]);
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let e = SymmetricEigen::new(ata);
    let k = e.eigenvalues.imin();
    let h = e.eigenvectors.column(k);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = un.try_inverse()? * hn * tn;
    let s = h[(2, 2)];
    if s.abs() < 1e-300 || h.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(h / s)
}

/// Zhang's v_ij row: h_iᵀ B h_j = v_ijᵀ b with b = (B11, B12, B22, B13, B23, B33).
fn vij(h: &Matrix3<f64>, i: usize, j: usize) -> [f64; 6] {
    let (a, b) = (h.column(i), h.column(j));
    [
        a[0] * b[0],
        a[0] * b[1] + a[1] * b[0],
        a[1] * b[1],
        a[2] * b[0] + a[0] * b[2],
        a[2] * b[1] + a[1] * b[2],
        a[2] * b[2],
    ]
}

/// Starting intrinsics (fx, fy, cx, cy) from homographies, zero skew: OpenCV's centred-principal-
/// point solution first, Zhang's full solution when that fails. Why not Zhang first: with few or
/// similar views the principal point is barely observable, and the centred start is a mild prior
/// that keeps results comparable with OpenCV's. On well-spread views both reach the same optimum.
pub fn intrinsics_from_homographies(
    hs: &[Matrix3<f64>],
    width: u32,
    height: u32,
) -> Option<[f64; 4]> {
    let (w, h) = (width as f64, height as f64);
    focal_with_centred_principal_point(hs, w, h).or_else(|| zhang_intrinsics(hs, w, h))
}

/// Zhang's closed form for (fx, fy, cx, cy), zero skew; needs ≥ 3 views. `None` when the
/// conic is not positive definite or the result is implausible.
pub fn zhang_intrinsics(hs: &[Matrix3<f64>], w: f64, h: f64) -> Option<[f64; 4]> {
    if hs.len() >= 3 {
        // Zero skew is imposed as an extra equation B12 = 0 (Zhang, §3.1 with γ = 0).
        let mut v = DMatrix::<f64>::zeros(2 * hs.len() + 1, 6);
        for (k, hm) in hs.iter().enumerate() {
            // Scale each H so the rows are comparable across views.
            let hm = hm / hm.column(0).norm().max(1e-300);
            let v12 = vij(&hm, 0, 1);
            let v11 = vij(&hm, 0, 0);
            let v22 = vij(&hm, 1, 1);
            for c in 0..6 {
                v[(2 * k, c)] = v12[c];
                v[(2 * k + 1, c)] = v11[c] - v22[c];
            }
        }
        v[(2 * hs.len(), 1)] = 1.0;
        let vtv = v.transpose() * &v;
        let e = SymmetricEigen::new(vtv);
        let b = e.eigenvectors.column(e.eigenvalues.imin()).into_owned();
        let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
        let den = b11 * b22 - b12 * b12;
        if den.abs() > 1e-300 && b11.abs() > 1e-300 {
            let v0 = (b12 * b13 - b11 * b23) / den;
            let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
            let alpha2 = lambda / b11;
            let beta2 = lambda * b11 / den;
            if alpha2 > 0.0 && beta2 > 0.0 {
                let (fx, fy) = (alpha2.sqrt(), beta2.sqrt());
                let u0 = -b13 * fx * fx / lambda;
                let ok = u0 > 0.0 && u0 < w && v0 > 0.0 && v0 < h && fx / fy < 3.0 && fy / fx < 3.0;
                if ok {
                    return Some([fx, fy, u0, v0]);
                }
            }
        }
    }
    None
}

/// OpenCV's `initIntrinsicParams2D`: principal point at the centre, focal lengths from the
/// orthogonality of the (h1, h2) and (h1+h2, h1−h2) vanishing directions of each view.
fn focal_with_centred_principal_point(hs: &[Matrix3<f64>], w: f64, h: f64) -> Option<[f64; 4]> {
    let (cx, cy) = ((w - 1.0) * 0.5, (h - 1.0) * 0.5);
    let mut ata = nalgebra::Matrix2::<f64>::zeros();
    let mut atb = nalgebra::Vector2::<f64>::zeros();
    for hm in hs {
        let mut m = *hm;
        for j in 0..3 {
            m[(0, j)] -= m[(2, j)] * cx;
            m[(1, j)] -= m[(2, j)] * cy;
        }
        let mut c0 = m.column(0).into_owned();
        let mut c1 = m.column(1).into_owned();
        c0 /= c0.norm().max(1e-300);
        c1 /= c1.norm().max(1e-300);
        let d1 = (c0 + c1) * 0.5;
        let d2 = (c0 - c1) * 0.5;
        let d1 = d1 / d1.norm().max(1e-300);
        let d2 = d2 / d2.norm().max(1e-300);
        for (a, b) in [(c0, c1), (d1, d2)] {
            let row = nalgebra::Vector2::new(a[0] * b[0], a[1] * b[1]);
            ata += row * row.transpose();
            atb += row * (-a[2] * b[2]);
        }
    }
    let f = ata.try_inverse()? * atb;
    let fx = (1.0 / f[0]).abs().sqrt();
    let fy = (1.0 / f[1]).abs().sqrt();
    if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
        return None;
    }
    Some([fx, fy, cx, cy])
}

/// The view's pose from its homography and K (r1, r2 from K⁻¹h, r3 = r1 × r2, projected onto
/// the nearest rotation). Board in front of the camera (t_z > 0).
pub fn pose_from_homography(hm: &Matrix3<f64>, k: [f64; 4]) -> Pose {
    let [fx, fy, cx, cy] = k;
    let kinv = Matrix3::new(
        1.0 / fx,
        0.0,
        -cx / fx,
        0.0,
        1.0 / fy,
        -cy / fy,
        0.0,
        0.0,
        1.0,
    );
    let m = kinv * hm;
    let (c0, c1, c2) = (m.column(0), m.column(1), m.column(2));
    let mut lambda = 2.0 / (c0.norm() + c1.norm()).max(1e-300);
    if c2[2] * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1 = c0 * lambda;
    let r2 = c1 * lambda;
    let r3 = r1.cross(&r2);
    let r = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = r.svd(true, true);
    let (u, vt) = (svd.u.unwrap_or_default(), svd.v_t.unwrap_or_default());
    let mut rot = u * vt;
    if rot.determinant() < 0.0 {
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        rot = u2 * vt;
    }
    Pose::new(Rotation3::from_matrix_unchecked(rot), c2 * lambda)
}

/// Homographies of all views (`None` for views with fewer than 4 points or degenerate ones).
pub fn view_homographies(views: &[View]) -> Vec<Option<Matrix3<f64>>> {
    views
        .iter()
        .map(|v| homography_dlt(&v.object, &v.image))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn project(k: [f64; 4], pose: &Pose, p: [f64; 2]) -> [f64; 2] {
        let c = pose.transform_point(&Vector3::new(p[0], p[1], 0.0));
        [k[0] * c.x / c.z + k[2], k[1] * c.y / c.z + k[3]]
    }

    #[test]
    fn exact_views_give_exact_intrinsics_and_poses() {
        let k = [812.0, 805.0, 331.0, 247.0];
        let poses = [
            Pose::from_rvec_tvec([0.3, -0.2, 0.1], [-0.1, -0.05, 0.6]),
            Pose::from_rvec_tvec([-0.25, 0.35, -0.2], [-0.05, -0.1, 0.7]),
            Pose::from_rvec_tvec([0.1, 0.4, 0.3], [-0.12, 0.0, 0.55]),
            Pose::from_rvec_tvec([-0.4, -0.1, 0.0], [0.0, -0.1, 0.8]),
        ];
        let grid: Vec<[f64; 2]> = (0..6)
            .flat_map(|y| (0..8).map(move |x| [x as f64 * 0.03, y as f64 * 0.03]))
            .collect();
        let hs: Vec<Matrix3<f64>> = poses
            .iter()
            .map(|p| {
                let img: Vec<[f64; 2]> = grid.iter().map(|&g| project(k, p, g)).collect();
                homography_dlt(&grid, &img).unwrap()
            })
            .collect();
        let est = zhang_intrinsics(&hs, 640.0, 480.0).unwrap();
        for i in 0..4 {
            assert!((est[i] - k[i]).abs() < 1e-6 * k[i], "{est:?} vs {k:?}");
        }
        for (h, p) in hs.iter().zip(&poses) {
            let e = pose_from_homography(h, est);
            assert!((e.translation - p.translation).norm() < 1e-8);
            assert!(e.rotation_angle_to_deg(p) < 1e-6);
        }
        // The centred-principal-point fallback still gets the focal lengths roughly right.
        let f = focal_with_centred_principal_point(&hs, 640.0, 480.0).unwrap();
        assert!((f[0] - k[0]).abs() < 0.05 * k[0], "{f:?}");
    }

    #[test]
    fn four_point_homography_is_exact() {
        let src = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let dst = [[10.0, 12.0], [50.0, 14.0], [48.0, 60.0], [8.0, 55.0]];
        let h = homography_4pt(&src, &dst).unwrap();
        for (s, d) in src.iter().zip(&dst) {
            let p = h * Vector3::new(s[0], s[1], 1.0);
            assert!((p.x / p.z - d[0]).abs() < 1e-9 && (p.y / p.z - d[1]).abs() < 1e-9);
        }
        assert!(homography_4pt(&[[0.0, 0.0]; 4], &dst).is_none());
    }
}
