//! One file per subcommand: each has an `Args` (clap) and a `run` returning the exit code.

pub mod charuco;
pub mod dictionaries;
pub mod dictionary;
pub mod marker;
pub mod sheet;
pub mod synth;
