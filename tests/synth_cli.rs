//! `markerloc synth` end to end: files, index, determinism, marker-free sets, help.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_markerloc"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("markerloc_synth_cli_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(args: &[&str], out: &Path) -> serde_json::Value {
    let o = bin()
        .arg("synth")
        .args(args)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn writes_images_truth_and_index_deterministically() {
    let (a, b, c) = (tmp("a"), tmp("b"), tmp("c"));
    let args = [
        "--count",
        "3",
        "--markers",
        "3",
        "--size",
        "320x240",
        "--seed",
        "11",
        "--min-px",
        "20",
        "--max-px",
        "80",
        "--noise",
        "0..3",
        "--blur",
        "0.5",
    ];
    let summary = run(&args, &a);
    assert_eq!(summary["images"], 3);
    run(&args, &b);
    let mut other = args;
    other[7] = "12";
    run(&other, &c);
    let index = std::fs::read_to_string(a.join("truth.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = index
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    let mut total = 0;
    for (k, t) in lines.iter().enumerate() {
        let name = format!("scene_{k:04}.png");
        assert_eq!(t["image"], name.as_str());
        let img = markerloc::image::io::load_gray(&a.join(&name)).unwrap();
        assert_eq!((img.width(), img.height()), (320, 240));
        let per_image: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(a.join(format!("scene_{k:04}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(&per_image, t);
        for m in t["markers"].as_array().unwrap() {
            let s = m["side_px"].as_f64().unwrap();
            assert!((19.9..=80.5).contains(&s), "side {s}");
            total += 1;
        }
        assert_eq!(
            std::fs::read(a.join(&name)).unwrap(),
            std::fs::read(b.join(&name)).unwrap(),
            "{name} differs between identical runs"
        );
        assert_ne!(
            std::fs::read(a.join(&name)).unwrap(),
            std::fs::read(c.join(&name)).unwrap(),
            "{name} same for different seeds"
        );
    }
    assert_eq!(summary["markers"], total);
    assert_eq!(
        index,
        std::fs::read_to_string(b.join("truth.jsonl")).unwrap()
    );
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn no_markers_gives_marker_free_images() {
    let d = tmp("free");
    run(
        &[
            "--count",
            "2",
            "--no-markers",
            "--clutter",
            "1",
            "--size",
            "200x150",
        ],
        &d,
    );
    let index = std::fs::read_to_string(d.join("truth.jsonl")).unwrap();
    assert_eq!(index.lines().count(), 2);
    for l in index.lines() {
        let t: serde_json::Value = serde_json::from_str(l).unwrap();
        assert!(t["markers"].as_array().unwrap().is_empty());
    }
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn help_has_examples_and_bad_arguments_fail_cleanly() {
    let o = bin().args(["synth", "--help"]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && text.contains("Examples:") && text.contains("--no-markers"));
    let d = tmp("bad");
    for bad in [
        &["--size", "10"][..],
        &["--blur", "2..1"],
        &["--dict", "DICT_NOPE"],
        &["--min-px", "50", "--max-px", "10"],
        &["--background", "/nonexistent/dir"],
    ] {
        let o = bin()
            .arg("synth")
            .args(bad)
            .arg("-o")
            .arg(&d)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{bad:?} should fail");
        assert!(
            !String::from_utf8_lossy(&o.stderr).contains("panicked"),
            "{bad:?} panicked"
        );
    }
    let _ = std::fs::remove_dir_all(d);
}
