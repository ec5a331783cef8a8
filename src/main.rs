//! The `markerloc` command line: parses arguments and hands over to `cli::<command>::run`.

mod cli;

use clap::{Parser, Subcommand};

/// Where is the robot? Localisation from a single camera and printed ArUco markers.
///
/// All results are JSON Lines on stdout (one object per line); diagnostics go to stderr.
/// Pixel convention: OpenCV's (the centre of the top-left pixel is (0,0)).
#[derive(Parser)]
#[command(name = "markerloc", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the predefined dictionaries (OpenCV's names) with their sizes.
    Dictionaries,
    /// Render synthetic marker scenes with exact ground truth (tests, evaluation, demos).
    Synth(Box<cli::synth::Args>),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Dictionaries => cli::dictionaries::run(),
        Command::Synth(args) => cli::synth::run(*args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("markerloc: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
