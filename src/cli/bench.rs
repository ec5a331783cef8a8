//! `markerloc bench detect`: time detection on image files (decoding excluded).
//! `markerloc bench pose`: time single-marker pose estimation on synthetic corners.

use super::common::{build_detector, load_or_report, DetectorArgs, ImageArgs};
use markerloc::geometry::camera::Camera;
use markerloc::geometry::load_camera;

use markerloc::pose::{estimate_marker_pose, marker_object_points, MarkerPose, Pose, PoseOptions};
use markerloc::synth::Rng;
use nalgebra::{Rotation3, Vector3};
use std::f64::consts::TAU;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Benchmarks.
// The detect variant carries every detector parameter; the enum is parsed once per process, so
// its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(clap::Subcommand, Debug)]
pub enum Bench {
    /// Time marker detection per image: one warm-up, then --iters timed runs.
    ///
    /// Prints per image {"image", "width", "height", "markers", "median_ms", "min_ms",
    /// "median_cpu_ms", "cpu_clock", "stage_median_ms"} (the CPU figure is the thread's CPU time,
    /// which a busy machine does not inflate; with --threads above 1 it is the whole process's,
    /// so the pool's workers count too: "cpu_clock" says which) and a final summary line. Compare with OpenCV on the same images with
    /// `python3 scripts/bench_vs_opencv.py --dict D IMAGES…` (same run, ratio reported).
    Detect(BenchDetectArgs),
    /// Time `estimate_marker_pose` over N synthetic markers' corners: one warm-up pass, then
    /// --iters timed passes over all N.
    ///
    /// Corners are known poses (0.3–3 m, tilt ≤ 70°, 0.1 m markers inside a 640x480 image)
    /// projected through the camera with 0.1 px Gaussian noise, deterministic for --seed.
    /// Prints {"markers", "iters", "median_ms", "min_ms", "per_pose_us", "median_cpu_ms",
    /// "per_pose_cpu_us", "solved", "flips"} (per pass; *_cpu_* = the thread's CPU time, which
    /// a busy machine does not inflate; flips = rotation error > 30°). `--dump F` writes the corners, camera and true
    /// poses as JSON so `scripts/eval_pose.py bench --corners F` times OpenCV's solvePnP
    /// (IPPE_SQUARE) on exactly the same input.
    Pose(BenchPoseArgs),
}

#[derive(clap::Args, Debug)]
pub struct BenchPoseArgs {
    /// Markers per pass.
    #[arg(long, default_value_t = 1000, value_name = "N")]
    pub markers: usize,
    /// Timed passes.
    #[arg(long, default_value_t = 50, value_name = "K")]
    pub iters: usize,
    /// Camera calibration (default: the bundled Creative Live! Cam Sync HD 640x480 one,
    /// data/cameras/creative_live_cam_sync_hd_640x480.yml, with its distortion).
    #[arg(long, value_name = "CAM.yml")]
    pub camera: Option<PathBuf>,
    /// Corner noise sigma, pixels.
    #[arg(long, default_value_t = 0.1, value_name = "PX")]
    pub noise_px: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the generated corners, camera and true poses here (JSON).
    #[arg(long, value_name = "FILE")]
    pub dump: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
pub struct BenchDetectArgs {
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub image: ImageArgs,
    /// Timed runs per image.
    #[arg(long, default_value_t = 50, value_name = "K")]
    pub iters: usize,
    /// Also time a second detector with N threads on the same decoded images, its calls
    /// alternating with the first's (so both see the same machine load): adds "vs_threads",
    /// "vs_median_ms", "vs_min_ms", "speedup" (first median / second), "speedup_min" (of the
    /// fastest runs) and "identical" (same markers, corners bit for bit) per image; fails when
    /// the markers differ.
    #[arg(long, value_name = "N")]
    pub vs_threads: Option<usize>,
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
}

pub fn run(b: Bench) -> anyhow::Result<ExitCode> {
    let args = match b {
        Bench::Detect(a) => a,
        Bench::Pose(a) => return run_pose(&a),
    };
    let mut detector = build_detector(&args.detector)?;
    let mut other = match args.vs_threads {
        Some(n) => Some(build_detector(&DetectorArgs {
            threads: n.max(1),
            ..args.detector.clone()
        })?),
        None => None,
    };
    let mut speedups = Vec::new();
    let iters = args.iters.max(1);
    let mut medians = Vec::new();
    let mut cpu_medians = Vec::new();
    let mut failed = false;
    for path in &args.images {
        let Some(img) = load_or_report(path, &args.image) else {
            failed = true;
            continue;
        };
        let img = img.image;
        let view = img.view()?;
        let n = detector.detect(view).len(); // warm-up: buffers sized for this frame
        let identical = other.as_mut().map(|o| o.detect(view) == detector.markers());
        let mut other_times = Vec::with_capacity(iters);
        let mut times = Vec::with_capacity(iters);
        let mut cpu = Vec::with_capacity(iters);
        let mut stages: [Vec<f64>; 5] = Default::default();
        // One thread: that thread's CPU time. More: the process's, or the pool's work would be
        // left out. It also counts workers of the --vs-threads detector that spin for a while
        // after its call before they sleep: real CPU the run spent, so it stays in.
        let clock = if args.detector.threads > 1 {
            CpuClock::Process
        } else {
            CpuClock::Thread
        };
        for _ in 0..iters {
            let c = cpu_ms(clock);
            let t = Instant::now();
            let found = detector.detect(view).len();
            times.push(t.elapsed().as_secs_f64() * 1e3);
            cpu.push(cpu_ms(clock) - c);
            std::hint::black_box(found);
            if let Some(o) = other.as_mut() {
                let t = Instant::now();
                std::hint::black_box(o.detect(view).len());
                other_times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let st = detector.timings();
            let parts = [st.threshold, st.contours, st.quads, st.decode, st.refine];
            for (v, d) in stages.iter_mut().zip(parts) {
                v.push(d.as_secs_f64() * 1e3);
            }
        }
        let stage_ms = |v: &mut Vec<f64>| {
            v.sort_by(|a, b| a.total_cmp(b));
            round3(v[v.len() / 2])
        };
        let [s_thr, s_cont, s_quad, s_dec, s_ref] = &mut stages;
        times.sort_by(|a, b| a.total_cmp(b));
        cpu.sort_by(|a, b| a.total_cmp(b));
        let median = times[times.len() / 2];
        medians.push(median);
        cpu_medians.push(cpu[cpu.len() / 2]);
        let mut row = serde_json::json!({"image": path.display().to_string(), "width": img.width(), "height": img.height(),
                           "markers": n, "median_ms": round3(median), "min_ms": round3(times[0]),
                           "median_cpu_ms": round3(cpu[cpu.len() / 2]), "cpu_clock": clock.name(),
                           "stage_median_ms": {"threshold": stage_ms(s_thr), "contours": stage_ms(s_cont),
                                               "quads": stage_ms(s_quad), "decode": stage_ms(s_dec),
                                               "refine": stage_ms(s_ref)},
                           "candidates": detector.timings().candidates});
        if let (Some(o), Some(same)) = (&other, identical) {
            let m = stage_ms(&mut other_times);
            speedups.push(median / m);
            row["vs_threads"] = o.params().threads.into();
            row["vs_median_ms"] = m.into();
            row["vs_min_ms"] = round3(other_times[0]).into();
            row["speedup"] = round3(median / m).into();
            // Best runs: what each gets when the (shared) machine leaves it the cores.
            row["speedup_min"] = round3(times[0] / other_times[0]).into();
            row["identical"] = same.into();
            failed |= !same;
        }
        println!("{row}");
    }
    if !medians.is_empty() {
        medians.sort_by(|a, b| a.total_cmp(b));
        cpu_medians.sort_by(|a, b| a.total_cmp(b));
        eprintln!(
            "bench detect: {} images, median of medians {:.3} ms wall, {:.3} ms CPU, threads {}, {}",
            medians.len(),
            medians[medians.len() / 2],
            cpu_medians[cpu_medians.len() / 2],
            args.detector.threads,
            markerloc::cpu::simd_level()
        );
    }
    if !speedups.is_empty() {
        speedups.sort_by(|a, b| a.total_cmp(b));
        eprintln!(
            "bench detect: median speed-up {:.2}x with {} threads vs {} (min {:.2}x, max {:.2}x)",
            speedups[speedups.len() / 2],
            args.vs_threads.unwrap_or(1),
            args.detector.threads,
            speedups[0],
            speedups[speedups.len() - 1]
        );
    }
    Ok(if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// The bundled webcam calibration (data/cameras/creative_live_cam_sync_hd_640x480.yml): a real
/// camera with real distortion, so undistortion and the refinement's distortion Jacobian are
/// part of what is timed.
fn default_bench_camera() -> anyhow::Result<Camera> {
    Camera::new(
        640,
        480,
        613.57,
        612.72,
        323.63,
        236.86,
        &[0.220, -1.59, -1.16e-3, -1.87e-3, 3.75],
    )
    .map_err(|e| anyhow::anyhow!("built-in camera: {e}"))
}

/// Which CPU time a benchmark reads.
#[derive(Clone, Copy)]
enum CpuClock {
    /// The calling thread's (one-thread runs).
    Thread,
    /// Every thread of the process (runs on a worker pool).
    Process,
}

impl CpuClock {
    fn name(self) -> &'static str {
        match self {
            CpuClock::Thread => "thread",
            CpuClock::Process => "process",
        }
    }
}

/// CPU time of the calling thread, ms: on a shared machine wall time includes the time other
/// processes held the core, which says nothing about the code; NaN where unavailable.
fn thread_cpu_ms() -> f64 {
    cpu_ms(CpuClock::Thread)
}

/// CPU time of `clock`, ms; NaN where unavailable.
fn cpu_ms(clock: CpuClock) -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    let id = match clock {
        CpuClock::Thread => libc::CLOCK_THREAD_CPUTIME_ID,
        CpuClock::Process => libc::CLOCK_PROCESS_CPUTIME_ID,
    };
    // SAFETY: `ts` is a valid, writable timespec; both ids are POSIX clock ids.
    let rc = unsafe { libc::clock_gettime(id, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

/// One synthetic marker: its true pose and its noisy detected corners.
struct BenchMarker {
    truth: Pose,
    corners: [[f32; 2]; 4],
}

/// Deterministic markers spread over the image, 0.3–3 m away, tilted up to 70° from facing
/// the camera, turned in-plane at random. Markers whose corners leave the image are redrawn.
fn bench_markers(
    camera: &Camera,
    n: usize,
    noise: f64,
    seed: u64,
    length: f64,
) -> Vec<BenchMarker> {
    let mut rng = Rng::new(seed);
    let (w, h) = (camera.width.max(1) as f64, camera.height.max(1) as f64);
    let obj = marker_object_points(length);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let z = rng.range(0.3, 3.0);
        let x = (rng.range(0.1, 0.9) * w - camera.cx) / camera.fx * z;
        let y = (rng.range(0.1, 0.9) * h - camera.cy) / camera.fy * z;
        let facing = Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let spin = Rotation3::from_axis_angle(&Vector3::z_axis(), rng.range(0.0, TAU));
        let psi = rng.range(0.0, TAU);
        let axis = nalgebra::Unit::new_normalize(Vector3::new(psi.cos(), psi.sin(), 0.0));
        let tilt = Rotation3::from_axis_angle(&axis, rng.range(0.0, 70f64.to_radians()));
        let truth = Pose::new(tilt * facing * spin, Vector3::new(x, y, z));
        let px = camera.project_points(truth.rvec(), truth.tvec(), &obj);
        if px
            .iter()
            .any(|p| !(p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= w - 1.0 && p[1] <= h - 1.0))
        {
            continue;
        }
        let corners = std::array::from_fn(|k| {
            [
                (px[k][0] + noise * rng.normal()) as f32,
                (px[k][1] + noise * rng.normal()) as f32,
            ]
        });
        out.push(BenchMarker { truth, corners });
    }
    out
}

fn run_pose(args: &BenchPoseArgs) -> anyhow::Result<ExitCode> {
    if args.markers == 0 {
        anyhow::bail!("--markers must be at least 1");
    }
    if !(args.noise_px.is_finite() && args.noise_px >= 0.0) {
        anyhow::bail!("--noise-px {} must be ≥ 0", args.noise_px);
    }
    let camera = match &args.camera {
        Some(p) => load_camera(p)?,
        None => default_bench_camera()?,
    };
    if camera.width == 0 || camera.height == 0 {
        anyhow::bail!("the camera file must give image_width and image_height (markers are placed inside the image)");
    }
    const LENGTH: f64 = 0.1;
    let markers = bench_markers(&camera, args.markers, args.noise_px, args.seed, LENGTH);
    let opts = PoseOptions::default();
    let pass = |sink: &mut Vec<Option<MarkerPose>>| {
        sink.clear();
        for m in &markers {
            sink.push(estimate_marker_pose(
                std::hint::black_box(&m.corners),
                LENGTH,
                &camera,
                &opts,
                None,
            ));
        }
    };
    let mut results = Vec::with_capacity(markers.len());
    pass(&mut results); // warm-up
    let iters = args.iters.max(1);
    let mut times = Vec::with_capacity(iters);
    let mut cpu = Vec::with_capacity(iters);
    for _ in 0..iters {
        let c = thread_cpu_ms();
        let t = Instant::now();
        pass(&mut results);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        cpu.push(thread_cpu_ms() - c);
        std::hint::black_box(&results);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    cpu.sort_by(|a, b| a.total_cmp(b));
    let median = times[times.len() / 2];
    let median_cpu = cpu[cpu.len() / 2];
    let solved = results.iter().flatten().count();
    let flips = results
        .iter()
        .zip(&markers)
        .filter(|(r, m)| {
            r.as_ref()
                .is_some_and(|p| p.pose().rotation_angle_to_deg(&m.truth) > 30.0)
        })
        .count();
    if let Some(path) = &args.dump {
        let rows: Vec<_> = markers
            .iter()
            .map(|m| serde_json::json!({"corners": m.corners, "rvec": m.truth.rvec(), "tvec": m.truth.tvec()}))
            .collect();
        let doc = serde_json::json!({
            "length": LENGTH,
            "camera": {"width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy,
                       "cx": camera.cx, "cy": camera.cy, "dist": camera.dist_coeffs()},
            "markers": rows,
        });
        std::fs::write(path, serde_json::to_string(&doc)? + "\n")
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))?;
    }
    println!(
        "{}",
        serde_json::json!({"markers": markers.len(), "iters": iters, "median_ms": round3(median),
            "min_ms": round3(times[0]), "per_pose_us": round3(median * 1e3 / markers.len() as f64),
            "median_cpu_ms": round3(median_cpu), "per_pose_cpu_us": round3(median_cpu * 1e3 / markers.len() as f64),
            "solved": solved, "flips": flips})
    );
    Ok(ExitCode::SUCCESS)
}
