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
    /// Skip subpixel corner refinement (faster, less accurate).
    #[arg(long)]
    pub no_refine: bool,
}

/// Build a detector from the arguments, resolving every dictionary.
pub fn build_detector(a: &DetectorArgs) -> anyhow::Result<Detector> {
    let dicts = a
        .dict
        .iter()
        .map(|d| Dictionary::resolve(d))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut p = DetectorParams::default();
    p.threads = a.threads.max(1);
    p.detect_inverted_marker = a.inverted;
    if let Some(r) = a.error_correction_rate {
        p.error_correction_rate = r;
    }
    if a.no_refine {
        p.corner_refinement = markerloc::detect::CornerRefinement::None;
    }
    Detector::new(dicts, p)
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
        let cy = pts.iter().map(|p| p[1]).sum::<f64>() / 4.0;
        let label = if dicts.len() > 1 {
            format!("{}:{}", dict_short(&dicts[m.dict].name), m.id)
        } else {
            m.id.to_string()
        };
        let s = scale as usize * 2;
        let w = Canvas::text_width(&label, s) as f64;
        let (tx, ty) = (cx - w / 2.0, cy - 3.5 * s as f64);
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
