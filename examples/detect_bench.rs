//! Run the detector on image files and print one JSON line per image (markers and the median
//! time of `--repeat` runs). Used by `scripts/bench_detect_vs_opencv.py`.
//!
//! `cargo run --release --example detect_bench -- --dict DICT_6X6_250[,more] [--repeat N]
//!  [--threads N] [--no-refine] [--ecr RATE] [--win MIN,MAX,STEP] img...`

use markerloc::detect::{CornerRefinement, Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::image::io::load_gray;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let mut dicts = vec![];
    let mut repeat = 5usize;
    let mut params = DetectorParams::default();
    let mut images = vec![];
    while let Some(a) = args.next() {
        let mut val = || {
            args.next()
                .ok_or_else(|| anyhow::anyhow!("{a} needs a value"))
        };
        match a.as_str() {
            "--dict" => {
                for d in val()?.split(',') {
                    dicts.push(Dictionary::resolve(d)?);
                }
            }
            "--repeat" => repeat = val()?.parse()?,
            "--threads" => params.threads = val()?.parse()?,
            "--ecr" => params.error_correction_rate = val()?.parse()?,
            "--border-rate" => params.max_erroneous_bits_in_border_rate = val()?.parse()?,
            "--no-refine" => params.corner_refinement = CornerRefinement::None,
            "--inverted" => params.detect_inverted_marker = true,
            "--win" => {
                let v: Vec<usize> = val()?
                    .split(',')
                    .map(|s| s.parse())
                    .collect::<Result<_, _>>()?;
                anyhow::ensure!(v.len() == 3, "--win MIN,MAX,STEP");
                params.adaptive_thresh_win_size_min = v[0];
                params.adaptive_thresh_win_size_max = v[1];
                params.adaptive_thresh_win_size_step = v[2];
            }
            _ => images.push(a),
        }
    }
    let mut det = Detector::new(dicts, params)?;
    for path in images {
        let img = load_gray(std::path::Path::new(&path))?;
        let view = img.view()?;
        let mut times = vec![];
        let mut stages = vec![];
        for _ in 0..repeat.max(1) {
            let t = Instant::now();
            det.detect(view);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            stages.push(*det.timings());
        }
        let mut sorted = times.clone();
        sorted.sort_by(f64::total_cmp);
        let med = sorted[sorted.len() / 2];
        let st = stages[times.iter().position(|&t| t == sorted[0]).unwrap_or(0)];
        let markers: Vec<String> = det
            .detect(view)
            .iter()
            .map(|m| {
                let c: Vec<String> = m
                    .corners
                    .iter()
                    .map(|p| format!("[{:.3},{:.3}]", p[0], p[1]))
                    .collect();
                format!(
                    "{{\"id\":{},\"dict\":{},\"hamming\":{},\"corners\":[{}]}}",
                    m.id,
                    m.dict,
                    m.hamming,
                    c.join(",")
                )
            })
            .collect();
        println!(
            "{{\"image\":{:?},\"ms\":{:.4},\"min_ms\":{:.4},\"stages_ms\":[{:.4},{:.4},{:.4},{:.4},{:.4}],\"candidates\":{},\"markers\":[{}]}}",
            path,
            med,
            sorted[0],
            st.threshold.as_secs_f64() * 1e3,
            st.contours.as_secs_f64() * 1e3,
            st.quads.as_secs_f64() * 1e3,
            st.decode.as_secs_f64() * 1e3,
            st.refine.as_secs_f64() * 1e3,
            st.candidates,
            markers.join(",")
        );
    }
    Ok(())
}
