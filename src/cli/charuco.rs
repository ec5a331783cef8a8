//! `markerloc charuco`: a ChArUco board as PNG/JPEG (OpenCV's pixels) or SVG.

use markerloc::dictionary::Dictionary;
use markerloc::render::charuco::CharucoBoard;
use markerloc::render::{parse_wxh, Format};
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "\
Examples:
  markerloc charuco --dict DICT_4X4_50 --squares 5x7 --square-length 0.04 --marker-length 0.02 \\
      --size 600x800 --margin 20 -o board.png
      Same pixels as CharucoBoard((5,7), 0.04, 0.02, dict).generateImage((600,800), marginSize=20).
  markerloc charuco --dict 6x6_250 --squares 8x6 --square-length 30 --marker-length 22 \\
      --size 1600x1200 --margin 40 -o board.svg
      The same layout as vector rectangles (viewBox in output pixels).
  markerloc charuco --dict 5x5_1000 --squares 10x8 --square-length 1 --marker-length 0.7 \\
      --size 2000x1600 --legacy-pattern -o old.png
      Pre-4.6 OpenCV layout (differs only for an even number of rows).

Only the ratio marker-length / square-length matters for the image; keep the real printed
lengths for calibration. The board is fitted into the image keeping its aspect ratio and
centred, as OpenCV does. Markers use ids 0, 1, 2, … row by row over the white squares; the
top-left square is black (unless --legacy-pattern with an even row count).";

/// Draw a ChArUco calibration board.
#[derive(clap::Args, Debug)]
#[command(after_long_help = EXAMPLES)]
pub struct Args {
    /// Dictionary: an OpenCV name or a dictionary file (.json/.yml).
    #[arg(long)]
    pub dict: String,
    /// Squares as COLSxROWS (OpenCV's Size(squaresX, squaresY)), e.g. 5x7.
    #[arg(long, value_name = "COLSxROWS")]
    pub squares: String,
    /// Side of a chessboard square (any unit, e.g. metres).
    #[arg(long, value_name = "L")]
    pub square_length: f64,
    /// Side of a marker, same unit, smaller than the square.
    #[arg(long, value_name = "M")]
    pub marker_length: f64,
    /// Output image size as WIDTHxHEIGHT pixels, e.g. 600x800.
    #[arg(long, value_name = "WxH")]
    pub size: String,
    /// White margin in pixels on every side (OpenCV's marginSize).
    #[arg(long, default_value_t = 0, value_name = "PX")]
    pub margin: usize,
    /// Marker border width in cells (OpenCV's borderBits).
    #[arg(long, default_value_t = 1, value_name = "B")]
    pub border_bits: usize,
    /// OpenCV's setLegacyPattern(true): the pre-4.6 layout for boards with an even row count.
    #[arg(long)]
    pub legacy_pattern: bool,
    /// Output file: .png, .jpg/.jpeg, .pgm or .svg.
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let fmt = Format::from_path(
        &args.output,
        &[Format::Png, Format::Jpeg, Format::Pgm, Format::Svg],
    )?;
    let (cols, rows) = parse_wxh(&args.squares, "--squares")?;
    let (w, h) = parse_wxh(&args.size, "--size")?;
    let dict = Dictionary::resolve(&args.dict)?;
    let board = CharucoBoard::new(
        cols,
        rows,
        args.square_length,
        args.marker_length,
        dict,
        args.legacy_pattern,
    )?;
    let layout = board.layout(w, h, args.margin, args.border_bits)?;
    if fmt == Format::Svg {
        let title = format!(
            "ChArUco {cols}x{rows} {} square {} marker {} legacy {}",
            board.dict.name, args.square_length, args.marker_length, args.legacy_pattern
        );
        let text = layout.to_svg(&w.to_string(), &h.to_string(), &title);
        super::marker::write(&args.output, text.as_bytes())?;
    } else {
        markerloc::image::io::save_gray(&layout.render(), &args.output)?;
    }
    let marker_px = layout.markers.first().map(|m| m.size).unwrap_or(0);
    let info = serde_json::json!({
        "file": args.output.display().to_string(),
        "dict": board.dict.name,
        "squares": [cols, rows],
        "size": [w, h],
        "markers": layout.markers.len(),
        "marker_px": marker_px,
        "chessboard_corners": board.chessboard_corners().len(),
        "legacy_pattern": args.legacy_pattern,
    });
    println!("{info}");
    Ok(ExitCode::SUCCESS)
}
