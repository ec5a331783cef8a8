//! Arguments and helpers shared by the commands that detect markers.

use markerloc::detect::{Detector, DetectorParams, Marker};
use markerloc::dictionary::Dictionary;
use markerloc::image::draw::{Canvas, GREEN, RED, YELLOW};
use markerloc::image::ImageView;

/// How markers are detected (shared by detect, bench, pose, locate).
#[derive(clap::Args, Debug, Clone)]
pub struct DetectorArgs {
    /// Dictionary: an OpenCV name (DICT_4X4_50 … DICT_ARUCO_MIP_36h12, case-insensitive, DICT_
    /// optional), a file written by `markerloc dictionary` (.json) or OpenCV's YAML; several
    /// separated by commas are searched in one pass.
    #[arg(long, value_name = "D[,D…]", value_delimiter = ',', required = true)]
    pub dict: Vec<String>,
    /// Worker threads for one image (1 = deterministic single core; results are identical).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub threads: usize,
    /// Also find inverted markers (white border on black).
    #[arg(long)]
    pub inverted: bool,
    /// Fraction of the dictionary's correction capability to use (0..1). The default is safe
    /// on cluttered scenes; OpenCV's 0.6 gives false ids.
    #[arg(long, value_name = "RATE")]
    pub error_correction_rate: Option<f64>,
    /// Adaptive-threshold window sizes MIN,MAX,STEP in pixels (OpenCV's
    /// adaptiveThreshWinSizeMin/Max/Step; default 5,21,16: the windows 5 and 21); fewer windows
    /// are faster, more find more markers. 5,25,10 finds slightly more on real photos for 1.2x
    /// the time; OpenCV's 3,23,10 with --half-resolution-min-window 17 a few more markers under
    /// 30 px for about 1.5x the time.
    #[arg(long, value_name = "MIN,MAX,STEP", value_parser = parse_windows)]
    pub thresh_windows: Option<(usize, usize, usize)>,
    /// A pixel is a candidate border pixel when it is at least this much darker than the mean of
    /// its window (OpenCV's adaptiveThreshConstant, default 7); higher ignores faint texture.
    #[arg(long, value_name = "GREY")]
    pub thresh_constant: Option<f64>,
    /// Lower the threshold constant where the local contrast is low: RATE × the grey-level range
    /// of the 2×2 block means around each pixel (about its window), clamped to
    /// MIN..--thresh-constant, except where that range is below FLAT levels (noise), which keep
    /// --thresh-constant (default 0.05,2,15: faint prints and shadowed markers; RATE 0 = off).
    #[arg(long, value_name = "RATE,MIN,FLAT", value_parser = parse_triple)]
    pub thresh_contrast: Option<(f64, f64, f64)>,
    /// Read candidates that fail against one threshold again against local black/white
    /// levels (border and quiet zone), for shadow edges and glare across a marker; each data
    /// cell must clear its local threshold by this fraction of the half-contrast (0 = off).
    #[arg(long, value_name = "CLEARANCE")]
    pub local_levels: Option<f64>,
    /// Threshold windows at least this wide (px) search on the half-resolution frame (default
    /// 15; faster, but too small a value loses small markers).
    #[arg(long, value_name = "PX")]
    pub half_resolution_min_window: Option<usize>,
    /// Reject decoded candidates whose cells separate less cleanly than this (0..1, the
    /// "confidence" of each marker in the output).
    #[arg(long, value_name = "C")]
    pub min_confidence: Option<f64>,
    /// Weight of the sharpened second reading of small candidates whose cells decoded to
    /// nothing (AprilTag 3's decode_sharpening; default 0.25, 0 = off: one plain reading).
    #[arg(long, value_name = "K")]
    pub decode_sharpening: Option<f64>,
    /// Smallest marker side to find in pixels (default: OpenCV's limit, 0.03/4 of the larger
    /// image side); a smaller value keeps the search of large images at finer levels (slower).
    #[arg(long, value_name = "PX")]
    pub min_marker_px: Option<f64>,
    /// The candidate search runs on the coarsest pyramid level at which the smallest marker
    /// wanted is still this wide in level pixels (default 12).
    #[arg(long, value_name = "PX")]
    pub search_marker_px: Option<f64>,
    /// Skip subpixel corner refinement (faster, less accurate).
    #[arg(long)]
    pub no_refine: bool,
    /// Gamma the images were stored with, for reading edges in light (1..3): 1 reads stored
    /// values as light (default; linear images), 2.2 for cameras with an sRGB-like curve,
    /// whose blurred edges otherwise put the corners inside the marker (distances too long).
    #[arg(long, value_name = "GAMMA")]
    pub edge_gamma: Option<f64>,
    /// Keep the corners where the edges were located: do not undo the edge bias measured on
    /// each marker's own cells (blur + gamma or ink spread; on by default).
    #[arg(long)]
    pub no_edge_ruler: bool,
    /// Fit a blurred-grid model to markers whose cells are too small for the ruler (under
    /// 4 px): unbiased corners of far markers on gamma-encoded cameras, at +15–30 % detection
    /// time (off by default).
    #[arg(long)]
    pub edge_model: bool,
    /// OpenCV's candidate quads: exactly four polygon vertices, the contour point count as the
    /// size limit, corners at the vertices (the default also reduces 5–6 vertex polygons to
    /// their four straightest sides, measures the size on the sides, and puts the corners where
    /// lines fitted to the sides cross).
    #[arg(long)]
    pub opencv_quads: bool,
}

/// Build a detector from the arguments, resolving every dictionary.
pub fn build_detector(a: &DetectorArgs) -> anyhow::Result<Detector> {
    let dicts = a
        .dict
        .iter()
        .map(|d| Dictionary::resolve(d))
        .collect::<markerloc::Result<Vec<_>>>()?;
    let mut p = DetectorParams {
        threads: a.threads.max(1),
        detect_inverted_marker: a.inverted,
        ..DetectorParams::default()
    };
    if let Some(r) = a.error_correction_rate {
        p.error_correction_rate = r;
    }
    if let Some((lo, hi, step)) = a.thresh_windows {
        p.adaptive_thresh_win_size_min = lo;
        p.adaptive_thresh_win_size_max = hi;
        p.adaptive_thresh_win_size_step = step;
    }
    if let Some(c) = a.thresh_constant {
        p.adaptive_thresh_constant = c;
    }
    if let Some((rate, min, flat)) = a.thresh_contrast {
        p.adaptive_thresh_contrast_rate = rate;
        p.adaptive_thresh_constant_min = min;
        p.adaptive_thresh_flat_range = flat;
    }
    if let Some(v) = a.local_levels {
        p.local_levels_min_clearance = v;
    }
    if let Some(v) = a.half_resolution_min_window {
        p.half_resolution_min_window = v;
    }
    if let Some(c) = a.min_confidence {
        p.min_confidence = c;
    }
    if let Some(v) = a.min_marker_px {
        p.min_marker_px = v;
    }
    if let Some(v) = a.search_marker_px {
        p.search_marker_px = v;
    }
    if let Some(k) = a.decode_sharpening {
        p.decode_sharpening = k;
    }
    if let Some(g) = a.edge_gamma {
        p.edge_gamma = g;
    }
    if a.opencv_quads {
        p.quad_max_vertices = 0;
        p.min_size_by_side = false;
        p.quad_line_corners = false;
        p.quad_hull_solidity = 0.0;
    }
    if a.no_edge_ruler {
        p.edge_ruler = false;
    }
    if a.edge_model {
        p.edge_model = true;
    }
    if a.no_refine {
        p.corner_refinement = markerloc::detect::CornerRefinement::None;
    }
    Ok(Detector::new(dicts, p)?)
}

/// Draw each marker's outline, its first corner and its id, as the seeds' figures do.
pub fn annotate(img: &ImageView, markers: &[Marker], dicts: &[Dictionary]) -> Canvas {
    let mut c = Canvas::from_gray(img);
    let scale = ((img.width().max(img.height()) as f64) / 640.0)
        .ceil()
        .max(1.0);
    for m in markers {
        let pts: Vec<[f64; 2]> = m
            .corners
            .iter()
            .map(|p| [p[0] as f64, p[1] as f64])
            .collect();
        c.polygon(&pts, 1.5 * scale, GREEN);
        c.dot(pts[0][0], pts[0][1], 3.0 * scale, RED);
        let cx = pts.iter().map(|p| p[0]).sum::<f64>() / 4.0;
        let label = if dicts.len() > 1 {
            format!("{}:{}", dict_short(&dicts[m.dict].name), m.id)
        } else {
            m.id.to_string()
        };
        let s = scale as usize * 2;
        let w = Canvas::text_width(&label, s) as f64;
        // Above the marker, so the marker (and any axes drawn on it) stays visible.
        let top = pts.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let (tx, ty) = (cx - w / 2.0, (top - 9.0 * s as f64).max(s as f64));
        c.fill_rect(
            tx - s as f64,
            ty - s as f64,
            w + s as f64,
            9.0 * s as f64,
            [0, 0, 0],
        );
        c.text(tx, ty, &label, s, YELLOW);
    }
    c
}

fn dict_short(name: &str) -> String {
    name.strip_prefix("DICT_").unwrap_or(name).to_string()
}

fn parse_windows(s: &str) -> Result<(usize, usize, usize), String> {
    let v: Vec<usize> = s
        .split(',')
        .map(|x| x.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("expected MIN,MAX,STEP (three integers), got '{s}'"))?;
    match v[..] {
        [lo, hi, step] => Ok((lo, hi, step)),
        _ => Err(format!("expected MIN,MAX,STEP (three integers), got '{s}'")),
    }
}

/// Print the contract's per-image error line: {"image": PATH, "error": "..."}.
pub fn report_image_error(path: &std::path::Path, e: impl std::fmt::Display) {
    println!(
        "{}",
        serde_json::json!({"image": path.display().to_string(), "error": e.to_string()})
    );
}

/// How image files are read (shared by the commands that read photos).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ImageArgs {
    /// Keep the stored pixel order of JPEG/PNG files: by default a photo is turned upright by
    /// its EXIF orientation, as OpenCV's imread does, and the output says "orientation" (the
    /// EXIF value, 2–8) when it was turned.
    #[arg(long)]
    pub no_exif: bool,
}

impl ImageArgs {
    /// Load `path` as grey as these arguments ask.
    pub fn load(&self, path: &std::path::Path) -> anyhow::Result<markerloc::image::io::Loaded> {
        Ok(markerloc::image::io::load_gray_with(path, !self.no_exif)?)
    }
}

/// Load an image as grey, or print its error line and return None (the caller marks failure
/// and goes on with the next image).
pub fn load_or_report(
    path: &std::path::Path,
    args: &ImageArgs,
) -> Option<markerloc::image::io::Loaded> {
    match args.load(path) {
        Ok(i) => Some(i),
        Err(e) => {
            report_image_error(path, format!("{e:#}"));
            None
        }
    }
}

/// Add `"orientation"` to an image's output line when EXIF turned the image.
pub fn note_orientation(line: &mut serde_json::Value, loaded: Option<u8>) {
    if let Some(o) = loaded {
        line["orientation"] = o.into();
    }
}

/// `--length`: a marker side, checked as every command checks it (`plan::check_length`), when the
/// arguments are parsed.
pub fn parse_length(s: &str) -> Result<f64, String> {
    let l = s.trim().parse::<f64>().map_err(|e| format!("'{s}': {e}"))?;
    markerloc::plan::check_length(l).map_err(|e| e.to_string())
}

/// The head of the per-image loop of the commands that need the camera: the image loaded as
/// grey and the calibration adapted to its size — or the image's error line and None (the caller
/// marks failure and goes on with the next image).
pub fn load_with_camera(
    path: &std::path::Path,
    args: &ImageArgs,
    calib: &markerloc::geometry::Camera,
    calib_path: &std::path::Path,
) -> Option<(markerloc::image::io::Loaded, markerloc::geometry::Camera)> {
    let loaded = load_or_report(path, args)?;
    let camera = camera_or_report(calib, calib_path, &loaded.image, path)?;
    Some((loaded, camera))
}

/// The calibration adapted to this image's size (scaled, or refused with the file named), or
/// the image's error line and None.
pub fn camera_or_report(
    calib: &markerloc::geometry::Camera,
    calib_path: &std::path::Path,
    img: &markerloc::image::GrayImage,
    path: &std::path::Path,
) -> Option<markerloc::geometry::Camera> {
    match calib.for_image(img.width() as u32, img.height() as u32) {
        Ok(c) => Some(c),
        Err(e) => {
            report_image_error(path, format!("{}: {e}", calib_path.display()));
            None
        }
    }
}

fn parse_triple(s: &str) -> Result<(f64, f64, f64), String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|e| format!("'{v}': {e}")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [a, b, c] => Ok((a, b, c)),
        _ => Err(format!("expected RATE,MIN,FLAT, got '{s}'")),
    }
}
