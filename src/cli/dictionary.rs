//! `markerloc dictionary`: generate a custom dictionary with a large minimum distance.

use markerloc::dictionary::generate::{generate, GenerateOptions};
use std::path::PathBuf;
use std::process::ExitCode;

const EXAMPLES: &str = "\
Examples:
  markerloc dictionary --marker-size 4 --count 8 --seed 1 -o small4x4.json
      8 markers of 4x4 bits; fewer markers than DICT_4X4_50 allows a larger minimum distance,
      hence more correctable bit errors.
  markerloc dictionary --marker-size 6 --count 30 --seed 7 --max-iterations 50000 -o d6.json
  markerloc marker --dict small4x4.json --id 3 --size 200 -o m3.png
      Every command that takes --dict accepts the generated file.

The minimum distance is over all pairs of markers in all four rotations and each marker
against its own rotations; max_correction_bits = (min_distance - 1) / 2. The same seed gives
the same dictionary on every machine. Prints a JSON summary line.";

/// Generate a custom marker dictionary (JSON).
#[derive(clap::Args, Debug)]
#[command(after_long_help = EXAMPLES)]
pub struct Args {
    /// Data cells per side (3..8).
    #[arg(long, value_name = "N")]
    pub marker_size: usize,
    /// Number of markers.
    #[arg(long, value_name = "K")]
    pub count: usize,
    /// PRNG seed (results are deterministic for a seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Local-search iterations after the greedy pass (more = larger distance, slower).
    #[arg(long, default_value_t = 20_000, value_name = "N")]
    pub max_iterations: usize,
    /// Failed candidates in a row before the greedy pass lowers its target distance.
    #[arg(long, default_value_t = 5_000, value_name = "N")]
    pub patience: usize,
    /// Name stored in the file (default custom_NxN_K_sSEED).
    #[arg(long)]
    pub name: Option<String>,
    /// Output file (.json).
    #[arg(short, long, value_name = "FILE")]
    pub output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let ext = args
        .output
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("");
    if !ext.eq_ignore_ascii_case("json") {
        anyhow::bail!(
            "{}: the dictionary is written as JSON; use a .json file name",
            args.output.display()
        );
    }
    let n = args.marker_size;
    let name = args
        .name
        .clone()
        .unwrap_or_else(|| format!("custom_{n}x{n}_{}_s{}", args.count, args.seed));
    let d = generate(&GenerateOptions {
        marker_size: n,
        count: args.count,
        seed: args.seed,
        patience: args.patience,
        improve_iterations: args.max_iterations,
        name,
    })?;
    let file = d.to_file();
    let text = serde_json::to_string_pretty(&file)?;
    super::marker::write(&args.output, text.as_bytes())?;
    let min_distance = d.min_distance();
    let line = serde_json::json!({
        "file": args.output.display().to_string(),
        "name": d.name,
        "marker_size": n,
        "count": d.len(),
        "min_distance": min_distance,
        "max_correction_bits": d.max_correction_bits,
        "seed": args.seed,
    });
    println!("{line}");
    Ok(ExitCode::SUCCESS)
}
