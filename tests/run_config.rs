//! `markerloc run`'s configuration: the shipped example parses, errors name file, key, reason.

use markerloc::config::Config;
use markerloc::detect::DetectorParams;
use std::path::Path;

fn example() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("board/markerloc.toml")
}

#[test]
fn shipped_example_parses_with_every_section() {
    let c = Config::load(&example()).unwrap();
    assert_eq!(c.markers.dictionary.as_deref(), Some("DICT_4X4_50"));
    assert_eq!(c.markers.length, Some(0.15));
    assert_eq!(c.lengths(), vec![(7, 0.3)]);
    assert_eq!(c.output.targets.as_ref().unwrap().len(), 2);
    let m = c.robot.camera_to_robot.unwrap();
    assert_eq!((m.x, m.z, m.pitch), (0.12, 0.25, 15.0));
    assert_eq!(c.source.spec.as_deref(), Some("stdin:1280x720:yuv420"));
    assert_eq!(c.source.synthetic.width, Some(640));
    // The example spells out the detector defaults: parsing it must not change them.
    assert_eq!(
        c.detector_params(DetectorParams::default()).unwrap(),
        DetectorParams::default()
    );
    // And the tracking defaults; `--tracking off` overrides the file.
    let t = c.tracking_params(None).unwrap();
    assert_eq!(t, markerloc::detect::track::TrackParams::default());
    assert!(t.enabled && !c.tracking_params(Some(false)).unwrap().enabled);
    assert_eq!(t.full_search_ms, 200.0);
    assert_eq!(c.health.every_s, Some(5.0));
    assert_eq!(c.wait_for_devices, Some(true));
    assert_eq!(c.record.fsync, Some(true));
}

/// The example's [source.v4l2], [output.serial] and [output.mavlink] values are the built-in
/// defaults: the documentation cannot drift from the code.
#[test]
fn example_camera_and_link_settings_are_the_defaults() {
    let c = Config::load(&example()).unwrap();
    let d = Config::default();
    // The MAVLink frame levelling follows robot.plane, which the example sets to a wall marker.
    let mut want = d.sink_options().unwrap();
    want.mavlink.plane = markerloc::locate::GroundPlane::WallMarker;
    assert_eq!(c.sink_options().unwrap(), want);
    assert_eq!(c.output.serial.baud, Some(115_200));
    assert_eq!(c.output.mavlink.component_id, Some(197));
    #[cfg(feature = "v4l2")]
    {
        let dev = Path::new("/dev/video0");
        assert_eq!(c.v4l2_options(dev).unwrap(), d.v4l2_options(dev).unwrap());
        assert_eq!(c.source.v4l2.buffers, Some(4));
        assert_eq!(c.source.v4l2.format.as_deref(), Some("auto"));
    }
    // Every key of these sections is spelled out (as a value or a commented-out line).
    let text = std::fs::read_to_string(example()).unwrap();
    for key in [
        "width",
        "height",
        "fps",
        "format",
        "buffers",
        "frame_timeout_s",
        "reopen_max_s",
        "baud",
        "parity",
        "stop_bits",
        "system_id",
        "component_id",
        "heartbeat",
        "position_std_m",
        "angle_std_deg",
    ] {
        assert!(
            text.lines().any(|l| l
                .trim_start_matches(['#', ' '])
                .starts_with(&format!("{key} ="))),
            "{key} not documented in board/markerloc.toml"
        );
    }
}

#[test]
fn empty_config_is_the_default() {
    assert_eq!(Config::from_toml_str("").unwrap(), Config::default());
}

#[test]
fn unknown_key_is_named_with_its_line() {
    let e = Config::from_toml_str("[markers]\ndictionary = \"DICT_4X4_50\"\nlenght = 0.1\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("lenght"), "{e}");
    assert!(e.contains("line 3"), "{e}");
    let e = Config::from_toml_str("[camrea]\ncalibration = \"x\"\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("camrea"), "{e}");
}

#[test]
fn bad_values_name_the_key_and_reason() {
    let cases = [
        (
            "[tracking]\nfull_search_ms = -5\n",
            "tracking.full_search_ms",
            "[0, 60000]",
        ),
        (
            "[markers]\nlength = -0.1\n",
            "markers.length",
            "[0.0001, 1000] m",
        ),
        (
            "[markers]\nlengths = { \"x\" = 0.2 }\n",
            "markers.lengths.x",
            "marker id",
        ),
        (
            "[source]\nspec = \"v4l2:\"\n",
            "source.spec",
            "missing device",
        ),
        (
            "[source]\nspec = \"stdin:640x480:rgb\"\n",
            "source.spec",
            "rgb",
        ),
        (
            "[output]\ntargets = [\"jsonl:-\", \"udp:host\"]\n",
            "output.targets[1]",
            "HOST:PORT",
        ),
        ("[output]\ntargets = []\n", "output.targets", "empty"),
        ("[detector]\nthreads = 0\n", "detector", "threads"),
        (
            "[detector]\ncorner_refinement = \"subpix\"\n",
            "corner_refinement",
            "subpix",
        ),
        ("[robot]\nplane = \"floor\"\n", "robot.plane", "floor"),
        (
            "[pose]\nambiguity_threshold = 2.0\n",
            "pose.ambiguity_threshold",
            "0..1",
        ),
        (
            "[source.synthetic]\nwidth = 10\n",
            "source.synthetic.width",
            "outside",
        ),
        ("[source.v4l2]\nwidth = 640\n", "source.v4l2.width", "both"),
        (
            "[source.v4l2]\nformat = \"rgb\"\n",
            "source.v4l2.format",
            "rgb",
        ),
        (
            "[source.v4l2]\nbuffers = 1\n",
            "source.v4l2.buffers",
            "2..32",
        ),
        ("[source.v4l2]\nfps = 0\n", "source.v4l2.fps", "[0.1, 1000]"),
        (
            "[source.v4l2]\nframe_timeout_s = -1\n",
            "source.v4l2.frame_timeout_s",
            "seconds",
        ),
        (
            "[output.serial]\nparity = \"mark\"\n",
            "output.serial.parity",
            "mark",
        ),
        (
            "[output.serial]\nstop_bits = 3\n",
            "output.serial.stop_bits",
            "1 or 2",
        ),
        (
            "[output.serial]\nbaud = 10\n",
            "output.serial.baud",
            "outside",
        ),
        (
            "[output.mavlink]\nposition_std_m = 0.1\n",
            "output.mavlink.position_std_m/angle_std_deg",
            "both",
        ),
        ("[output.mavlink]\nsystem_id = 300\n", "system_id", "300"),
        (
            "[output]\ntargets = [\"mavlink-serial:/dev/ttyS0:fast\"]\n",
            "output.targets[0]",
            "baud",
        ),
    ];
    for (text, key, reason) in cases {
        let e = Config::from_toml_str(text).unwrap_err().to_string();
        assert!(e.contains(key) && e.contains(reason), "{text:?}: {e}");
    }
    // Wrong type: toml reports the key and where.
    let e = Config::from_toml_str("[markers]\nlength = \"big\"\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("length") && e.contains("line 2"), "{e}");
}

#[test]
fn load_errors_name_the_file() {
    let dir = std::env::temp_dir().join(format!("markerloc-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("bad.toml");
    std::fs::write(&p, "[health]\nevery_s = -1\n").unwrap();
    let e = format!("{:#}", Config::load(&p).unwrap_err());
    assert!(
        e.contains("bad.toml") && e.contains("health.every_s"),
        "{e}"
    );
    std::fs::write(&p, "[markers]\nmap = \"maps/m.toml\"\n").unwrap();
    let c = Config::load(&p).unwrap();
    assert_eq!(
        c.markers.map.unwrap(),
        dir.join("maps/m.toml"),
        "relative to the file"
    );
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        format!("{:#}", Config::load(&dir.join("none.toml")).unwrap_err()).contains("none.toml")
    );
}

#[test]
fn cli_reports_config_errors_with_the_key() {
    let dir = std::env::temp_dir().join(format!("markerloc-cfgcli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("c.toml");
    std::fs::write(&p, "[source]\nframes = 0\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_markerloc"))
        .args(["run", "--config"])
        .arg(&p)
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("c.toml") && err.contains("source.frames"),
        "{err}"
    );
}

/// Every `[detector]` key reaches the detector's parameters (none silently ignored), and an
/// out-of-range one is refused with its name.
#[test]
fn detector_keys_reach_the_detector() {
    let text = "[detector]\nmin_marker_px = 12.0\nmin_confidence = 0.3\n\
        adaptive_thresh_contrast_rate = 0.05\nadaptive_thresh_constant_min = 3.0\n\
        adaptive_thresh_flat_range = 20.0\nlocal_levels_min_clearance = 0.0\n\
        decode_sharpening = 0.5\nsharpen_max_cell_px = 6.0\nedge_ruler = false\n\
        edge_model = false\nlocal_levels_directional = false\ndark_hole_candidates = false\n\
        quad_hull_solidity = 0.8\ndecode_refined_retry = false\n";
    let p = Config::from_toml_str(text)
        .unwrap()
        .detector_params(DetectorParams::default())
        .unwrap();
    let d = DetectorParams::default();
    let want = DetectorParams {
        min_marker_px: 12.0,
        min_confidence: 0.3,
        adaptive_thresh_contrast_rate: 0.05,
        adaptive_thresh_constant_min: 3.0,
        adaptive_thresh_flat_range: 20.0,
        local_levels_min_clearance: 0.0,
        decode_sharpening: 0.5,
        sharpen_max_cell_px: 6.0,
        edge_ruler: false,
        edge_model: false,
        local_levels_directional: false,
        dark_hole_candidates: false,
        quad_hull_solidity: 0.8,
        decode_refined_retry: false,
        ..d
    };
    assert_eq!(p, want);
    let e = Config::from_toml_str("[detector]\nmin_confidence = 2.0\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("min_confidence"), "{e}");
}
