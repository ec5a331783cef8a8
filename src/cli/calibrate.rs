//! `markerloc calibrate`: camera intrinsics from images of a ChArUco board or a chessboard.

use markerloc::calib::chessboard::find_chessboard;
use markerloc::calib::refine::outlier_views;
use markerloc::calib::{calibrate, CalibFlags, CharucoDetector, View};
use markerloc::detect::DetectorParams;
use markerloc::dictionary::Dictionary;
use markerloc::geometry::{save_camera, CameraFileFormat};
use markerloc::image::io::load_gray;
use markerloc::render::charuco::CharucoBoard;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// Calibrate a camera from photos of a ChArUco board or a chessboard.
///
/// Writes OpenCV FileStorage YAML (camera_matrix, distortion_coefficients, image size,
/// avg_reprojection_error) and prints one JSON object:
///   {"rms", "camera_matrix", "dist_coeffs", "images_used", "per_view_rms", "std_dev", ...}
/// Images where the board is not found are reported on stderr and skipped.
///
/// Examples:
///   markerloc calibrate --charuco 5x7:0.04:0.02:DICT_6X6_250 img*.jpg -o cam.yml
///   markerloc calibrate --chessboard 11x8:0.015 views/*.jpg -o cam.yml --reject-outliers
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// ChArUco board: COLSxROWS:SQUARE:MARKER:DICT (squares, lengths in any unit, dictionary).
    #[arg(
        long,
        value_name = "SPEC",
        conflicts_with = "chessboard",
        required_unless_present = "chessboard"
    )]
    pub charuco: Option<String>,
    /// Chessboard: COLSxROWS:SQUARE (inner corners, square length).
    #[arg(long, value_name = "SPEC")]
    pub chessboard: Option<String>,
    /// ChArUco boards made before OpenCV 4.6 (only matters for an even number of rows).
    #[arg(long)]
    pub legacy_pattern: bool,
    /// Output calibration file (OpenCV YAML).
    #[arg(short, long, value_name = "CAM.yml")]
    pub output: PathBuf,
    /// Drop views whose error is far above the others and calibrate again.
    #[arg(long)]
    pub reject_outliers: bool,
    /// Keep fx/fy = 1.
    #[arg(long)]
    pub fix_aspect_ratio: bool,
    /// Keep the principal point at the image centre.
    #[arg(long)]
    pub fix_principal_point: bool,
    /// No tangential distortion (p1 = p2 = 0).
    #[arg(long)]
    pub zero_tangent_dist: bool,
    /// k3 = 0.
    #[arg(long)]
    pub fix_k3: bool,
    /// 8-coefficient rational model (k4, k5, k6).
    #[arg(long)]
    pub rational_model: bool,
    /// Fewest board corners for a view to be used.
    #[arg(long, default_value_t = 6)]
    pub min_corners: usize,
    /// Image files.
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
}

enum Target {
    Charuco(Box<CharucoDetector>),
    Chessboard {
        cols: usize,
        rows: usize,
        square: f64,
    },
}

fn parse_dims(s: &str) -> anyhow::Result<(usize, usize)> {
    let (a, b) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| anyhow::anyhow!("'{s}': expected COLSxROWS, e.g. 5x7"))?;
    let p = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|_| anyhow::anyhow!("'{s}': '{t}' is not a whole number"))
    };
    Ok((p(a)?, p(b)?))
}

fn parse_len(s: &str, what: &str) -> anyhow::Result<f64> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => anyhow::bail!("{what} '{s}' must be a positive number"),
    }
}

fn target(a: &Args) -> anyhow::Result<Target> {
    if let Some(spec) = &a.charuco {
        let parts: Vec<&str> = spec.split(':').collect();
        let [dims, sq, mk, dict] = parts[..] else {
            anyhow::bail!("--charuco '{spec}': expected COLSxROWS:SQUARE:MARKER:DICT");
        };
        let (c, r) = parse_dims(dims)?;
        let board = CharucoBoard::new(
            c,
            r,
            parse_len(sq, "square length")?,
            parse_len(mk, "marker length")?,
            Dictionary::resolve(dict)?,
            a.legacy_pattern,
        )?;
        return Ok(Target::Charuco(Box::new(CharucoDetector::new(
            board,
            DetectorParams::default(),
        )?)));
    }
    let spec = a.chessboard.as_deref().unwrap_or_default();
    let (dims, sq) = spec
        .split_once(':')
        .ok_or_else(|| anyhow::anyhow!("--chessboard '{spec}': expected COLSxROWS:SQUARE"))?;
    let (cols, rows) = parse_dims(dims)?;
    if cols < 2 || rows < 2 {
        anyhow::bail!("--chessboard '{spec}': need at least 2x2 inner corners");
    }
    Ok(Target::Chessboard {
        cols,
        rows,
        square: parse_len(sq, "square length")?,
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let t0 = Instant::now();
    let mut tgt = target(&args)?;
    let mut views: Vec<View> = Vec::new();
    let mut names: Vec<String> = Vec::new();
    let mut size: Option<(usize, usize)> = None;
    for path in &args.images {
        let name = path.display().to_string();
        let img = match load_gray(path) {
            Ok(i) => i,
            Err(e) => {
                eprintln!("{name}: skipped: {e:#}");
                continue;
            }
        };
        let (w, h) = (img.width(), img.height());
        if let Some(s) = size {
            if s != (w, h) {
                eprintln!(
                    "{name}: skipped: {w}x{h} differs from the first image's {}x{}",
                    s.0, s.1
                );
                continue;
            }
        }
        let view = img.view()?;
        let v = match &mut tgt {
            Target::Charuco(det) => {
                let found = det.detect(view);
                found.view(det.board())
            }
            Target::Chessboard { cols, rows, square } => match find_chessboard(&view, *cols, *rows)
            {
                Some(c) => View {
                    object: (0..c.len())
                        .map(|k| [(k % *cols) as f64 * *square, (k / *cols) as f64 * *square])
                        .collect(),
                    image: c.iter().map(|p| [p[0] as f64, p[1] as f64]).collect(),
                },
                None => View::default(),
            },
        };
        if v.object.len() < args.min_corners.max(4) {
            eprintln!("{name}: board not found ({} corners)", v.object.len());
            continue;
        }
        size = Some((w, h));
        views.push(v);
        names.push(name);
    }
    let Some((w, h)) = size else {
        anyhow::bail!("the board was not found in any image");
    };
    let flags = CalibFlags {
        fix_aspect_ratio: args.fix_aspect_ratio,
        fix_principal_point: args.fix_principal_point,
        zero_tangent_dist: args.zero_tangent_dist,
        fix_k3: args.fix_k3,
        rational_model: args.rational_model,
    };
    let mut cal = calibrate(&views, w as u32, h as u32, flags)?;
    let mut rejected = Vec::new();
    if args.reject_outliers {
        let out = outlier_views(&cal.per_view_rms);
        if !out.is_empty() && views.len() - out.len() >= 3 {
            for &i in out.iter().rev() {
                eprintln!(
                    "{}: rejected as outlier (rms {:.3} px)",
                    names[i], cal.per_view_rms[i]
                );
                rejected.push(names.remove(i));
                views.remove(i);
            }
            cal = calibrate(&views, w as u32, h as u32, flags)?;
        }
    }
    save_camera(&args.output, &cal.camera, CameraFileFormat::OpenCv)?;
    // cv::FileStorage readers ignore unknown keys; record the fit quality as OpenCV's sample does.
    let mut text = std::fs::read_to_string(&args.output)?;
    text += &format!("avg_reprojection_error: {}\n", cal.rms);
    std::fs::write(&args.output, text)
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", args.output.display()))?;
    let c = &cal.camera;
    let summary = serde_json::json!({
        "rms": cal.rms,
        "camera_matrix": [[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]],
        "dist_coeffs": c.dist_coeffs(),
        "image_size": [w, h],
        "images_used": names,
        "images_rejected": rejected,
        "per_view_rms": cal.per_view_rms,
        "std_dev": {"fx": cal.std_intrinsics[0], "fy": cal.std_intrinsics[1],
                    "cx": cal.std_intrinsics[2], "cy": cal.std_intrinsics[3],
                    "dist": &cal.std_intrinsics[4..4 + c.dist_coeffs().len()]},
        "iterations": cal.iterations,
        "seconds": t0.elapsed().as_secs_f64(),
    });
    println!("{summary}");
    Ok(ExitCode::SUCCESS)
}
