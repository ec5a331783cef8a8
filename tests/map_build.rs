//! `map build` / `map check` against exact truth: synthetic walks whose marker map and camera
//! poses are known, observed through exact corner projections plus Gaussian pixel noise (fast,
//! no rendering), and one short rendered walk through the detector.

use markerloc::dictionary::Dictionary;
use markerloc::geometry::camera::Camera;
use markerloc::geometry::se3::Pose;
use markerloc::map::MarkerMap;
use markerloc::mapping::{
    build_map, check_map, BuildOptions, CheckOptions, Gauge, Lengths, Sighting,
};
use markerloc::pose::{estimate_marker_pose_f64, PoseOptions};
use markerloc::rng::SplitMix64;
use markerloc::synth::walk::{Walk, WalkOptions};
use nalgebra::Vector3;

fn dict() -> Dictionary {
    Dictionary::predefined("DICT_4X4_50").unwrap()
}

fn camera_of(walk: &Walk) -> Camera {
    let c = walk.camera;
    Camera::new(
        walk.opts.width as u32,
        walk.opts.height as u32,
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        &c.dist,
    )
    .unwrap()
}

/// Exact corners of every frame plus N(0, σ²) pixel noise per coordinate.
fn observe(walk: &Walk, sigma_px: f64, seed: u64, frame_offset: usize) -> Vec<Sighting> {
    let mut rng = SplitMix64::new(seed);
    let mut out = Vec::new();
    for k in 0..walk.world_from_camera.len() {
        for (id, c) in walk.true_corners(k, 12.0) {
            out.push(Sighting {
                frame: k + frame_offset,
                id,
                corners: c.map(|p| {
                    [
                        p[0] + sigma_px * rng.normal(),
                        p[1] + sigma_px * rng.normal(),
                    ]
                }),
            });
        }
    }
    out
}

fn small_walk(seed: u64, frames: usize) -> Walk {
    let mut o = WalkOptions::room(seed);
    o.wall_markers = 6;
    o.wall_span = 0.3;
    o.floor_markers = 2;
    o.frames = frames;
    Walk::new(o, dict())
}

/// The truth expressed in marker `origin`'s frame.
fn truth_in(map: &MarkerMap, origin: u32, id: u32) -> Pose {
    map.get(origin)
        .unwrap()
        .world_from_marker
        .inverse()
        .compose(&map.get(id).unwrap().world_from_marker)
}

/// (position RMS m, angle RMS °) of a built map against the truth, both in `origin`'s frame.
fn errors(built: &MarkerMap, truth: &MarkerMap, origin: u32) -> (f64, f64, usize) {
    let (mut sp, mut sa, mut n) = (0.0, 0.0, 0);
    for (id, m) in &built.markers {
        let t = truth_in(truth, origin, *id);
        sp += (m.world_from_marker.translation - t.translation).norm_squared();
        sa += m.world_from_marker.rotation_angle_to_deg(&t).powi(2);
        n += 1;
    }
    ((sp / n as f64).sqrt(), (sa / n as f64).sqrt(), n)
}

#[test]
fn small_walk_builds_the_true_map_in_the_origin_frame() {
    let walk = small_walk(5, 120);
    let cam = camera_of(&walk);
    let obs = observe(&walk, 0.3, 1, 0);
    let lengths = Lengths::uniform(walk.opts.length_m);
    let opts = BuildOptions {
        gauge: Gauge::Origin(2),
        ..BuildOptions::default()
    };
    let built = build_map(&obs, 120, &cam, &lengths, &opts).unwrap();
    let map = built.marker_map(&lengths);
    // Gauge: the origin marker is exactly the world.
    let o = map.get(2).unwrap();
    assert_eq!(o.world_from_marker, Pose::identity());
    assert_eq!(o.sigma, Some([0.0, 0.0]));
    let (p, a, n) = errors(&map, &walk.map, 2);
    assert_eq!(n, 8, "{:?}", built.report.components);
    // In the origin's frame the origin marker's own orientation error (seen from ~2.5 m)
    // tilts the whole map; the shape itself is far better (aligned figures below).
    assert!(p < 0.06 && a < 1.5, "position RMS {p} m, angle RMS {a}°");
    let e = markerloc::mapping::map_errors(&map, &walk.map, true).unwrap();
    assert!(e.position_rms_m < 0.010 && e.angle_rms_deg < 0.7, "{e:?}");
    // Sigma is honest: the errors in the origin frame are of the size the covariance says.
    let rms_sigma = (map
        .markers
        .values()
        .filter_map(|m| m.sigma)
        .map(|s| s[0] * s[0])
        .sum::<f64>()
        / 7.0)
        .sqrt();
    assert!(
        p < 2.5 * rms_sigma && p > rms_sigma / 2.5,
        "RMS {p} vs σ {rms_sigma}"
    );
    assert!(
        (built.report.sigma_px - 0.3).abs() < 0.05,
        "{}",
        built.report.sigma_px
    );
    // Camera poses come out in the same frame: compare with truth in the origin's frame.
    let w0 = walk.map.get(2).unwrap().world_from_marker.inverse();
    let cam_err = built
        .cameras
        .iter()
        .zip(&walk.world_from_camera)
        .enumerate()
        .filter(|(k, _)| walk.true_corners(*k, 12.0).len() >= 2)
        .filter_map(|(_, (b, t))| b.map(|b| (b.translation - w0.compose(t).translation).norm()))
        .fold(0.0, f64::max);
    assert!(cam_err < 0.1, "worst camera {cam_err} m");
    // The written map reads back.
    let back = MarkerMap::from_toml_str(&map.to_toml_string()).unwrap();
    assert_eq!(back.markers.len(), 8);
}

#[test]
fn anchors_put_the_map_in_their_world() {
    let walk = small_walk(6, 120);
    let cam = camera_of(&walk);
    let obs = observe(&walk, 0.3, 2, 0);
    let lengths = Lengths::uniform(walk.opts.length_m);
    let anchors = [0u32, 4]
        .into_iter()
        .map(|id| (id, walk.map.get(id).unwrap().world_from_marker))
        .collect();
    let opts = BuildOptions {
        gauge: Gauge::Anchors(anchors),
        ..BuildOptions::default()
    };
    let map = build_map(&obs, 120, &cam, &lengths, &opts)
        .unwrap()
        .marker_map(&lengths);
    for (id, m) in &map.markers {
        let t = &walk.map.get(*id).unwrap().world_from_marker;
        let d = (m.world_from_marker.translation - t.translation).norm();
        if *id == 0 || *id == 4 {
            assert_eq!(m.world_from_marker, *t);
        } else {
            assert!(d < 0.03, "marker {id} is {d} m from truth");
        }
    }
    assert_eq!(map.markers.len(), 8);
}

/// A far, face-on small marker: its best-fitting IPPE solution is the mirrored one in many
/// frames; the mode over frames (and the adjustment) still gets it right.
#[test]
fn ambiguous_single_marker_poses_are_resolved_across_frames() {
    let mut o = WalkOptions::room(9);
    o.wall_markers = 6;
    o.wall_span = 0.3;
    o.floor_markers = 0;
    o.length_m = 0.10;
    o.frames = 120;
    let walk = Walk::new(o, dict());
    let cam = camera_of(&walk);
    let obs = observe(&walk, 0.3, 3, 0);
    let lengths = Lengths::uniform(0.10);
    let mut flipped = 0;
    for ob in &obs {
        let p = estimate_marker_pose_f64(&ob.corners, 0.10, &cam, &PoseOptions::default(), None)
            .unwrap();
        let t = walk.world_from_camera[ob.frame]
            .inverse()
            .compose(&walk.map.get(ob.id).unwrap().world_from_marker);
        if p.pose().rotation_angle_to_deg(&t) > 5.0 {
            flipped += 1;
        }
    }
    assert!(
        flipped * 10 > obs.len(),
        "only {flipped} of {} poses are flipped: not an ambiguity test",
        obs.len()
    );
    let opts = BuildOptions {
        gauge: Gauge::Origin(0),
        ..BuildOptions::default()
    };
    let built = build_map(&obs, 120, &cam, &lengths, &opts).unwrap();
    assert!(built.report.ambiguous_resolved > 0);
    let map = built.marker_map(&lengths);
    // No marker is left flipped (a mirrored pose is 20°+ off); 21 px markers at 0.3 px noise
    // are still only good to a few degrees each.
    for (id, m) in &map.markers {
        let t = truth_in(&walk.map, 0, *id);
        let a = m.world_from_marker.rotation_angle_to_deg(&t);
        assert!(a < 8.0, "marker {id} is {a}° off");
    }
    let e = markerloc::mapping::map_errors(&map, &walk.map, true).unwrap();
    assert_eq!(e.markers, 6);
    assert!(e.position_rms_m < 0.02, "{e:?}");
}

#[test]
fn two_rooms_without_a_shared_view_are_two_components() {
    let mut oa = WalkOptions::room(11);
    oa.wall_markers = 8;
    oa.wall_span = 0.3;
    oa.floor_markers = 0;
    oa.frames = 40;
    let a = Walk::new(oa, dict());
    let mut ob = WalkOptions::room(12);
    ob.wall_markers = 6;
    ob.wall_span = 0.3;
    ob.floor_markers = 0;
    ob.first_id = 20;
    ob.frames = 40;
    let b = Walk::new(ob, dict());
    let cam = camera_of(&a);
    let mut obs = observe(&a, 0.3, 4, 0);
    obs.extend(observe(&b, 0.3, 5, 40));
    let lengths = Lengths::uniform(0.16);
    let opts = BuildOptions {
        gauge: Gauge::Origin(21),
        ..BuildOptions::default()
    };
    let built = build_map(&obs, 80, &cam, &lengths, &opts).unwrap();
    let r = &built.report;
    assert_eq!(r.components.len(), 2, "{:?}", r.components);
    assert_eq!(r.components[0], (0..8).collect::<Vec<u32>>());
    assert_eq!(r.components[1], (20..26).collect::<Vec<u32>>());
    // The origin's room is mapped, the other named as unmapped, its frames rejected.
    let ids: Vec<u32> = built.markers.iter().map(|m| m.id).collect();
    assert_eq!(ids, (20..26).collect::<Vec<u32>>());
    assert_eq!(r.unmapped, (0..8).collect::<Vec<u32>>());
    let mut seen_a: Vec<usize> = obs.iter().map(|o| o.frame).filter(|f| *f < 40).collect();
    seen_a.dedup();
    assert_eq!(r.frames_rejected.len(), seen_a.len());
    assert!(r.frames_rejected.iter().all(|f| f.frame < 40));
}

#[test]
fn map_check_names_the_marker_that_moved() {
    let walk = small_walk(13, 120);
    let cam = camera_of(&walk);
    let truth = walk.map.clone();
    // Move marker 3 along its wall by 6 cm.
    let mut moved = walk.clone();
    let m3 = moved.map.markers.get_mut(&3).unwrap();
    let along = m3.world_from_marker.rotation * Vector3::x();
    m3.world_from_marker.translation += 0.06 * along;
    let obs = observe(&moved, 0.3, 6, 0);
    let report = check_map(&obs, 120, &cam, &truth, &CheckOptions::default());
    assert_eq!(report.moved, vec![3], "{:#?}", report.markers);
    // Against the map it was made from, nothing moved.
    let same = check_map(
        &observe(&walk, 0.3, 7, 0),
        120,
        &cam,
        &truth,
        &CheckOptions::default(),
    );
    assert!(same.moved.is_empty(), "{:#?}", same.markers);
    assert!(same.markers.iter().all(|m| m.median_px < 1.0));
}

/// A moved marker seen only together with one other marker: each such frame says only that the
/// two disagree. The other one fits its companions in its remaining frames, so the moved one
/// is named — whichever of the two the frame's camera would have come from.
#[test]
fn map_check_names_a_moved_marker_seen_only_in_pairs() {
    let walk = small_walk(13, 120);
    let cam = camera_of(&walk);
    let truth = walk.map.clone();
    let mut moved = walk.clone();
    let m0 = moved.map.markers.get_mut(&0).unwrap();
    let along = m0.world_from_marker.rotation * Vector3::x();
    m0.world_from_marker.translation += 0.10 * along;
    // Exact corners: the two markers of a pair fit their own cameras equally well (a tie that
    // the lower id, the moved marker, would win if it could vouch for itself).
    let all = observe(&moved, 0.0, 1, 0);
    let mut obs: Vec<Sighting> = Vec::new();
    let mut paired_frames = 0;
    for k in 0..120 {
        let frame: Vec<&Sighting> = all.iter().filter(|o| o.frame == k).collect();
        if frame.iter().any(|o| o.id == 0) {
            // Marker 0 and the next marker only.
            let mut ids: Vec<u32> = frame.iter().map(|o| o.id).collect();
            ids.sort_unstable();
            if ids.len() >= 2 {
                paired_frames += 1;
                obs.extend(
                    frame
                        .iter()
                        .filter(|o| o.id == 0 || o.id == ids[1])
                        .map(|o| (*o).clone()),
                );
            }
        } else {
            obs.extend(frame.into_iter().cloned());
        }
    }
    assert!(paired_frames >= 3, "{paired_frames}");
    let report = check_map(&obs, 120, &cam, &truth, &CheckOptions::default());
    assert_eq!(report.moved, vec![0], "{:#?}", report.markers);
    let m = report.markers.iter().find(|m| m.id == 0).unwrap();
    assert_eq!(m.frames_off, m.frames, "{m:?}");
    assert!(
        report
            .markers
            .iter()
            .filter(|m| m.id != 0)
            .all(|m| m.median_px < 1.0),
        "{:#?}",
        report.markers
    );
}

/// End to end through the renderer and the detector: a short rendered walk.
#[test]
fn rendered_walk_through_the_detector() {
    let mut o = WalkOptions::room(21);
    o.wall_markers = 6;
    o.wall_span = 0.3;
    o.floor_markers = 2;
    o.frames = 120;
    o.supersample = 1;
    let walk = Walk::new(o, dict());
    let cam = camera_of(&walk);
    let mut det = markerloc::detect::Detector::new(vec![dict()], Default::default()).unwrap();
    let mut obs = Vec::new();
    // Every other frame of those that see two or more markers.
    let frames: Vec<usize> = (0..120)
        .filter(|k| walk.true_corners(*k, 12.0).len() >= 2)
        .step_by(2)
        .collect();
    assert!(frames.len() >= 10, "{frames:?}");
    for &k in &frames {
        let img = walk.render_frame(k).unwrap();
        for m in det.detect(img.view().unwrap()) {
            obs.push(Sighting {
                frame: k,
                id: m.id,
                corners: m.corners.map(|p| [p[0] as f64, p[1] as f64]),
            });
        }
    }
    let lengths = Lengths::uniform(0.16);
    let built = build_map(
        &obs,
        120,
        &cam,
        &lengths,
        &BuildOptions {
            gauge: Gauge::Origin(1),
            ..Default::default()
        },
    )
    .unwrap();
    let e = markerloc::mapping::map_errors(&built.marker_map(&lengths), &walk.map, true).unwrap();
    assert!(e.markers >= 6, "{e:?}");
    // Loose: a dozen frames, and today's corners sit a fraction of a pixel inside the truth.
    assert!(e.position_rms_m < 0.05 && e.angle_rms_deg < 8.0, "{e:?}");
}
