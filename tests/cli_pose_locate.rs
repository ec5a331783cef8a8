//! `markerloc pose` and `locate` end to end on rendered scenes with exact truth: the printed
//! rvec/tvec, camera position (−Rᵀt) and distance match the scene, and bad input is a clear error.

use std::path::PathBuf;
use std::process::Command;

const CAMERA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/data/cameras/creative_live_cam_sync_hd_640x480.yml"
);

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_markerloc"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("markerloc_cli_pose_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Render one 640x480 scene through the webcam calibration (with its distortion) with one
/// 0.1 m marker at a known pose; returns the image path and the truth.
fn scene(dir: &PathBuf, place: &str) -> (PathBuf, serde_json::Value) {
    let o = bin()
        .args([
            "synth",
            "--count",
            "1",
            "--size",
            "640x480",
            "--camera",
            CAMERA,
            "--length-m",
            "0.1",
        ])
        .args(["--place", place, "--clutter", "0.3", "-o"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scene_0000.json")).unwrap())
            .unwrap();
    (dir.join("scene_0000.png"), truth)
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    [
        a[0].as_f64().unwrap(),
        a[1].as_f64().unwrap(),
        a[2].as_f64().unwrap(),
    ]
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

#[test]
fn pose_matches_rendered_truth() {
    let dir = tmp("pose");
    // Marker 7 facing the camera (a half turn about x), tilted a further ~25°, 0.45 m ahead, a little off-centre.
    let (img, truth) = scene(&dir, "7,3.5779,0.175,0.05,0.03,-0.02,0.45");
    let draw = dir.join("axes.png");
    let o = bin()
        .args([
            "pose",
            "--camera",
            CAMERA,
            "--dict",
            "DICT_4X4_50",
            "--length",
            "0.1",
            "--draw",
        ])
        .arg(&draw)
        .arg(&img)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let markers = out["markers"].as_array().unwrap();
    assert_eq!(markers.len(), 1, "{out}");
    let m = &markers[0];
    assert_eq!(m["id"], 7);
    let t_true = vec3(&truth["markers"][0]["tvec"]);
    let t = vec3(&m["tvec"]);
    let err = norm([t[0] - t_true[0], t[1] - t_true[1], t[2] - t_true[2]]);
    assert!(err < 0.003 * norm(t_true), "tvec {t:?} vs truth {t_true:?}");
    assert!((m["distance"].as_f64().unwrap() - norm(t_true)).abs() < 0.002);
    // camera_in_marker = −Rᵀt: its length is the distance, and it is in front of the marker.
    let c = vec3(&m["camera_in_marker"]);
    assert!((norm(c) - m["distance"].as_f64().unwrap()).abs() < 1e-9);
    assert!(c[2] > 0.0, "camera must be on the printed side: {c:?}");
    assert!(m["reproj_px"].as_f64().unwrap() < 0.5);
    assert_eq!(m["flagged"], false);
    assert!(draw.exists());
}

#[test]
fn locate_gives_robot_pose_with_offset() {
    let dir = tmp("locate");
    // Frontal marker (a half turn about x faces it to the camera) 0.6 m straight ahead.
    let (img, truth) = scene(&dir, "3,3.14159265,0,0,0,0,0.6");
    let run = |offset: &str| -> serde_json::Value {
        let o = bin()
            .args([
                "locate", "--camera", CAMERA, "--dict", "4x4_50", "--length", "0.1",
            ])
            .args(["--robot-offset", offset])
            .arg(&img)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let d_true = norm(vec3(&truth["markers"][0]["tvec"]));
    let a = run("0,0,0");
    let m = &a["markers"][0];
    assert_eq!(m["id"], 3);
    assert!(
        (m["distance"].as_f64().unwrap() - d_true).abs() < 0.002,
        "{a}"
    );
    // Facing the wall marker squarely: planar x = distance out from the wall, heading 180°.
    let planar = &m["planar"];
    assert!(
        (planar["x"].as_f64().unwrap() - d_true).abs() < 0.003,
        "{planar}"
    );
    assert!(
        (planar["heading_deg"].as_f64().unwrap().abs() - 180.0).abs() < 1.0,
        "{planar}"
    );
    // The camera sits 0.2 m ahead of the robot centre: the robot is 0.2 m farther from the wall.
    let b = run("0.2,0,0");
    let px = b["markers"][0]["planar"]["x"].as_f64().unwrap();
    assert!((px - (d_true + 0.2)).abs() < 0.004, "{b}");
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = tmp("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let bogus = dir.join("cam.yml");
    std::fs::write(&bogus, "%YAML:1.0\ncamera_matrix: 3\n").unwrap();
    let o = bin()
        .args(["pose", "--camera"])
        .arg(&bogus)
        .args(["--dict", "4x4_50", "--length", "0.1", "nothing.png"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("cam.yml"), "{err}");
    // An unreadable image is an error line, exit 1, the others still processed.
    let (img, _) = scene(&dir, "1,3.14159265,0,0,0,0,0.5");
    let o = bin()
        .args([
            "pose",
            "--camera",
            CAMERA,
            "--dict",
            "4x4_50",
            "--length",
            "0.1",
            "missing.png",
        ])
        .arg(&img)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert!(lines[0]["error"].as_str().unwrap().contains("missing.png"));
    assert_eq!(lines[1]["markers"][0]["id"], 1);
}
