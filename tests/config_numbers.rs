//! Every number of `markerloc run`'s config and command line, fed random values (NaN, ±inf,
//! 1e300, 1e-20, negatives, 0, huge integers, ordinary values): validation either refuses the
//! value with an error naming the key, or the value is safe to use — every `Duration`, size and
//! allocation derived from it is built here exactly as the program builds it, and must not panic.

use markerloc::config::Config;
use markerloc::detect::DetectorParams;
use proptest::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Clone, Copy, Debug)]
enum Kind {
    Float,
    Int,
}

/// (TOML table, key, kind, other keys the table needs to be complete).
const KEYS: &[(&str, &str, Kind, &str)] = &[
    ("markers", "length", Kind::Float, ""),
    ("markers.lengths", "\"3\"", Kind::Float, ""),
    ("robot.camera_to_robot", "x", Kind::Float, "y = 0\nz = 0\n"),
    (
        "robot.camera_to_robot",
        "yaw",
        Kind::Float,
        "x = 0\ny = 0\nz = 0\n",
    ),
    ("source", "frames", Kind::Int, ""),
    ("source.synthetic", "width", Kind::Int, ""),
    ("source.synthetic", "height", Kind::Int, ""),
    ("source.synthetic", "fps", Kind::Float, ""),
    ("source.synthetic", "unique", Kind::Int, ""),
    ("source.synthetic", "seed", Kind::Int, ""),
    ("source.v4l2", "width", Kind::Int, "height = 480\n"),
    ("source.v4l2", "height", Kind::Int, "width = 640\n"),
    ("source.v4l2", "fps", Kind::Float, ""),
    ("source.v4l2", "buffers", Kind::Int, ""),
    ("source.v4l2", "frame_timeout_s", Kind::Float, ""),
    ("source.v4l2", "reopen_max_s", Kind::Float, ""),
    ("output.serial", "baud", Kind::Int, ""),
    ("output.serial", "stop_bits", Kind::Int, ""),
    ("output.serial", "reopen_max_s", Kind::Float, ""),
    ("output.mavlink", "system_id", Kind::Int, ""),
    ("output.mavlink", "component_id", Kind::Int, ""),
    (
        "output.mavlink",
        "position_std_m",
        Kind::Float,
        "angle_std_deg = 1\n",
    ),
    (
        "output.mavlink",
        "angle_std_deg",
        Kind::Float,
        "position_std_m = 1\n",
    ),
    ("detector", "threads", Kind::Int, ""),
    ("detector", "adaptive_thresh_win_size_min", Kind::Int, ""),
    ("detector", "adaptive_thresh_win_size_max", Kind::Int, ""),
    ("detector", "adaptive_thresh_win_size_step", Kind::Int, ""),
    ("detector", "half_resolution_min_window", Kind::Int, ""),
    ("detector", "adaptive_thresh_constant", Kind::Float, ""),
    ("detector", "min_marker_perimeter_rate", Kind::Float, ""),
    ("detector", "error_correction_rate", Kind::Float, ""),
    ("pose", "max_reproj_px", Kind::Float, ""),
    ("pose", "ambiguity_threshold", Kind::Float, ""),
    ("pose", "pixel_sigma_px", Kind::Float, ""),
    ("pose", "pixel_sigma_side_exponent", Kind::Float, ""),
    ("health", "every_s", Kind::Float, ""),
    ("record", "downscale", Kind::Int, ""),
    ("record", "max_file_mb", Kind::Int, ""),
    ("record", "chunk_kb", Kind::Int, ""),
    ("record", "chunk_seconds", Kind::Float, ""),
    ("record", "slots", Kind::Int, ""),
];

fn float_text(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v:e}")
    }
}

fn floats() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(1e300),
        Just(-1e300),
        Just(1e-20),
        Just(-1e-20),
        Just(0.0),
        Just(-1.0),
        Just(f64::MAX),
        Just(f64::MIN_POSITIVE),
        -1e4..1e4f64,
        0.0..2.0f64,
        any::<f64>(),
    ]
}

fn ints() -> impl Strategy<Value = i64> {
    prop_oneof![
        Just(0i64),
        Just(-1),
        Just(1),
        Just(i64::MAX),
        Just(i64::MIN),
        Just(u32::MAX as i64 + 1),
        Just(1 << 44),
        0..100_000i64,
        any::<i64>(),
    ]
}

/// Use every number the way `run` does; a panic here is what the validation must prevent.
fn use_everything(c: &Config) {
    let rec = c.record.options(PathBuf::from("rec")).expect("validated");
    let _ = Duration::from_secs_f64(rec.chunk_seconds);
    assert!(rec.max_file_bytes > 0 && rec.chunk_bytes > 0 && rec.slots > 0);
    let sinks = c.sink_options().expect("validated");
    let _ = sinks.serial.reopen_max;
    let p = c
        .detector_params(DetectorParams::default())
        .expect("validated");
    assert!(p.threads >= 1 && p.threads <= 256);
    let syn = &c.source.synthetic;
    if let Some(f) = syn.fps.filter(|f| *f > 0.0) {
        let _ = Duration::from_secs_f64(1.0 / f);
    }
    let (w, h) = (syn.width.unwrap_or(640), syn.height.unwrap_or(480));
    let px = w.checked_mul(h).expect("synthetic size fits");
    let _ = px
        .checked_mul(syn.unique.unwrap_or(40))
        .expect("cache fits");
    if let Some(h) = c.health.every_s {
        let _ = Duration::from_secs_f64(h);
    }
    for s in [
        c.source.v4l2.frame_timeout_s,
        c.source.v4l2.reopen_max_s,
        c.output.serial.reopen_max_s,
    ]
    .into_iter()
    .flatten()
    {
        let _ = Duration::from_secs_f64(s);
    }
    if let Some(f) = c.source.v4l2.fps {
        // v4l2.rs asks the driver for 1000 / round(f · 1000).
        assert!((f * 1000.0).round() >= 1.0 && (f * 1000.0).round() <= u32::MAX as f64);
    }
    #[cfg(feature = "v4l2")]
    c.v4l2_options(std::path::Path::new("/dev/video0"))
        .expect("validated");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn every_numeric_key_is_refused_cleanly_or_safe(
        k in 0..KEYS.len(),
        f in floats(),
        i in ints(),
    ) {
        let (table, key, kind, extra) = KEYS[k];
        let value = match kind {
            Kind::Float => float_text(f),
            Kind::Int => i.to_string(),
        };
        let text = format!("[{table}]\n{key} = {value}\n{extra}");
        let r = std::panic::catch_unwind(|| Config::from_toml_str(&text));
        let r = r.unwrap_or_else(|_| panic!("validation panicked on:\n{text}"));
        match r {
            Ok(c) => {
                let used = std::panic::catch_unwind(|| use_everything(&c));
                prop_assert!(used.is_ok(), "accepted but unsafe:\n{text}");
            }
            Err(e) => {
                let e = e.to_string();
                let name = key.trim_matches('"');
                let section = table.rsplit('.').next().unwrap();
                prop_assert!(
                    e.contains(name) || e.contains(section) || e.starts_with("invalid config"),
                    "error does not name the key: {e}\n{text}"
                );
            }
        }
    }

    #[test]
    fn run_flags_are_refused_cleanly_or_safe(
        fps in floats(),
        health in floats(),
        length in floats(),
        frames in any::<u64>(),
    ) {
        match Config::check_run_flags(Some(fps), Some(health), Some(length), Some(frames)) {
            Ok(()) => {
                prop_assert!(fps == 0.0 || (0.01..=1000.0).contains(&fps));
                if fps > 0.0 {
                    let _ = Duration::from_secs_f64(1.0 / fps);
                }
                let _ = Duration::from_secs_f64(health);
                prop_assert!(length.is_finite() && length > 0.0 && frames > 0);
            }
            Err(e) => prop_assert!(e.to_string().starts_with("--"), "{e}"),
        }
    }
}

/// The commands quoted in issue 13, as config values: each refused with its key.
#[test]
fn the_reported_values_are_refused_with_their_key() {
    for (text, key) in [
        ("[record]\nchunk_seconds = 1e300\n", "record.chunk_seconds"),
        ("[source.synthetic]\nfps = 1e-20\n", "source.synthetic.fps"),
        (
            "[record]\nmax_file_mb = 9007199254740993\n",
            "record.max_file_mb",
        ),
        ("[health]\nevery_s = nan\n", "health.every_s"),
        ("[markers]\nlength = -0.1\n", "markers.length"),
        (
            "[source.synthetic]\nunique = 1000000\n",
            "source.synthetic.unique",
        ),
    ] {
        let e = Config::from_toml_str(text).unwrap_err().to_string();
        assert!(e.starts_with(key), "{e}");
    }
    let e = Config::check_run_flags(Some(1e-20), None, None, None)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("--fps") && e.contains("1e-20"), "{e}");
    Config::check_run_flags(Some(0.0), Some(0.0), Some(0.1), Some(1)).unwrap();
}
