//! `markerloc demo`: the embedded default job — no camera, no files needed.
//!
//! Renders a cluttered synthetic scene with markers at known 3D poses, detects them, estimates
//! each marker's pose and the camera's position in marker coordinates, and compares everything
//! with the exact ground truth. Writes the scene, its truth and an annotated image.

use super::common::annotate;
use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::geometry::camera::Camera;
use markerloc::locate::camera_in_marker;
use markerloc::pose::{estimate_marker_pose, Pose, PoseOptions};
use markerloc::synth::scene::{random_scene, RandomSceneOptions};
use markerloc::synth::{render, Effects};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Run the whole job on a synthetic scene and check it against exact ground truth.
///
/// Prints one JSON line per marker in the scene (truth vs estimate) and a summary line; writes
/// OUT/scene.png, OUT/truth.json and OUT/annotated.png.
///
/// Example:
///   markerloc demo --out out/demo --seed 7 --markers 10
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Output directory.
    #[arg(long, short, default_value = "out/demo")]
    pub out: PathBuf,
    /// Scene seed (same seed, same scene, same result).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Markers to place.
    #[arg(long, default_value_t = 8)]
    pub markers: usize,
    /// Dictionary.
    #[arg(long, default_value = "DICT_4X4_50")]
    pub dict: String,
    /// Image size WxH.
    #[arg(long, default_value = "1280x720", value_parser = parse_size)]
    pub size: (usize, usize),
}

fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH such as 1280x720, got '{s}'"))?;
    let w: usize = w
        .trim()
        .parse()
        .map_err(|_| format!("bad width in '{s}'"))?;
    let h: usize = h
        .trim()
        .parse()
        .map_err(|_| format!("bad height in '{s}'"))?;
    if !(32..=8192).contains(&w) || !(32..=8192).contains(&h) {
        return Err(format!("size {w}x{h} out of range 32..8192"));
    }
    Ok((w, h))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let dict = Dictionary::resolve(&args.dict)?;
    let (w, h) = args.size;
    let mut opts = RandomSceneOptions::new(w, h, dict.clone());
    opts.markers = args.markers;
    opts.clutter = 0.7;
    opts.effects = Effects {
        blur_sigma: 0.7,
        noise_sigma: 3.0,
        light_strength: 0.3,
        light_dir_deg: 30.0,
        jpeg_quality: Some(90),
        ..Effects::default()
    };
    let spec = random_scene(args.seed, &opts);
    let (img, truth) = render(&spec)?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| anyhow::anyhow!("{}: cannot create: {e}", args.out.display()))?;
    markerloc::image::io::save_gray(&img, &args.out.join("scene.png"))?;
    std::fs::write(
        args.out.join("truth.json"),
        serde_json::to_string_pretty(&truth)?,
    )?;

    let sc = &truth.camera;
    let camera = Camera::new(w as u32, h as u32, sc.fx, sc.fy, sc.cx, sc.cy, &sc.dist)
        .map_err(|e| anyhow::anyhow!("synthetic camera: {e}"))?;
    let mut detector = Detector::new(vec![dict.clone()], DetectorParams::default())?;
    let view = img.view()?;
    detector.detect(view); // warm-up, as a live pipeline would be
    let t0 = Instant::now();
    let markers = detector.detect(view).to_vec();
    let detect_ms = t0.elapsed().as_secs_f64() * 1e3;

    let (mut found, mut wrong, mut sq_err, mut n_err) = (0usize, 0usize, 0.0f64, 0usize);
    let mut visible = 0usize;
    for t in &truth.markers {
        if !t.visible {
            continue;
        }
        visible += 1;
        let centre = mean(&t.corners);
        let det = markers.iter().find(|m| {
            let c = mean(&m.corners.map(|p| [p[0] as f64, p[1] as f64]));
            (c[0] - centre[0]).hypot(c[1] - centre[1]) < t.side_px * 0.3
        });
        let mut line = serde_json::json!({"id": t.id, "side_px": round(t.side_px, 1),
            "true_distance_m": round(norm(t.tvec), 4),
            "true_camera_in_marker": r3(camera_in_marker(&Pose::from_rvec_tvec(t.rvec, t.tvec)).into())});
        match det {
            None => line["detected"] = false.into(),
            Some(m) if m.id != t.id => {
                wrong += 1;
                line["detected"] = true.into();
                line["wrong_id"] = m.id.into();
            }
            Some(m) => {
                found += 1;
                let err: f64 = (0..4)
                    .map(|k| {
                        let (dx, dy) = (
                            m.corners[k][0] as f64 - t.corners[k][0],
                            m.corners[k][1] as f64 - t.corners[k][1],
                        );
                        dx * dx + dy * dy
                    })
                    .sum();
                sq_err += err;
                n_err += 4;
                line["detected"] = true.into();
                line["corner_rms_px"] = round((err / 4.0).sqrt(), 3).into();
                if let Some(p) = estimate_marker_pose(
                    &m.corners,
                    t.length_m,
                    &camera,
                    &PoseOptions::default(),
                    None,
                ) {
                    line["distance_m"] = round(p.distance(), 4).into();
                    line["camera_in_marker"] = r3(camera_in_marker(&p.pose()).into()).into();
                    line["reproj_px"] = round(p.reproj_px, 3).into();
                    line["ambiguity"] = round(p.ambiguity, 3).into();
                }
            }
        }
        println!("{line}");
    }
    let false_pos = markers.len().saturating_sub(found + wrong);
    let canvas = annotate(&view, &markers, &[dict]);
    let annotated = args.out.join("annotated.png");
    markerloc::image::io::save_rgb(canvas.width, canvas.height, canvas.rgb, &annotated)?;
    println!(
        "{}",
        serde_json::json!({"summary": true, "image": format!("{w}x{h}"), "seed": args.seed,
            "markers_visible": visible, "detected": found, "wrong_ids": wrong, "extra_detections": false_pos,
            "corner_rms_px": if n_err > 0 { round((sq_err / n_err as f64).sqrt(), 3) } else { f64::NAN },
            "detect_ms": round(detect_ms, 3), "annotated": annotated.display().to_string()})
    );
    Ok(if wrong == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn mean(c: &[[f64; 2]; 4]) -> [f64; 2] {
    [
        c.iter().map(|p| p[0]).sum::<f64>() / 4.0,
        c.iter().map(|p| p[1]).sum::<f64>() / 4.0,
    ]
}
fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}
fn round(v: f64, d: i32) -> f64 {
    let s = 10f64.powi(d);
    (v * s).round() / s
}
fn r3(v: [f64; 3]) -> [f64; 3] {
    v.map(|x| round(x, 4))
}
