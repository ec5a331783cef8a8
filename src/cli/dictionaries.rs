//! `markerloc dictionaries`: what `--dict` accepts.

use markerloc::dictionary::{predefined_names, Dictionary};
use std::process::ExitCode;

pub fn run() -> anyhow::Result<ExitCode> {
    for name in predefined_names() {
        let d = Dictionary::predefined(name)?;
        let line = serde_json::json!({
            "name": d.name,
            "marker_size": d.marker_size,
            "count": d.len(),
            "max_correction_bits": d.max_correction_bits,
        });
        println!("{line}");
    }
    Ok(ExitCode::SUCCESS)
}
