//! Where the markers a detector misses are lost (development aid): for every truth marker of a
//! `markerloc synth` set that the default detector does not report, the stage that dropped it —
//! no candidate quad near it, or a quad whose decoding failed (which test: flat cells, border
//! cells, too many bit errors) — and whether the quad's corners or the cells were to blame
//! (decoding the same quad after corner refinement, and at the true corners).
//! `cargo run --release --example loss_stages -- DICT TRUTH.jsonl [--min-marker-px PX]`.
use markerloc::detect::debug::{CandidateFate, StageImages};
use markerloc::detect::decode::{self, Verdict};
use markerloc::detect::{refine, Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::image::io::load_gray;
use std::collections::BTreeMap;

fn centroid(c: &[[f32; 2]; 4]) -> [f32; 2] {
    let s = c.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
    [s[0] / 4.0, s[1] / 4.0]
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Mean corner distance in the best cyclic shift, either winding.
fn corner_dist(a: &[[f32; 2]; 4], b: &[[f32; 2]; 4]) -> f32 {
    let mut best = f32::INFINITY;
    for rev in [false, true] {
        for s in 0..4 {
            let d: f32 = (0..4)
                .map(|k| {
                    let j = if rev { (s + 4 - k) % 4 } else { (s + k) % 4 };
                    dist(a[k], b[j])
                })
                .sum();
            best = best.min(d / 4.0);
        }
    }
    best
}

fn signed_area(c: &[[f32; 2]; 4]) -> f32 {
    (0..4)
        .map(|k| {
            let (p, q) = (c[k], c[(k + 1) % 4]);
            p[0] * q[1] - q[0] * p[1]
        })
        .sum()
}

fn verdict_name(v: Verdict) -> String {
    match v {
        Verdict::Degenerate => "degenerate".into(),
        Verdict::Flat => "flat".into(),
        Verdict::Border { white, allowed } => format!("border({white}>{allowed})"),
        Verdict::Code { hamming, max_err } => format!("code(h{hamming}>{max_err})"),
        Verdict::Decoded { hamming } => format!("ok(h{hamming})"),
    }
}

fn class(v: Verdict) -> &'static str {
    match v {
        Verdict::Degenerate => "degenerate",
        Verdict::Flat => "flat",
        Verdict::Border { .. } => "border",
        Verdict::Code { .. } => "code",
        Verdict::Decoded { .. } => "ok",
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dict = Dictionary::predefined(&args[0])?;
    let truth_path = std::path::Path::new(&args[1]);
    let mut params = DetectorParams::default();
    if let Some(k) = args.iter().position(|a| a == "--min-marker-px") {
        params.min_marker_px = args[k + 1].parse()?;
    }
    let p = params.clone();
    let dp = markerloc::detect::decode_params(&p);
    let cells = dict.marker_size + 2 * p.marker_border_bits;
    let mut det = Detector::new(vec![dict.clone()], params)?;
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let dir = truth_path.parent().unwrap_or(std::path::Path::new("."));
    for line in std::fs::read_to_string(truth_path)?.lines() {
        let t: serde_json::Value = serde_json::from_str(line)?;
        let path = dir.join(t["image"].as_str().unwrap_or_default());
        let img = load_gray(&path)?;
        let v = img.view()?;
        let mut st = StageImages::default();
        let found: Vec<(u32, [[f32; 2]; 4])> = det
            .detect_debug(v, &mut st)
            .iter()
            .map(|m| (m.id, m.corners))
            .collect();
        for g in t["markers"].as_array().into_iter().flatten() {
            if g["visible"].as_bool() == Some(false) {
                continue;
            }
            let id = g["id"].as_u64().unwrap_or(0) as u32;
            let side = g["side_px"].as_f64().unwrap_or(0.0) as f32;
            let mut gc = [[0f32; 2]; 4];
            for (k, c) in gc.iter_mut().enumerate() {
                *c = [
                    g["corners"][k][0].as_f64().unwrap_or(0.0) as f32,
                    g["corners"][k][1].as_f64().unwrap_or(0.0) as f32,
                ];
            }
            let tol = (0.5 * side).max(4.0);
            let size = if side < 20.0 {
                "<20"
            } else if side < 40.0 {
                "20-40"
            } else {
                ">=40"
            };
            if found
                .iter()
                .any(|(i, c)| *i == id && dist(centroid(c), centroid(&gc)) <= tol)
            {
                *counts.entry(format!("{size} found")).or_default() += 1;
                continue;
            }
            // Candidate quads of this marker: close to its true corners.
            let near: Vec<usize> = (0..st.quads.len())
                .filter(|&i| corner_dist(&st.quads[i], &gc) < (0.25 * side).max(2.0))
                .collect();
            // The truth in the candidates' winding.
            let mut tc = gc;
            if signed_area(&tc) * st.quads.first().map_or(1.0, signed_area) < 0.0 {
                tc.reverse();
            }
            let at_truth = decode::diagnose(v, &tc, &dict, &dp);
            let stage = if near.is_empty() {
                "no quad".to_string()
            } else if near
                .iter()
                .any(|&i| st.fates.get(i) == Some(&CandidateFate::Duplicate))
            {
                "duplicate".to_string()
            } else {
                // The best-placed quad.
                let &i = near
                    .iter()
                    .min_by(|&&a, &&b| {
                        corner_dist(&st.quads[a], &gc).total_cmp(&corner_dist(&st.quads[b], &gc))
                    })
                    .unwrap_or(&near[0]);
                let start = decode::expand_half_pixel(&st.quads[i]);
                let v0 = decode::diagnose(v, &start, &dict, &dp);
                let r = refine::refine_corners(v, &start, cells, true, 1.0);
                let v1 = decode::diagnose(v, &r, &dict, &dp);
                println!(
                    "{} id {id} side {side:.1}: quad err {:.2} px {} local {:?} dir {:?} | refined err {:.2} {} | truth {} local {:?} dir {:?}",
                    path.display(),
                    corner_dist(&start, &gc),
                    verdict_name(v0),
                    decode::diagnose_local(v, &start, &dict, &dp, false),
                    decode::diagnose_local(v, &start, &dict, &dp, true),
                    corner_dist(&r, &gc),
                    verdict_name(v1),
                    verdict_name(at_truth),
                    decode::diagnose_local(v, &tc, &dict, &dp, false),
                    decode::diagnose_local(v, &tc, &dict, &dp, true),
                );
                format!("quad {} / refined {}", class(v0), class(v1))
            };
            if near.is_empty() {
                println!(
                    "{} id {id} side {side:.1}: no quad | truth {} local {:?} dir {:?}",
                    path.display(),
                    verdict_name(at_truth),
                    decode::diagnose_local(v, &tc, &dict, &dp, false),
                    decode::diagnose_local(v, &tc, &dict, &dp, true),
                );
            }
            *counts
                .entry(format!("{size} {stage} / truth {}", class(at_truth)))
                .or_default() += 1;
        }
    }
    for (k, n) in &counts {
        println!("{n:5} {k}");
    }
    Ok(())
}
