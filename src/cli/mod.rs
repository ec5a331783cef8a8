//! One file per subcommand: each has an `Args` (clap) and a `run` returning the exit code.

pub mod dictionaries;
pub mod synth;
