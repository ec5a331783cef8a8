//! Ground truth of random scenes checked by an independent computation: our own Rodrigues
//! formula and OpenCV's projection formula written out here, not the renderer's code.

use markerloc::dictionary::Dictionary;
use markerloc::synth::{random_scene, render, GroundTruth, RandomSceneOptions, SynthCamera};

type V3 = [f64; 3];

/// Rodrigues: R = cos θ I + (1 − cos θ) k kᵀ + sin θ [k]×.
fn rodrigues(r: V3) -> [[f64; 3]; 3] {
    let th = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if th < 1e-15 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let k = [r[0] / th, r[1] / th, r[2] / th];
    let (s, c) = th.sin_cos();
    let kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]];
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (1.0 - c) * k[i] * k[j] + s * kx[i][j] + if i == j { c } else { 0.0 };
        }
    }
    m
}

fn to_camera(r: &[[f64; 3]; 3], t: V3, p: V3) -> V3 {
    let mut out = t;
    for (i, o) in out.iter_mut().enumerate() {
        *o += r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2];
    }
    out
}

/// cv2.projectPoints for one camera-frame point.
fn project(c: &SynthCamera, p: V3) -> [f64; 2] {
    let (x, y) = (p[0] / p[2], p[1] / p[2]);
    let [k1, k2, p1, p2, k3] = c.dist;
    let r2 = x * x + y * y;
    let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    [c.fx * xd + c.cx, c.fy * yd + c.cy]
}

fn opts(dict: &str, distorted: bool) -> RandomSceneOptions {
    let mut o = RandomSceneOptions::new(640, 480, Dictionary::predefined(dict).unwrap());
    if distorted {
        let mut c = SynthCamera::centred(640, 480, 520.0);
        c.dist = [-0.26, 0.08, 0.0008, -0.0005, -0.01];
        o.camera = Some(c);
    }
    o.clutter = 0.3;
    o
}

/// The sheet outline (quiet zone included) in pixels, from the truth alone.
fn outer_quad(
    t: &GroundTruth,
    m: &markerloc::synth::MarkerTruth,
    n: usize,
    quiet: f64,
) -> Vec<[f64; 2]> {
    let r = rodrigues(m.rvec);
    let h = m.length_m / 2.0 + quiet * m.length_m / (n as f64 + 2.0 * m.border_bits as f64);
    [(-h, h), (h, h), (h, -h), (-h, -h)]
        .iter()
        .map(|&(x, y)| project(&t.camera, to_camera(&r, m.tvec, [x, y, 0.0])))
        .collect()
}

fn segments_cross(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let o = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
        (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    };
    (o(a, b, c) > 0.0) != (o(a, b, d) > 0.0) && (o(c, d, a) > 0.0) != (o(c, d, b) > 0.0)
}

fn point_in(p: [f64; 2], q: &[[f64; 2]]) -> bool {
    let s: Vec<bool> = (0..4)
        .map(|k| {
            let (a, b) = (q[k], q[(k + 1) % 4]);
            (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) > 0.0
        })
        .collect();
    s.iter().all(|&v| v) || s.iter().all(|&v| !v)
}

#[test]
fn truth_corners_are_the_projected_object_corners() {
    let mut checked = 0;
    for (dict, distorted) in [
        ("DICT_4X4_50", false),
        ("DICT_6X6_250", true),
        ("DICT_APRILTAG_36h11", false),
    ] {
        let o = opts(dict, distorted);
        for seed in 0..6u64 {
            let spec = random_scene(seed, &o);
            let t = GroundTruth::from_spec(&spec);
            assert_eq!(t.markers.len(), spec.markers.len());
            for m in &t.markers {
                let r = rodrigues(m.rvec);
                let h = m.length_m / 2.0;
                // OpenCV's object corners for TL, TR, BR, BL.
                let obj = [[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]];
                for (k, p) in obj.iter().enumerate() {
                    let want = project(&t.camera, to_camera(&r, m.tvec, *p));
                    let got = m.corners[k];
                    assert!(
                        (want[0] - got[0]).abs() < 1e-9 && (want[1] - got[1]).abs() < 1e-9,
                        "{dict} seed {seed} id {} corner {k}: {got:?} vs {want:?}",
                        m.id
                    );
                }
                // Canonical orientation: TL→TR→BR→BL turns clockwise in the image (y down) for a
                // marker seen from the front.
                let c = m.corners;
                let cross = (c[1][0] - c[0][0]) * (c[2][1] - c[1][1])
                    - (c[1][1] - c[0][1]) * (c[2][0] - c[1][0]);
                assert!(cross > 0.0, "corner order not clockwise: {c:?}");
                checked += 1;
            }
        }
    }
    assert!(checked >= 60, "only {checked} markers placed");
}

#[test]
fn random_scenes_respect_size_tilt_distance_margin_and_do_not_overlap() {
    for (dict, distorted) in [("DICT_4X4_50", false), ("DICT_5X5_100", true)] {
        let mut o = opts(dict, distorted);
        o.markers = 6;
        o.min_px = 20.0;
        o.max_px = 160.0;
        o.max_tilt_deg = 60.0;
        let n = o.dictionary.marker_size;
        let mut sides = Vec::new();
        for seed in 100..112u64 {
            let spec = random_scene(seed, &o);
            assert!(
                spec.markers.len() >= 3,
                "seed {seed}: only {} markers",
                spec.markers.len()
            );
            let t = GroundTruth::from_spec(&spec);
            let mut ids: Vec<u32> = t.markers.iter().map(|m| m.id).collect();
            ids.sort();
            ids.dedup();
            assert_eq!(ids.len(), t.markers.len(), "ids must be distinct");
            let quads: Vec<Vec<[f64; 2]>> = t
                .markers
                .iter()
                .map(|m| outer_quad(&t, m, n, 1.0))
                .collect();
            for (i, m) in t.markers.iter().enumerate() {
                assert!(m.visible);
                assert!((m.id as usize) < o.dictionary.len());
                // side_px = perimeter / 4, recomputed here.
                let c = m.corners;
                let per: f64 = (0..4)
                    .map(|k| (c[k][0] - c[(k + 1) % 4][0]).hypot(c[k][1] - c[(k + 1) % 4][1]))
                    .sum();
                assert!((per / 4.0 - m.side_px).abs() < 1e-9);
                assert!(
                    m.side_px >= 20.0 * 0.995 && m.side_px <= 160.0 * 1.005,
                    "side {}",
                    m.side_px
                );
                sides.push(m.side_px);
                assert!(
                    m.tvec[2] >= 0.2 * 0.999 && m.tvec[2] <= 3.0 * 1.001,
                    "z {}",
                    m.tvec[2]
                );
                let r = rodrigues(m.rvec);
                let normal = [r[0][2], r[1][2], r[2][2]];
                let tn = (m.tvec[0].powi(2) + m.tvec[1].powi(2) + m.tvec[2].powi(2)).sqrt();
                let cosang =
                    -(normal[0] * m.tvec[0] + normal[1] * m.tvec[1] + normal[2] * m.tvec[2]) / tn;
                assert!(
                    cosang >= 60f64.to_radians().cos() - 1e-9,
                    "tilt {}°",
                    cosang.acos().to_degrees()
                );
                for p in &quads[i] {
                    assert!(
                        p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= 639.0 && p[1] <= 479.0,
                        "sheet leaves image: {p:?}"
                    );
                }
                for j in 0..i {
                    let (a, b) = (&quads[i], &quads[j]);
                    for k in 0..4 {
                        for l in 0..4 {
                            assert!(
                                !segments_cross(a[k], a[(k + 1) % 4], b[l], b[(l + 1) % 4]),
                                "seed {seed}: sheets {i} and {j} overlap"
                            );
                        }
                    }
                    assert!(
                        !point_in(a[0], b) && !point_in(b[0], a),
                        "seed {seed}: sheet inside another"
                    );
                }
            }
        }
        // Log-uniform sizes: both ends of the range are populated.
        assert!(
            sides.iter().any(|&s| s < 40.0) && sides.iter().any(|&s| s > 80.0),
            "{sides:?}"
        );
    }
}

#[test]
fn truth_round_trips_through_json() {
    let spec = random_scene(9, &opts("DICT_4X4_50", true));
    let (_, t) = render(&spec).unwrap();
    let s = serde_json::to_string(&t).unwrap();
    let back: GroundTruth = serde_json::from_str(&s).unwrap();
    // serde_json's default float parsing may differ in the last ulp; the structure must not.
    assert_eq!(back.markers.len(), t.markers.len());
    assert_eq!(
        (back.width, back.height, &back.dictionary),
        (t.width, t.height, &t.dictionary)
    );
    assert_eq!(back.camera, t.camera);
    for (a, b) in back.markers.iter().zip(&t.markers) {
        assert_eq!(
            (a.id, a.border_bits, a.visible, &a.dictionary),
            (b.id, b.border_bits, b.visible, &b.dictionary)
        );
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * x.abs().max(1.0);
        for k in 0..4 {
            assert!(
                close(a.corners[k][0], b.corners[k][0]) && close(a.corners[k][1], b.corners[k][1])
            );
        }
        for k in 0..3 {
            assert!(close(a.rvec[k], b.rvec[k]) && close(a.tvec[k], b.tvec[k]));
        }
        assert!(close(a.side_px, b.side_px) && close(a.length_m, b.length_m));
    }
    let v: serde_json::Value = serde_json::from_str(&s).unwrap();
    assert_eq!(v["markers"][0]["dictionary"], "DICT_4X4_50");
    assert_eq!(v["markers"][0]["corners"].as_array().unwrap().len(), 4);
    assert_eq!(v["camera"]["dist"].as_array().unwrap().len(), 5);
}
