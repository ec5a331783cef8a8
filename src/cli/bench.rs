//! `markerloc bench detect`: time detection on image files (decoding excluded).

use super::common::{build_detector, DetectorArgs};
use markerloc::image::io::load_gray;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Benchmarks.
#[derive(clap::Subcommand, Debug)]
pub enum Bench {
    /// Time marker detection per image: one warm-up, then --iters timed runs.
    ///
    /// Prints per image {"image", "width", "height", "markers", "median_ms", "min_ms"} and a final
    /// summary line. Compare with OpenCV on the same images with
    /// `python3 scripts/bench_vs_opencv.py --dict D IMAGES…` (same run, ratio reported).
    Detect(BenchDetectArgs),
}

#[derive(clap::Args, Debug)]
pub struct BenchDetectArgs {
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// Timed runs per image.
    #[arg(long, default_value_t = 50, value_name = "K")]
    pub iters: usize,
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
}

pub fn run(b: Bench) -> anyhow::Result<ExitCode> {
    let Bench::Detect(args) = b;
    let mut detector = build_detector(&args.detector)?;
    let iters = args.iters.max(1);
    let mut medians = Vec::new();
    let mut failed = false;
    for path in &args.images {
        let img = match load_gray(path) {
            Ok(i) => i,
            Err(e) => {
                failed = true;
                println!(
                    "{}",
                    serde_json::json!({"image": path.display().to_string(), "error": format!("{e:#}")})
                );
                continue;
            }
        };
        let view = img.view()?;
        let n = detector.detect(view).len(); // warm-up: buffers sized for this frame
        let mut times = Vec::with_capacity(iters);
        for _ in 0..iters {
            let t = Instant::now();
            let found = detector.detect(view).len();
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(found);
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let median = times[times.len() / 2];
        medians.push(median);
        println!(
            "{}",
            serde_json::json!({"image": path.display().to_string(), "width": img.width(), "height": img.height(),
                               "markers": n, "median_ms": round3(median), "min_ms": round3(times[0])})
        );
    }
    if !medians.is_empty() {
        medians.sort_by(|a, b| a.total_cmp(b));
        eprintln!(
            "bench detect: {} images, median of medians {:.3} ms, threads {}",
            medians.len(),
            medians[medians.len() / 2],
            args.detector.threads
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
