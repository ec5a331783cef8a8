//! `markerloc marker`: one marker as PNG/JPEG (OpenCV's pixels) or SVG.

use markerloc::dictionary::Dictionary;
use markerloc::render::marker::MarkerCells;
use markerloc::render::{svg, Format};
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "\
Examples:
  markerloc marker --dict DICT_4X4_50 --id 7 --size 200 -o m7.png
      200x200 PNG, pixel for pixel what cv::aruco::generateImageMarker(dict, 7, 200, img, 1) gives.
  markerloc marker --dict 6x6_250 --id 42 --size 300 --border-bits 2 -o m42.jpg
  markerloc marker --dict DICT_4X4_50 --id 7 --size-mm 50 -o m7.svg
      Vector marker exactly 50 mm wide when printed at 100%.
  markerloc marker --dict my.json --id 3 --size 120 -o custom.png
      A custom dictionary written by `markerloc dictionary`.

The marker has marker_size + 2*border_bits cells per side (4x4 with border 1: 6 cells).
For PNG/JPEG, sizes that are not a multiple of the cell count give cells that differ by one
pixel, exactly as OpenCV's nearest-neighbour resize does. Prints one JSON line describing the
file.";

/// Draw one marker.
#[derive(clap::Args, Debug)]
#[command(after_long_help = EXAMPLES)]
pub struct Args {
    /// Dictionary: an OpenCV name (DICT_4X4_50, 6x6_250, APRILTAG_36h11, …; see
    /// `markerloc dictionaries`) or a dictionary file (.json from `markerloc dictionary`, OpenCV .yml).
    #[arg(long)]
    pub dict: String,
    /// Marker id within the dictionary (0-based).
    #[arg(long)]
    pub id: usize,
    /// Side in pixels. Required for PNG/JPEG; for SVG it sets width/height in px unless
    /// --size-mm is given.
    #[arg(long, value_name = "PX")]
    pub size: Option<usize>,
    /// SVG only: side in millimetres (width/height="..mm").
    #[arg(long, value_name = "MM")]
    pub size_mm: Option<f64>,
    /// Width of the black border in cells (OpenCV's borderBits; 1 is standard).
    #[arg(long, default_value_t = 1, value_name = "B")]
    pub border_bits: usize,
    /// Output file: .png, .jpg/.jpeg, .pgm or .svg.
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let fmt = Format::from_path(
        &args.output,
        &[Format::Png, Format::Jpeg, Format::Pgm, Format::Svg],
    )?;
    let dict = Dictionary::resolve(&args.dict)?;
    let cells = MarkerCells::new(&dict, args.id, args.border_bits)?;
    let mut info = serde_json::json!({
        "file": args.output.display().to_string(),
        "dict": dict.name,
        "id": args.id,
        "border_bits": args.border_bits,
        "cells": cells.side,
    });
    if fmt == Format::Svg {
        let width = match (args.size_mm, args.size) {
            (Some(mm), _) => {
                if !(mm.is_finite() && mm > 0.0 && mm <= 10_000.0) {
                    anyhow::bail!(
                        "--size-mm must be a positive number of millimetres up to 10000 (got {mm})"
                    );
                }
                info["size_mm"] = serde_json::json!(mm);
                format!("{}mm", svg::num(mm))
            }
            (None, Some(px)) => {
                markerloc::render::marker::check_px(px, cells.side)?;
                info["size_px"] = serde_json::json!(px);
                px.to_string()
            }
            (None, None) => anyhow::bail!("SVG output needs --size PX or --size-mm MM"),
        };
        let text = markerloc::render::marker::marker_svg(&cells, &width, &dict.name);
        write(&args.output, text.as_bytes())?;
    } else {
        if args.size_mm.is_some() {
            anyhow::bail!(
                "--size-mm applies to SVG only; give --size PX for {}",
                args.output.display()
            );
        }
        let px = args
            .size
            .ok_or_else(|| anyhow::anyhow!("--size PX is required for raster output"))?;
        let img = cells.render(px)?;
        markerloc::image::io::save_gray(&img, &args.output)?;
        info["size_px"] = serde_json::json!(px);
    }
    println!("{info}");
    Ok(ExitCode::SUCCESS)
}

pub(crate) fn write(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    std::fs::write(path, bytes)
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))
}
