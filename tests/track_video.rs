//! Video mode (`src/detect/track.rs`) on rendered video with exact truth: the hand-held walk
//! through the 20-marker room (`synth::walk`), consecutive frames at 30 fps, markers entering
//! and leaving the view. The same frames go through the pipeline with tracking off (every frame
//! searched whole, the reference) and on.
//!
//! - `tracking_finds_what_the_full_search_finds_and_new_markers_within_the_period`: on every
//!   frame, each marker the full search finds that tracking had on the frame before is found
//!   by tracking too, corners within 0.5 px of the full search's and as close to the truth
//!   (RMS); a marker that enters is reported within `full_search_ms` of capture time.
//! - `track_speed` (`--ignored`, release): frames per CPU-second on and off, fix rate and
//!   position error against the truth, worst delay of a new marker; one JSON line (README).

use markerloc::detect::track::{Search, TrackParams};
use markerloc::detect::{Detector, DetectorParams, Marker};
use markerloc::dictionary::Dictionary;
use markerloc::frame::Frame;
use markerloc::image::GrayImage;
use markerloc::locate::{CameraMount, LocaliserKind, LocateOptions};
use markerloc::pipeline::Pipeline;
use markerloc::source::synthetic::pipeline_camera;
use markerloc::synth::walk::{Walk, WalkOptions};
use std::collections::BTreeMap;

const FRAME_US: u64 = 33_333;

fn walk(w: usize, h: usize, supersample: u32) -> Walk {
    let mut o = WalkOptions::room(7);
    (o.width, o.height, o.supersample) = (w, h, supersample);
    Walk::new(o, Dictionary::predefined("DICT_4X4_50").unwrap())
}

/// Frames `ks` of the walk, rendered on two threads.
fn render(walk: &Walk, ks: &[usize]) -> Vec<GrayImage> {
    let half = ks.len().div_ceil(2);
    std::thread::scope(|s| {
        let parts: Vec<_> = ks
            .chunks(half.max(1))
            .map(|c| {
                s.spawn(move || {
                    c.iter()
                        .map(|&k| walk.render_frame(k).unwrap())
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        parts
            .into_iter()
            .flat_map(|p| p.join().unwrap())
            .collect::<Vec<_>>()
    })
}

fn pipeline(walk: &Walk, tracking: TrackParams) -> Pipeline {
    let det = Detector::new(
        vec![Dictionary::predefined("DICT_4X4_50").unwrap()],
        DetectorParams::default(),
    )
    .unwrap();
    Pipeline::new(
        det,
        pipeline_camera(walk.opts.width, walk.opts.height).unwrap(),
        CameraMount::default(),
        LocaliserKind::Map(Box::new(walk.map.clone())),
        LocateOptions::default(),
    )
    .with_tracking(tracking)
    .unwrap()
}

/// A stretch of the walk where the markers in view change: `n` frames around the first frame
/// (after `from`) at which a marker of at least 30 px comes into view.
fn entering_stretch(walk: &Walk, from: usize, n: usize) -> Vec<usize> {
    let ids = |k: usize| -> Vec<u32> { walk.true_corners(k, 30.0).iter().map(|m| m.0).collect() };
    let mut before = ids(from);
    for k in from + 1..walk.opts.frames {
        let now = ids(k);
        if now.iter().any(|i| !before.contains(i)) && !before.is_empty() {
            let start = k.saturating_sub(n / 3);
            return (start..(start + n).min(walk.opts.frames)).collect();
        }
        before = now;
    }
    panic!("no marker enters the view after frame {from}");
}

/// One frame's result: markers by id, the fix's position error, and how it was searched.
struct Out {
    markers: BTreeMap<u32, Marker>,
    error_m: Option<f64>,
    search: Search,
    cpu_ms: f64,
    detect_ms: f64,
    /// Stage times of this frame's searches (ms): threshold, contours, quads, decode, refine.
    stages_ms: [f64; 5],
}

fn run(p: &mut Pipeline, walk: &Walk, ks: &[usize], imgs: &[GrayImage]) -> Vec<Out> {
    let mut frame = Frame::empty();
    ks.iter()
        .zip(imgs)
        .enumerate()
        .map(|(i, (&k, img))| {
            frame.image.clone_from(img);
            frame.seq = i as u64;
            frame.t_capture_us = 1_000_000 + i as u64 * FRAME_US;
            frame.truth = Some(walk.world_from_camera[k]);
            let c0 = thread_cpu_ms();
            let fix = p.process(&frame);
            let cpu_ms = thread_cpu_ms() - c0;
            let error_m = fix
                .pose
                .as_ref()
                .zip(fix.truth_position)
                .map(|(q, t)| (q.robot.translation - nalgebra::Vector3::from(t)).norm());
            Out {
                markers: p.markers().iter().map(|m| (m.id, *m)).collect(),
                error_m,
                search: p.tracker.search(),
                cpu_ms,
                detect_ms: p.last.detect.as_secs_f64() * 1e3,
                stages_ms: {
                    let t = p.tracker.timings();
                    [t.threshold, t.contours, t.quads, t.decode, t.refine]
                        .map(|d| d.as_secs_f64() * 1e3)
                },
            }
        })
        .collect()
}

/// Corner error against the walk's exact corners over every reported marker: (RMS, worst) in
/// px and the number of markers compared.
fn corner_error_vs_truth(walk: &Walk, ks: &[usize], outs: &[Out]) -> (f64, f64, usize) {
    let (mut sum, mut worst, mut n) = (0.0, 0.0f64, 0);
    for (&k, o) in ks.iter().zip(outs) {
        let truth: BTreeMap<u32, [[f64; 2]; 4]> = walk.true_corners(k, 0.0).into_iter().collect();
        for (id, m) in &o.markers {
            let Some(t) = truth.get(id) else { continue };
            for (c, t) in m.corners.iter().zip(t) {
                let e2 = (f64::from(c[0]) - t[0]).powi(2) + (f64::from(c[1]) - t[1]).powi(2);
                sum += e2;
                worst = worst.max(e2.sqrt());
                n += 1;
            }
        }
    }
    ((sum / n.max(1) as f64).sqrt(), worst, n / 4)
}

fn max_corner_diff(a: &Marker, b: &Marker) -> f32 {
    (0..4)
        .flat_map(|i| (0..2).map(move |j| (i, j)))
        .map(|(i, j)| (a.corners[i][j] - b.corners[i][j]).abs())
        .fold(0.0, f32::max)
}

/// Compare tracking (`on`) with the full search (`off`) frame by frame: the largest corner
/// difference of markers tracking had on the frame before, markers it missed, and the worst
/// delay (ms of capture time) from a marker's first frame in the full search to its first
/// frame in tracking.
struct Agreement {
    worst_corner_px: f32,
    missed_tracked: Vec<(usize, u32)>,
    worst_delay_ms: f64,
    entered: usize,
    never_reported: usize,
}

fn agreement(off: &[Out], on: &[Out]) -> Agreement {
    let mut a = Agreement {
        worst_corner_px: 0.0,
        missed_tracked: vec![],
        worst_delay_ms: 0.0,
        entered: 0,
        never_reported: 0,
    };
    let ms = |frames: usize| frames as f64 * FRAME_US as f64 / 1e3;
    // Marker id → first frame of its current sighting by the full search, while tracking has
    // not reported it.
    let mut waiting: BTreeMap<u32, usize> = BTreeMap::new();
    for i in 0..off.len() {
        for (id, m) in &off[i].markers {
            let had = i > 0 && on[i - 1].markers.contains_key(id);
            match on[i].markers.get(id) {
                Some(t) => {
                    a.worst_corner_px = a.worst_corner_px.max(max_corner_diff(m, t));
                    if i > 0 && !had {
                        a.entered += 1;
                        let s = waiting.remove(id).unwrap_or(i);
                        a.worst_delay_ms = a.worst_delay_ms.max(ms(i - s));
                    }
                }
                None if had => a.missed_tracked.push((i, *id)),
                None => {
                    waiting.entry(*id).or_insert(i);
                }
            }
        }
        waiting.retain(|id, s| {
            let still = off[i].markers.contains_key(id);
            if !still {
                // Left the view before tracking reported it: it waited at least this long.
                a.never_reported += 1;
                a.worst_delay_ms = a.worst_delay_ms.max(ms(i - *s));
            }
            still
        });
    }
    a
}

#[test]
fn tracking_finds_what_the_full_search_finds_and_new_markers_within_the_period() {
    let walk = walk(640, 480, 1);
    let ks = entering_stretch(&walk, 300, 21);
    let imgs = render(&walk, &ks);
    let off = run(&mut pipeline(&walk, TrackParams::off()), &walk, &ks, &imgs);
    let params = TrackParams::default();
    let on = run(&mut pipeline(&walk, params.clone()), &walk, &ks, &imgs);
    let tracked = on.iter().filter(|o| o.search == Search::Tracked).count();
    assert!(
        tracked >= ks.len() / 2,
        "{tracked} of {} frames tracked",
        ks.len()
    );
    let found: usize = off.iter().map(|o| o.markers.len()).sum();
    assert!(found >= ks.len(), "the stretch shows markers ({found})");
    let a = agreement(&off, &on);
    assert!(
        a.missed_tracked.is_empty(),
        "tracking lost {:?}",
        a.missed_tracked
    );
    // Tracked markers are refined from their predicted corners rather than from the search's
    // polygon, so the two refinements end up to a few tenths of a pixel apart (0.23 px on the
    // 450-frame measurement); what matters is that tracking's corners are as close to the truth.
    assert!(
        a.worst_corner_px <= 0.5,
        "corners {} px from the full search",
        a.worst_corner_px
    );
    let (rms_off, _, n_off) = corner_error_vs_truth(&walk, &ks, &off);
    let (rms_on, worst_on, n_on) = corner_error_vs_truth(&walk, &ks, &on);
    assert!(
        n_on >= n_off * 9 / 10,
        "{n_on} markers against truth, {n_off} off"
    );
    assert!(
        rms_on <= rms_off * 1.05 + 0.005,
        "corner RMS vs truth {rms_on:.4} px tracking, {rms_off:.4} px full search (worst {worst_on:.3})"
    );
    assert!(a.entered >= 1, "a marker enters the stretch");
    assert!(
        a.worst_delay_ms <= params.full_search_ms,
        "a new marker waited {} ms",
        a.worst_delay_ms
    );
}

/// Mean radial offset (px, + outwards) of the reported corners from the exact ones, over the
/// frames whose search is `only` (all frames when None), and the number of markers.
fn radial_offset(walk: &Walk, ks: &[usize], outs: &[Out], only: Option<Search>) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0);
    for (&k, o) in ks.iter().zip(outs) {
        if only.is_some_and(|s| s != o.search) {
            continue;
        }
        let truth: BTreeMap<u32, [[f64; 2]; 4]> = walk.true_corners(k, 0.0).into_iter().collect();
        for (id, m) in &o.markers {
            let Some(t) = truth.get(id) else { continue };
            let centre = t
                .iter()
                .fold([0.0; 2], |a, p| [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0]);
            for (c, t) in m.corners.iter().zip(t) {
                let (rx, ry) = (t[0] - centre[0], t[1] - centre[1]);
                let r = rx.hypot(ry);
                sum += ((f64::from(c[0]) - t[0]) * rx + (f64::from(c[1]) - t[1]) * ry) / r;
            }
            n += 1;
        }
    }
    (sum / (4 * n).max(1) as f64, n)
}

/// On a gamma-encoded, blurred camera the line refinement puts corners inside the marker and
/// the edge ruler moves them back; markers refined in place get the same correction, so a
/// tracked frame sees them where a full search does (without it, 0.2–0.4 px inside: the marker
/// looks a few per cent farther between full searches).
#[test]
fn tracked_corners_on_a_gamma_camera_are_corrected_as_the_full_search() {
    let mut o = WalkOptions::room(7);
    (o.width, o.height, o.supersample) = (640, 480, 1);
    o.gamma = 2.2;
    o.blur = (1.0, 1.2);
    let walk = Walk::new(o, Dictionary::predefined("DICT_4X4_50").unwrap());
    let ks = entering_stretch(&walk, 300, 21);
    let imgs = render(&walk, &ks);
    let off = run(&mut pipeline(&walk, TrackParams::off()), &walk, &ks, &imgs);
    let on = run(
        &mut pipeline(&walk, TrackParams::default()),
        &walk,
        &ks,
        &imgs,
    );
    let raw = TrackParams {
        in_place_edge_correction: false,
        ..TrackParams::default()
    };
    let uncorrected = run(&mut pipeline(&walk, raw), &walk, &ks, &imgs);
    let (full, n_full) = radial_offset(&walk, &ks, &off, None);
    let (tracked, n_tracked) = radial_offset(&walk, &ks, &on, Some(Search::Tracked));
    let (bare, _) = radial_offset(&walk, &ks, &uncorrected, Some(Search::Tracked));
    eprintln!(
        "radial offset: full search {full:+.3} px ({n_full} markers), tracked {tracked:+.3} px \
         ({n_tracked}), tracked without the correction {bare:+.3} px"
    );
    assert!(
        n_tracked >= n_full / 3,
        "{n_tracked} tracked markers, {n_full}"
    );
    assert!(
        bare < full - 0.15,
        "the scene shows the bias: {bare} vs {full}"
    );
    assert!(
        (tracked - full).abs() <= 0.06,
        "tracked {tracked}, full {full}"
    );
}

/// CPU time of the calling thread, ms (the machine is shared: wall time would count others).
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_THREAD_CPUTIME_ID is a POSIX clock id.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0);
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

/// Mean stage times (ms: threshold, contours, quads, decode, refine) over the frames searched
/// only around the tracked markers (`tracked`) or over those with a full search.
fn stage_means(outs: &[Out], tracked: bool) -> Vec<f64> {
    let sel: Vec<&Out> = outs
        .iter()
        .filter(|o| (o.search == Search::Tracked) == tracked)
        .collect();
    (0..5)
        .map(|k| {
            let m = sel.iter().map(|o| o.stages_ms[k]).sum::<f64>() / sel.len().max(1) as f64;
            (m * 1e4).round() / 1e4
        })
        .collect()
}

/// `cargo test --release --test track_video -- --ignored --nocapture`
#[test]
#[ignore = "measurement (release build, minutes of rendering)"]
fn track_speed() {
    let n: usize = std::env::var("TRACK_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(450);
    let walk = walk(640, 480, 2);
    // 15 s of the walk, from 20 s in.
    let ks: Vec<usize> = (600..600 + n).collect();
    let imgs = render(&walk, &ks);
    let params = TrackParams::default();
    let coarse = TrackParams {
        shrink_rate: 0.6,
        ..params.clone()
    };
    let mut rows: Vec<serde_json::Value> = vec![];
    let mut off = vec![];
    let idle = TrackParams {
        idle_full_search: false,
        ..params.clone()
    };
    let both = TrackParams {
        idle_full_search: false,
        ..coarse.clone()
    };
    let regions = TrackParams {
        refine_in_place: false,
        ..params.clone()
    };
    for (name, tracking) in [
        ("off", TrackParams::off()),
        ("on", params.clone()),
        ("on_regions_only", regions),
        ("on_coarse", coarse),
        ("on_idle_at_period", idle),
        ("on_coarse_idle_at_period", both),
    ] {
        let mut p = pipeline(&walk, tracking.clone());
        run(&mut p, &walk, &ks[..10], &imgs[..10]); // warm-up
        let mut p = pipeline(&walk, tracking.clone());
        let outs = run(&mut p, &walk, &ks, &imgs);
        let cpu: f64 = outs.iter().map(|o| o.cpu_ms).sum();
        let detect: f64 = outs.iter().map(|o| o.detect_ms).sum();
        let mut errs: Vec<f64> = outs.iter().filter_map(|o| o.error_m).collect();
        errs.sort_by(f64::total_cmp);
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
        let full = outs.iter().filter(|o| o.search != Search::Tracked).count();
        let (corner_rms, corner_worst, _) = corner_error_vs_truth(&walk, &ks, &outs);
        let fps = outs.len() as f64 / (cpu / 1e3);
        let mut row = serde_json::json!({
            "mode": name,
            "frames_per_cpu_s": (fps * 10.0).round() / 10.0,
            "cpu_ms_per_frame": (cpu / outs.len() as f64 * 1e3).round() / 1e3,
            "detect_ms_per_frame": (detect / outs.len() as f64 * 1e3).round() / 1e3,
            "fix_rate": (errs.len() as f64 / outs.len() as f64 * 1e4).round() / 1e4,
            "position_error_m": {"rms": (rms * 1e4).round() / 1e4,
                "p50": errs.get(errs.len() / 2).map(|e| (e * 1e4).round() / 1e4)},
            "markers_found": outs.iter().map(|o| o.markers.len()).sum::<usize>(),
            "corner_px_vs_truth": {"rms": (corner_rms * 1e4).round() / 1e4,
                "worst": (corner_worst * 1e3).round() / 1e3},
            "full_searches": full,
            "tracked_then_full": outs.iter().filter(|o| o.search == Search::TrackedThenFull).count(),
            "stage_ms_per_tracked_frame": stage_means(&outs, true),
            "stage_ms_per_full_frame": stage_means(&outs, false),
        });
        if tracking.enabled {
            let a = agreement(&off, &outs);
            let base = rows[0]["frames_per_cpu_s"].as_f64().unwrap_or(f64::NAN);
            row["speedup"] = ((fps / base * 100.0).round() / 100.0).into();
            row["entering_markers"] = a.entered.into();
            row["worst_new_marker_delay_ms"] = ((a.worst_delay_ms * 10.0).round() / 10.0).into();
            row["new_markers_never_reported"] = a.never_reported.into();
            row["tracked_markers_lost"] = a.missed_tracked.len().into();
            row["worst_corner_diff_px"] = a.worst_corner_px.into();
        } else {
            off = outs;
        }
        rows.push(row);
    }
    println!(
        "{}",
        serde_json::json!({
            "track_speed": true, "frames": n, "size": "640x480", "fps": 30,
            "full_search_ms": params.full_search_ms, "modes": rows,
        })
    );
}
