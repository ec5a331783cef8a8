//! `markerloc sheet`: a printable page of markers of an exact size, with labels.

use markerloc::dictionary::Dictionary;
use markerloc::render::sheet::{numbered_path, parse_ids, Paper, SheetLayout, SheetSpec};
use markerloc::render::Format;
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "\
Examples:
  markerloc sheet --dict DICT_4X4_50 --ids 0-11 --marker-mm 50 -o markers.pdf
      A4 PDF (more pages if needed); each marker is 50 mm when printed at 100% / actual size.
  markerloc sheet --dict 6x6_250 --ids 3,5,9-12 --marker-mm 80 --paper letter -o m.svg
  markerloc sheet --dict DICT_4X4_50 --ids 0-3 --marker-mm 40 --dpi 600 -o m.png
      PNG at 600 dpi: a 40 mm marker is round(40 / 25.4 * 600) = 945 px.

Paper: a4 (default), a3, a5, letter, legal, or WIDTHxHEIGHTmm such as 300x400mm.
Markers that do not fit on one page continue on the next: one multi-page PDF, or numbered
files for SVG/PNG (m.svg -> m-1.svg, m-2.svg, ...). Markers are spaced at least two cells
(and 5 mm) apart so each keeps a white quiet zone. Each marker is labelled with its
dictionary, id and size. Print with scaling off, then measure one marker to check.
Prints one JSON line per written file.";

/// Lay out markers on printable pages.
#[derive(clap::Args, Debug)]
#[command(after_long_help = EXAMPLES)]
pub struct Args {
    /// Dictionary: an OpenCV name or a dictionary file (.json/.yml).
    #[arg(long)]
    pub dict: String,
    /// Ids to print: ranges and lists, e.g. 0-11 or 3,5,9-12.
    #[arg(long)]
    pub ids: String,
    /// Marker side in millimetres (outer edge of the black border).
    #[arg(long, value_name = "MM")]
    pub marker_mm: f64,
    /// Paper: a4, a3, a5, letter, legal or WIDTHxHEIGHTmm.
    #[arg(long, default_value = "a4")]
    pub paper: String,
    /// Marker border width in cells.
    #[arg(long, default_value_t = 1, value_name = "B")]
    pub border_bits: usize,
    /// Page margin in millimetres (printers cannot print to the edge).
    #[arg(long, default_value_t = 10.0, value_name = "MM")]
    pub margin_mm: f64,
    /// Resolution for PNG output.
    #[arg(long, default_value_t = 300.0)]
    pub dpi: f64,
    /// Output file: .svg, .pdf or .png.
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let fmt = Format::from_path(&args.output, &[Format::Svg, Format::Pdf, Format::Png])?;
    let dict = Dictionary::resolve(&args.dict)?;
    let ids = parse_ids(&args.ids, &dict)?;
    let paper = Paper::parse(&args.paper)?;
    let layout = SheetLayout::new(SheetSpec {
        dict,
        ids,
        marker_mm: args.marker_mm,
        paper,
        border_bits: args.border_bits,
        margin_mm: args.margin_mm,
    })?;
    let pages = layout.pages.len();
    let report = |file: &std::path::Path, page: Option<usize>, ids: Vec<usize>| {
        let line = serde_json::json!({
            "file": file.display().to_string(),
            "page": page.map(|p| p + 1),
            "pages": pages,
            "dict": layout.spec.dict.name,
            "ids": ids,
            "marker_mm": layout.spec.marker_mm,
            "paper_mm": [layout.spec.paper.width_mm, layout.spec.paper.height_mm],
        });
        println!("{line}");
    };
    let page_ids = |p: usize| {
        layout.pages[p]
            .iter()
            .map(|m| m.cells.id)
            .collect::<Vec<_>>()
    };
    match fmt {
        Format::Pdf => {
            super::marker::write(&args.output, &layout.pdf())?;
            report(&args.output, None, layout.spec.ids.clone());
        }
        Format::Svg => {
            for p in 0..pages {
                let path = numbered_path(&args.output, p, pages);
                super::marker::write(&path, layout.page_svg(p).as_bytes())?;
                report(&path, Some(p), page_ids(p));
            }
        }
        _ => {
            for p in 0..pages {
                let path = numbered_path(&args.output, p, pages);
                let img = layout.page_png(p, args.dpi)?;
                markerloc::image::io::save_gray(&img, &path)?;
                report(&path, Some(p), page_ids(p));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
