//! A top view of a built map as one self-contained SVG (`map build --svg FILE`): what a user
//! looks at first to see whether the map is right — markers where they belong, the walk that
//! saw them, and which markers are poorly determined.
//!
//! "Top" needs an up direction, and the map's world is often a wall marker's frame (up = its
//! y): [`up_direction`] takes it from the camera poses — the image's x axis of a camera that is
//! not rolled is horizontal, so up is the direction most perpendicular to all of them. The view's
//! right and forward axes (world coordinates) are written on the root as `data-right` and
//! `data-forward`; a point p is drawn at (100·p·right, −100·p·forward), 1 m = [`PX_PER_M`].
//! Each marker is a group `<g class="marker" data-id=…>` holding its face as a segment along its
//! x axis (the marker's width, seen from above), a tick from its centre the way it faces (the
//! normal's horizontal part; for a floor marker, its y axis), its id, and its 1-σ position
//! ellipse in the ground plane, magnified by the factor written in the legend and in
//! `data-sigma-scale` (σ are millimetres, the room metres). The camera path is one polyline.

use super::{BuiltMap, Lengths};
use crate::geometry::se3::Pose;
use nalgebra::{Matrix2, Matrix3, Vector3};
use std::fmt::Write;

/// SVG user units per metre.
pub const PX_PER_M: f64 = 100.0;

/// The largest σ ellipse is drawn this long (m) on the page.
const LARGEST_ELLIPSE_M: f64 = 0.15;

/// Margin around the content, metres.
const MARGIN_M: f64 = 0.5;

fn px(v: f64) -> f64 {
    (v * PX_PER_M * 100.0).round() / 100.0
}

/// Semi-axes (m) and the angle (degrees, counter-clockwise from world x) of the 1-σ ellipse
/// of a 2×2 position covariance.
pub fn ellipse_of(cov: &Matrix2<f64>) -> (f64, f64, f64) {
    let (a, b, c) = (cov[(0, 0)], cov[(0, 1)], cov[(1, 1)]);
    let mean = (a + c) / 2.0;
    let d = (((a - c) / 2.0).powi(2) + b * b).sqrt();
    let (l1, l2) = ((mean + d).max(0.0), (mean - d).max(0.0));
    let angle = 0.5 * (2.0 * b).atan2(a - c);
    (l1.sqrt(), l2.sqrt(), angle.to_degrees())
}

/// World up from world ← camera poses: the direction most perpendicular to every camera's x
/// axis (smallest eigenvector of Σ xxᵀ), signed like the cameras' mean image-up (−y). When the
/// x axes do not span a plane (fewer than 2 cameras, all facing one way), the mean image-up;
/// with no camera, world z.
pub fn up_direction(cameras: &[Pose]) -> Vector3<f64> {
    let mut m = Matrix3::zeros();
    let mut image_up = Vector3::zeros();
    for c in cameras {
        let x = c.rotation * Vector3::x();
        m += x * x.transpose();
        image_up -= c.rotation * Vector3::y();
    }
    if cameras.is_empty() || image_up.norm() < 1e-9 {
        return Vector3::z();
    }
    let image_up = image_up.normalize();
    let eig = m.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|a, b| eig.eigenvalues[*a].total_cmp(&eig.eigenvalues[*b]));
    // The middle eigenvalue is the spread of the x axes within the horizontal plane.
    if eig.eigenvalues[order[1]] < 0.02 * cameras.len() as f64 {
        return image_up;
    }
    let v: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    if v.dot(&image_up) < 0.0 {
        -v
    } else {
        v
    }
}

/// The view's (right, forward) axes in world coordinates for an `up` direction: right is the
/// first of world x, y, z that is more than 45° from up (x for a floor or a wall marker's
/// frame: the origin marker's x then points right), made perpendicular; forward = up × right.
pub fn view_axes(up: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = [Vector3::x(), Vector3::y()]
        .into_iter()
        .find(|a| a.dot(up).abs() < std::f64::consts::FRAC_1_SQRT_2)
        .unwrap_or_else(Vector3::z);
    let right = (a - up * a.dot(up)).normalize();
    (right, up.cross(&right))
}

/// One marker of the top view, in view coordinates (metres; x right, y forward).
#[derive(Clone, Debug)]
pub struct TopMarker {
    pub id: u32,
    /// Its centre in the world.
    pub world: Vector3<f64>,
    pub centre: (f64, f64),
    /// Half its x axis (the face seen from above).
    pub half_axis: (f64, f64),
    /// A 12 cm tick the way it faces.
    pub facing: (f64, f64),
    /// 1-σ position ellipse: semi-axes (m) and angle (degrees, counter-clockwise from right).
    pub ellipse: (f64, f64, f64),
}

/// What the top view draws, computed once for both renderers ([`top_view`] SVG,
/// `mapping::top_png` PNG): view axes, the content's bounds with the margin, the camera path,
/// the markers and the σ ellipses' magnification.
#[derive(Clone, Debug)]
pub struct TopView {
    pub right: Vector3<f64>,
    pub forward: Vector3<f64>,
    /// (x0, y0, x1, y1) in view metres, margin included.
    pub bounds: (f64, f64, f64, f64),
    pub path: Vec<(f64, f64)>,
    pub markers: Vec<TopMarker>,
    /// σ ellipses are drawn this many times their size.
    pub sigma_scale: f64,
}

impl TopView {
    pub fn of(map: &BuiltMap, lengths: &Lengths) -> Self {
        let cams: Vec<Pose> = map.cameras.iter().flatten().copied().collect();
        let up = up_direction(&cams);
        let (right, fwd) = view_axes(&up);
        let view = |p: &Vector3<f64>| (p.dot(&right), p.dot(&fwd));
        let path: Vec<(f64, f64)> = cams.iter().map(|c| view(&c.translation)).collect();
        let mut pts = path.clone();
        pts.extend(
            map.markers
                .iter()
                .map(|m| view(&m.world_from_marker.translation)),
        );
        let (mut x0, mut y0, mut x1, mut y1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (x, y) in &pts {
            (x0, y0, x1, y1) = (x0.min(*x), y0.min(*y), x1.max(*x), y1.max(*y));
        }
        // The position covariance in the view plane: J·C·Jᵀ with J = [right forward]ᵀ.
        let xy_cov = |m: &super::BuiltMarker| {
            let ct: Matrix3<f64> = m.covariance.fixed_view::<3, 3>(3, 3).into_owned();
            let j = nalgebra::Matrix2x3::from_rows(&[right.transpose(), fwd.transpose()]);
            j * ct * j.transpose()
        };
        let markers: Vec<TopMarker> = map
            .markers
            .iter()
            .map(|m| {
                let p = &m.world_from_marker;
                let half = lengths.of(m.id) / 2.0;
                let n = p.rotation * Vector3::z();
                let facing = if n.cross(&up).norm() > 0.3 {
                    view(&n)
                } else {
                    view(&(p.rotation * Vector3::y()))
                };
                let fl = facing.0.hypot(facing.1).max(1e-12);
                TopMarker {
                    id: m.id,
                    world: p.translation,
                    centre: view(&p.translation),
                    half_axis: view(&(p.rotation * Vector3::x() * half)),
                    facing: (0.12 * facing.0 / fl, 0.12 * facing.1 / fl),
                    ellipse: ellipse_of(&xy_cov(m)),
                }
            })
            .collect();
        let largest = markers.iter().map(|m| m.ellipse.0).fold(0.0, f64::max);
        let sigma_scale = if largest > 0.0 {
            (LARGEST_ELLIPSE_M / largest).round().max(1.0)
        } else {
            1.0
        };
        Self {
            right,
            forward: fwd,
            bounds: (x0 - MARGIN_M, y0 - MARGIN_M, x1 + MARGIN_M, y1 + MARGIN_M),
            path,
            markers,
            sigma_scale,
        }
    }
}

/// The SVG text of `map`'s top view.
pub fn top_view(map: &BuiltMap, lengths: &Lengths) -> String {
    svg_of(&TopView::of(map, lengths))
}

/// The SVG of a top view already laid out (`map build` lays it out once for `--svg` and
/// `--png`).
pub fn svg_of(tv: &TopView) -> String {
    let (right, fwd, scale) = (tv.right, tv.forward, tv.sigma_scale);
    let (x0, y0, x1, y1) = tv.bounds;
    let mut s = String::new();
    let (w, h) = (px(x1 - x0), px(y1 - y0));
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="{} {} {w} {h}" width="{w}" height="{h}" data-px-per-m="{PX_PER_M}" data-sigma-scale="{scale}" data-right="{:.9},{:.9},{:.9}" data-forward="{:.9},{:.9},{:.9}">"#,
        px(x0),
        px(-y1),
        right.x,
        right.y,
        right.z,
        fwd.x,
        fwd.y,
        fwd.z,
    );
    let _ = writeln!(
        s,
        r##"<rect x="{}" y="{}" width="{w}" height="{h}" fill="#fff"/>"##,
        px(x0),
        px(-y1)
    );
    // Metre grid.
    let _ = writeln!(s, r##"<g class="grid" stroke="#e4e4e4" stroke-width="1">"##);
    for i in (x0.ceil() as i64)..=(x1.floor() as i64) {
        let x = px(i as f64);
        let _ = writeln!(
            s,
            r#"<line x1="{x}" y1="{}" x2="{x}" y2="{}"/>"#,
            px(-y1),
            px(-y0)
        );
    }
    for i in (y0.ceil() as i64)..=(y1.floor() as i64) {
        let y = px(-(i as f64));
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{y}" x2="{}" y2="{y}"/>"#,
            px(x0),
            px(x1)
        );
    }
    let _ = writeln!(s, "</g>");
    let points: Vec<String> = tv
        .path
        .iter()
        .map(|p| format!("{},{}", px(p.0), px(-p.1)))
        .collect();
    let _ = writeln!(
        s,
        r##"<polyline class="camera-path" fill="none" stroke="#3a7bd5" stroke-width="1.5" points="{}"/>"##,
        points.join(" ")
    );
    for m in &tv.markers {
        let (c, ax, f, t) = (m.centre, m.half_axis, m.facing, m.world);
        let (a, b, angle) = m.ellipse;
        let _ = writeln!(
            s,
            r#"<g class="marker" data-id="{}" data-x="{}" data-y="{}" data-z="{}">"#,
            m.id, t.x, t.y, t.z
        );
        let _ = writeln!(
            s,
            r##"<ellipse class="sigma" cx="{}" cy="{}" rx="{}" ry="{}" transform="rotate({} {} {})" fill="#f5a62355" stroke="#f5a623" data-sigma-major-m="{a}" data-sigma-minor-m="{b}"/>"##,
            px(c.0),
            px(-c.1),
            px(a * scale).max(0.5),
            px(b * scale).max(0.5),
            -(angle * 100.0).round() / 100.0,
            px(c.0),
            px(-c.1)
        );
        let _ = writeln!(
            s,
            r##"<line class="face" x1="{}" y1="{}" x2="{}" y2="{}" stroke="#000" stroke-width="4"/>"##,
            px(c.0 - ax.0),
            px(-(c.1 - ax.1)),
            px(c.0 + ax.0),
            px(-(c.1 + ax.1))
        );
        let _ = writeln!(
            s,
            r##"<line class="facing" x1="{}" y1="{}" x2="{}" y2="{}" stroke="#d0021b" stroke-width="2"/>"##,
            px(c.0),
            px(-c.1),
            px(c.0 + f.0),
            px(-(c.1 + f.1))
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" font-family="sans-serif" font-size="12">{}</text>"#,
            px(c.0) + 6.0,
            px(-c.1) - 6.0,
            m.id
        );
        let _ = writeln!(s, "</g>");
    }
    let _ = writeln!(
        s,
        r#"<text class="legend" x="{}" y="{}" font-family="sans-serif" font-size="12">{} markers, {} camera poses; grid 1 m; σ ellipses (1σ) ×{scale}</text>"#,
        px(x0) + 8.0,
        px(-y0) - 8.0,
        tv.markers.len(),
        tv.path.len()
    );
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up_is_perpendicular_to_the_cameras_x_axes() {
        // Cameras looking around a z-up room, tilted 20° down, in a world turned so that up is
        // the world's y (a wall marker's frame).
        let wall = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), -90f64.to_radians());
        let cams: Vec<Pose> = (0..12)
            .map(|i| {
                let h = i as f64 * 0.5;
                let p = 20f64.to_radians();
                let fwd = Vector3::new(h.cos() * p.cos(), h.sin() * p.cos(), -p.sin());
                let right = fwd.cross(&Vector3::z()).normalize();
                let r = Matrix3::from_columns(&[right, fwd.cross(&right), fwd]);
                Pose::new(
                    wall * nalgebra::Rotation3::from_matrix_unchecked(r),
                    Vector3::zeros(),
                )
            })
            .collect();
        let up = up_direction(&cams);
        assert!((up - wall * Vector3::z()).norm() < 1e-9, "{up}");
        assert!((up - Vector3::y()).norm() < 1e-9, "{up}");
        let (r, f) = view_axes(&up);
        assert!(r.dot(&up).abs() < 1e-12 && f.dot(&up).abs() < 1e-12);
        assert!((r.cross(&f) - up).norm() < 1e-12);
        // Up = y: world x points right, −z forward; up = z: the usual x right, y forward.
        assert!((r - Vector3::x()).norm() < 1e-9 && (f + Vector3::z()).norm() < 1e-9);
        let (r, f) = view_axes(&Vector3::z());
        assert_eq!((r, f), (Vector3::x(), Vector3::y()));
    }

    #[test]
    fn ellipse_axes_and_angle() {
        // σx = 2, σy = 1, not rotated.
        let (a, b, ang) = ellipse_of(&Matrix2::new(4.0, 0.0, 0.0, 1.0));
        assert!((a - 2.0).abs() < 1e-12 && (b - 1.0).abs() < 1e-12 && ang.abs() < 1e-12);
        // The same turned by 30°: Σ = R diag(4, 1) Rᵀ.
        let r = nalgebra::Rotation2::new(30f64.to_radians()).into_inner();
        let cov = r * Matrix2::new(4.0, 0.0, 0.0, 1.0) * r.transpose();
        let (a, b, ang) = ellipse_of(&cov);
        assert!((a - 2.0).abs() < 1e-9 && (b - 1.0).abs() < 1e-9, "{a} {b}");
        assert!((ang - 30.0).abs() < 1e-9, "{ang}");
    }
}
