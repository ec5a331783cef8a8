//! `map check`: does a map still fit a new recording? Every frame's camera is solved from its
//! mapped markers by consensus, each marker's corners are reprojected through it (through the
//! others' camera where the frame's markers disagree with no majority), and of the markers whose
//! median residual is over the threshold the one off in the largest share of its frames is
//! named as moved and left out of the camera solves — then again, until every remaining marker
//! fits.

use super::graph::{candidates, frame_groups, frame_points, PoseCandidates};
use super::{Lengths, Sighting};
use crate::geometry::camera::Camera;
use crate::geometry::lm::{refine_pose, reprojection_rms};
use crate::geometry::se3::Pose;
use crate::map::MarkerMap;
use crate::pose::PoseOptions;
use nalgebra::Vector3;
use serde::Serialize;
use std::collections::BTreeMap;

/// Tunables of [`check_map`].
#[derive(Clone, Debug)]
pub struct CheckOptions {
    /// A marker whose median leave-one-out residual exceeds this (px) has moved. Default 3.
    pub moved_px: f64,
    /// A marker fits a frame's camera within this RMS (px); a camera is solved from the markers
    /// that fit it. Default 1.5.
    pub max_fit_px: f64,
    pub pose: PoseOptions,
}

impl Default for CheckOptions {
    fn default() -> Self {
        Self {
            moved_px: 3.0,
            max_fit_px: 1.5,
            pose: PoseOptions::default(),
        }
    }
}

/// One marker's residuals against the map.
#[derive(Clone, Debug, Serialize)]
pub struct MarkerCheck {
    pub id: u32,
    /// Frames in which it was checked (seen with other mapped markers).
    pub frames: usize,
    /// Of those, the frames in which it was off by more than the threshold.
    pub frames_off: usize,
    pub median_px: f64,
    pub rms_px: f64,
    pub moved: bool,
}

/// The result of [`check_map`].
#[derive(Clone, Debug, Serialize)]
pub struct CheckReport {
    pub frames: usize,
    /// Frames with at least two mapped markers.
    pub frames_used: usize,
    pub markers: Vec<MarkerCheck>,
    /// Ids of the markers that moved.
    pub moved: Vec<u32>,
    /// Ids seen that the map does not have.
    pub unmapped: Vec<u32>,
}

/// How much looser than `max_fit_px` a one-marker hypothesis may fit another marker.
const HYPOTHESIS_FIT_FACTOR: f64 = 4.0;

/// Each marker of a frame judged by the camera its companions agree on: the residual (px) of
/// every marker of `frame`, in order, None when no camera could be solved. Only the markers
/// marked `trusted` (not yet named as moved) make the camera; the others are judged by it.
///
/// Each trusted observation's own solutions are hypotheses; the one that reprojects the most markers
/// within `max_fit_px` (loosely: a one-marker camera is a few degrees off) wins and is refined
/// over them ([`refine_agreeing`]). A second moved marker in the frame is then outvoted instead
/// of dragging the camera. When hypotheses with different markers tie (two markers that
/// disagree and nothing else to decide between them), the frame cannot say which one moved:
/// each marker is then judged by the best camera of the others, so that a moved marker never
/// vouches for itself and both carry the disagreement. The peeling in [`check_map`] then names
/// the one that disagrees in more of its frames.
fn judge_frame(
    camera: &Camera,
    frame: &[&PoseCandidates],
    trusted: &[bool],
    world: &BTreeMap<u32, Pose>,
    lengths: &Lengths,
    opts: &CheckOptions,
) -> Vec<Option<f64>> {
    let points: Vec<_> = frame
        .iter()
        .map(|o| frame_points(&[*o], world, lengths))
        .collect();
    // (inliers, total error, hypothesis), the best ones: the most inliers, then the least error.
    let mut top: Vec<(Vec<usize>, f64, Pose)> = Vec::new();
    for (o, _) in frame.iter().zip(trusted).filter(|(_, t)| **t) {
        for (cm, _) in &o.sols {
            let hyp = world[&o.obs.id].compose(&cm.inverse()).inverse();
            let errs: Vec<f64> = points
                .iter()
                .map(|(obj, px)| reprojection_rms(camera, &hyp, obj, px))
                .collect();
            let inl: Vec<usize> = (0..errs.len())
                .filter(|&i| trusted[i] && errs[i] <= HYPOTHESIS_FIT_FACTOR * opts.max_fit_px)
                .collect();
            if inl.is_empty() {
                continue;
            }
            let total: f64 = inl.iter().map(|&i| errs[i]).sum();
            let n = top.first().map_or(0, |t| t.0.len());
            if inl.len() > n {
                top.clear();
            }
            if inl.len() >= n {
                match top.iter_mut().find(|t| t.0 == inl) {
                    Some(t) if total < t.1 => *t = (inl, total, hyp),
                    Some(_) => {}
                    None => top.push((inl, total, hyp)),
                }
            }
        }
    }
    top.sort_by(|a, b| a.1.total_cmp(&b.1));
    let cams: Vec<(Vec<usize>, Option<Pose>)> = top
        .into_iter()
        .map(|(inl, _, hyp)| {
            let cam = refine_agreeing(camera, &points, inl.clone(), hyp, opts);
            (inl, cam)
        })
        .collect();
    let residual = |i: usize, cam: &Pose| reprojection_rms(camera, cam, &points[i].0, &points[i].1);
    (0..frame.len())
        .map(|i| {
            if cams.len() == 1 || !trusted[i] {
                return cams.first()?.1.as_ref().map(|c| residual(i, c));
            }
            // Split frame: the best camera of the markers without this one.
            cams.iter()
                .filter(|(inl, _)| !inl.contains(&i))
                .filter_map(|(_, c)| c.as_ref().map(|c| residual(i, c)))
                .min_by(f64::total_cmp)
        })
        .collect()
}

/// One marker's world corners and their pixels in a frame.
type MarkerPoints = (Vec<Vector3<f64>>, Vec<[f64; 2]>);

/// The camera refined over the markers `keep` of `points` from `hyp`. A loosely agreeing moved
/// marker may have come along: the worst-fitting marker is dropped while it is over
/// `max_fit_px` and others remain, refining again each time. None when the camera does not fit
/// what is left within `max_fit_px`.
fn refine_agreeing(
    camera: &Camera,
    points: &[MarkerPoints],
    mut keep: Vec<usize>,
    hyp: Pose,
    opts: &CheckOptions,
) -> Option<Pose> {
    let gather = |keep: &[usize]| {
        let obj: Vec<Vector3<f64>> = keep.iter().flat_map(|&i| points[i].0.clone()).collect();
        let px: Vec<[f64; 2]> = keep.iter().flat_map(|&i| points[i].1.clone()).collect();
        (obj, px)
    };
    let (obj, px) = gather(&keep);
    let mut r = refine_pose(camera, &obj, &px, &hyp, 30);
    while keep.len() > 1 {
        let (worst, e) = keep
            .iter()
            .map(|&i| reprojection_rms(camera, &r.pose, &points[i].0, &points[i].1))
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        if e <= opts.max_fit_px {
            break;
        }
        keep.remove(worst);
        let (obj, px) = gather(&keep);
        r = refine_pose(camera, &obj, &px, &r.pose, 30);
    }
    (r.rms_px <= opts.max_fit_px).then_some(r.pose)
}

/// Residuals of a recording's observations against `map`.
pub fn check_map(
    observations: &[Sighting],
    frames: usize,
    camera: &Camera,
    map: &MarkerMap,
    opts: &CheckOptions,
) -> CheckReport {
    let lengths = Lengths {
        default: map.default_length.unwrap_or(1.0),
        per_id: map
            .markers
            .keys()
            .filter_map(|id| map.length_for(*id).map(|l| (*id, l)))
            .collect(),
    };
    let world: BTreeMap<u32, Pose> = map
        .markers
        .iter()
        .map(|(id, m)| (*id, m.world_from_marker))
        .collect();
    let cands = candidates(observations, camera, &lengths, &opts.pose);
    let mut unmapped: Vec<u32> = cands
        .iter()
        .map(|c| c.obs.id)
        .filter(|id| !world.contains_key(id))
        .collect();
    unmapped.sort_unstable();
    unmapped.dedup();
    let groups: Vec<Vec<&PoseCandidates>> = frame_groups(&cands)
        .map(|g| {
            g.iter()
                .filter(|c| world.contains_key(&c.obs.id))
                .collect::<Vec<_>>()
        })
        .filter(|g: &Vec<&PoseCandidates>| g.len() >= 2)
        .collect();
    // Peel off moved markers one at a time: solve every frame's camera from the markers not yet
    // named, name the worst marker if its median residual is over the threshold, repeat. One
    // moved marker then never drags the cameras that judge the others.
    let mut moved: Vec<u32> = Vec::new();
    let markers = loop {
        let mut res: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
        for g in &groups {
            let trusted: Vec<bool> = g.iter().map(|c| !moved.contains(&c.obs.id)).collect();
            if !trusted.contains(&true) {
                continue;
            }
            let judged = judge_frame(camera, g, &trusted, &world, &lengths, opts);
            for (c, r) in g.iter().zip(judged) {
                if let Some(r) = r {
                    res.entry(c.obs.id).or_default().push(r);
                }
            }
        }
        let list: Vec<MarkerCheck> = res
            .into_iter()
            .map(|(id, mut v)| {
                v.sort_by(|a, b| a.total_cmp(b));
                let median = v[v.len() / 2];
                let rms = (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt();
                MarkerCheck {
                    id,
                    frames: v.len(),
                    frames_off: v.iter().filter(|e| **e > opts.moved_px).count(),
                    median_px: median,
                    rms_px: rms,
                    moved: moved.contains(&id),
                }
            })
            .collect();
        // Of two markers that disagree, the moved one is off in more of its frames: the other
        // fits its remaining companions.
        let off = |m: &MarkerCheck| (m.frames_off as f64 / m.frames as f64, m.median_px);
        let worst = list
            .iter()
            .filter(|m| !m.moved && m.median_px > opts.moved_px)
            .max_by(|a, b| {
                off(a)
                    .partial_cmp(&off(b))
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
        match worst {
            Some(w) if moved.len() + 1 < list.len() => moved.push(w.id),
            _ => break list,
        }
    };
    moved.sort_unstable();
    let used = groups.len();
    CheckReport {
        frames,
        frames_used: used,
        moved,
        markers,
        unmapped,
    }
}
