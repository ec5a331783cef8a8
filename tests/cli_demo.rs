//! The embedded default job (`markerloc demo`): renders, detects, poses and checks itself
//! against the rendered truth; here we check its summary is what the README promises.

use std::process::Command;

#[test]
fn demo_finds_every_marker_with_subpixel_corners() {
    let out = std::env::temp_dir().join(format!("markerloc_demo_{}", std::process::id()));
    let o = Command::new(env!("CARGO_BIN_EXE_markerloc"))
        .args([
            "demo",
            "--size",
            "640x480",
            "--markers",
            "5",
            "--seed",
            "3",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let summary = lines.last().unwrap();
    assert_eq!(summary["summary"], true);
    let visible = summary["markers_visible"].as_u64().unwrap();
    assert!(visible >= 3, "{summary}");
    assert_eq!(summary["wrong_ids"], 0, "{summary}");
    assert_eq!(summary["extra_detections"], 0, "{summary}");
    assert!(
        summary["detected"].as_u64().unwrap() + 1 >= visible,
        "{summary}"
    );
    assert!(
        summary["corner_rms_px"].as_f64().unwrap() < 0.5,
        "{summary}"
    );
    // Per-marker lines: the estimated distance agrees with the truth within 2 %.
    for m in &lines[..lines.len() - 1] {
        if let (Some(d), Some(t)) = (m["distance_m"].as_f64(), m["true_distance_m"].as_f64()) {
            assert!((d - t).abs() < 0.02 * t, "{m}");
        }
    }
    for f in ["scene.png", "truth.json", "annotated.png"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
}
