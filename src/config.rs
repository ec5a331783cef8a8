//! `markerloc run`'s configuration: one TOML file (documented example: board/markerloc.toml).
//!
//! Every section and key is optional, so an empty file — or none — is the embedded default
//! (synthetic source, built-in map, JSON lines on stdout). Unknown keys are errors: a typo must
//! not silently fall back to a default on a robot. Errors name the file, the key and the reason
//! (TOML syntax and type errors come with toml's line/column).

use crate::detect::track::TrackParams;
use crate::detect::{CornerRefinement, DetectorParams};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// `run`: wait (with back-off, health line on stderr) for a camera, serial port or folder
    /// that is missing at start instead of failing (default true; `--no-wait-for-devices`).
    /// A top-level key: in the TOML file it goes before the first `[section]`.
    pub wait_for_devices: Option<bool>,
    #[serde(default)]
    pub camera: CameraSection,
    #[serde(default)]
    pub markers: MarkersSection,
    #[serde(default)]
    pub robot: RobotSection,
    #[serde(default)]
    pub source: SourceSection,
    #[serde(default)]
    pub output: OutputSection,
    #[serde(default)]
    pub detector: DetectorSection,
    #[serde(default)]
    pub tracking: TrackingSection,
    #[serde(default)]
    pub pose: PoseSection,
    #[serde(default)]
    pub health: HealthSection,
    #[serde(default)]
    pub record: RecordSection,
    #[serde(default)]
    pub http: HttpSection,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    /// Calibration file (OpenCV YAML/JSON, ROS YAML) for the capture resolution.
    pub calibration: Option<PathBuf>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MarkersSection {
    pub dictionary: Option<String>,
    /// Side of the black square, metres.
    pub length: Option<f64>,
    /// Per-id sides, metres: `{ "3" = 0.30 }`.
    pub lengths: Option<BTreeMap<String, f64>>,
    /// Marker map file (world poses); with it fixes are in world coordinates.
    pub map: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MountSection {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    #[serde(default)]
    pub roll: f64,
    #[serde(default)]
    pub pitch: f64,
    #[serde(default)]
    pub yaw: f64,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// Camera in the robot frame (metres, degrees; forward-facing camera turned by roll/pitch/yaw).
    pub camera_to_robot: Option<MountSection>,
    /// Ground plane for heading without a map: "z-up" or "wall-marker".
    pub plane: Option<String>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SourceSection {
    /// `synthetic`, `images:DIR`, `stdin:WxH:yuv420|gray`, `v4l2:/dev/videoN`.
    pub spec: Option<String>,
    /// Stop after this many frames.
    pub frames: Option<u64>,
    #[serde(default)]
    pub synthetic: SyntheticSection,
    #[serde(default)]
    pub v4l2: V4l2Section,
}

/// `[source.v4l2]`: what to ask a V4L2 camera for (the device is in `spec`).
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct V4l2Section {
    /// Requested size (both or neither); unset = the device's current size.
    pub width: Option<u32>,
    pub height: Option<u32>,
    /// Requested frames per second; unset = the device's current rate.
    pub fps: Option<f64>,
    /// "auto" (default) or grey, yuyv, uyvy, nv12, yu12, mjpeg.
    pub format: Option<String>,
    /// Driver buffers, 2..32 (default 4).
    pub buffers: Option<u32>,
    /// No good frame for this long (s) = camera gone, reopen (default 2).
    pub frame_timeout_s: Option<f64>,
    /// Longest wait between reopen attempts (s, default 4).
    pub reopen_max_s: Option<f64>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SyntheticSection {
    pub width: Option<usize>,
    pub height: Option<usize>,
    pub fps: Option<f64>,
    pub unique: Option<usize>,
    pub seed: Option<u64>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct OutputSection {
    /// Output specs, several at once: `jsonl:-`, `udp:HOST:PORT`, `serial:DEVICE[:BAUD]`,
    /// `mavlink-udp:HOST:PORT`, `mavlink-serial:DEVICE[:BAUD]`.
    pub targets: Option<Vec<String>>,
    #[serde(default)]
    pub serial: SerialSection,
    #[serde(default)]
    pub mavlink: MavlinkSection,
}

/// `[output.serial]`: UART settings of `serial:` and `mavlink-serial:` outputs.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SerialSection {
    /// Default 115200; a `:BAUD` in the spec wins.
    pub baud: Option<u32>,
    /// "none" (default), "even", "odd".
    pub parity: Option<String>,
    /// 1 (default) or 2.
    pub stop_bits: Option<u8>,
    /// Longest wait between reopen attempts (s, default 4).
    pub reopen_max_s: Option<f64>,
}

/// `[output.mavlink]`: MAVLink header and covariance.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MavlinkSection {
    /// Default 1 (the vehicle's system id).
    pub system_id: Option<u8>,
    /// Default 197 (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
    pub component_id: Option<u8>,
    /// Send HEARTBEAT at 1 Hz (default true).
    pub heartbeat: Option<bool>,
    /// 1-σ position / angle for the covariance diagonal; unset = unknown (NaN). The fallback
    /// for fixes without a covariance, or always with `covariance = "config"`.
    pub position_std_m: Option<f64>,
    pub angle_std_deg: Option<f64>,
    /// "fix" (default): each fix's own covariance; "config": always the σ's above.
    pub covariance: Option<String>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DetectorSection {
    pub threads: Option<usize>,
    pub adaptive_thresh_win_size_min: Option<usize>,
    pub adaptive_thresh_win_size_max: Option<usize>,
    pub adaptive_thresh_win_size_step: Option<usize>,
    pub adaptive_thresh_constant: Option<f64>,
    pub half_resolution_min_window: Option<usize>,
    pub min_marker_perimeter_rate: Option<f64>,
    pub error_correction_rate: Option<f64>,
    pub detect_inverted_marker: Option<bool>,
    /// "lines" (sub-pixel) or "none".
    pub corner_refinement: Option<String>,
    /// Gamma the camera stores images with (1 = linear, 2.2 = sRGB-like), for corner refinement.
    pub edge_gamma: Option<f64>,
    /// Undo the edge bias measured on each marker's own cells (default true).
    pub edge_ruler: Option<bool>,
    /// Fit the blurred-grid model to markers too small for the ruler (default true).
    pub edge_model: Option<bool>,
    /// Smallest marker side to find, px (0 = OpenCV's limit from min_marker_perimeter_rate).
    pub min_marker_px: Option<f64>,
    /// Reject markers whose cells separate less cleanly than this (0..=1; default 0).
    pub min_confidence: Option<f64>,
    /// Contrast-relative threshold constant (0 = fixed constant, the default), its least
    /// constant and the flat range below which a window keeps the full constant.
    pub adaptive_thresh_contrast_rate: Option<f64>,
    pub adaptive_thresh_constant_min: Option<f64>,
    pub adaptive_thresh_flat_range: Option<f64>,
    /// Second reading against local black/white levels (0 = off; default 0.15).
    pub local_levels_min_clearance: Option<f64>,
    /// Sharpened second reading of small candidates (0 = off; default 0.25) and the largest
    /// cell (px) it applies to (default 4).
    pub decode_sharpening: Option<f64>,
    pub sharpen_max_cell_px: Option<f64>,
    /// Read a failed candidate's cells against levels constant along one direction (a cast
    /// shadow's edge; default true).
    pub local_levels_directional: Option<bool>,
    /// Hole borders as candidates of dark-bordered markers, whose outer border a shadow or
    /// clutter joins to its surroundings (default true).
    pub dark_hole_candidates: Option<bool>,
    /// Least fill of a notched contour's convex-hull quad (0 = off; default 0.9).
    pub quad_hull_solidity: Option<f64>,
    /// Decode near-miss candidates again at refined corners (default true).
    pub decode_refined_retry: Option<bool>,
}

/// `[tracking]`: video mode of `run` (`crate::detect::track`).
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrackingSection {
    /// Search around the last frame's markers (default true; `run --tracking off`).
    pub enabled: Option<bool>,
    /// Longest capture time between full-frame searches, ms (default 200).
    pub full_search_ms: Option<f64>,
    /// Region around a tracked marker, × its side (default 0.5).
    pub margin_rate: Option<f64>,
    /// 0 = search regions at the frame's scale (default); 0.1..1 = ArUco 3's scale from the
    /// smallest tracked marker (faster, corners up to ~0.1 px from the full search's).
    pub shrink_rate: Option<f64>,
    /// With no marker tracked: full search every frame (true, default) or at the period only.
    pub idle_full_search: Option<bool>,
    /// Refine tracked markers from their predicted corners before searching around them
    /// (default true).
    pub refine_in_place: Option<bool>,
    /// Undo the edge bias of markers refined in place as the full search does (default true).
    pub in_place_edge_correction: Option<bool>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PoseSection {
    pub max_reproj_px: Option<f64>,
    pub ambiguity_threshold: Option<f64>,
    /// Prior corner noise (px) of the fix covariance for a marker of 40 px side
    /// (`pose::PoseOptions::pixel_sigma_px`).
    pub pixel_sigma_px: Option<f64>,
    /// How that prior falls with the marker's side s: × (40 px / s)^this; 0 = one constant for
    /// every size (`pose::PoseOptions::pixel_sigma_side_exponent`).
    pub pixel_sigma_side_exponent: Option<f64>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HealthSection {
    /// Seconds between health lines on stderr; 0 = off.
    pub every_s: Option<f64>,
}

/// `[record]`: MCAP recording of every processed frame (docs/RECORDING.md).
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RecordSection {
    /// Folder for the .mcap files; recording is off without it (or `--record DIR`).
    pub dir: Option<PathBuf>,
    /// Stored frames: "raw" (default), "png", "jpeg", "jpeg:Q" or "none".
    pub frames: Option<String>,
    /// Integer downscale of stored frames (1 = full size; exact replay needs 1).
    pub downscale: Option<usize>,
    /// Start a new file beyond this size, MiB (default 512).
    pub max_file_mb: Option<u64>,
    /// Chunk size, KiB (default 1024): at most one chunk is lost if the process is killed.
    pub chunk_kb: Option<u64>,
    /// Close a chunk at least this often, seconds (default 1).
    pub chunk_seconds: Option<f64>,
    /// Frames buffered between the pipeline and the disk (default 8).
    pub slots: Option<usize>,
    /// fsync each file at every chunk boundary (default true): a chunk written is on the disk,
    /// not only in the page cache, when power is cut.
    pub fsync: Option<bool>,
}

/// `[http]`: the live console (`run --http ADDR`); off unless `listen` is set.
#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HttpSection {
    /// `HOST:PORT`; `127.0.0.1:8080` = this machine only, `0.0.0.0:8080` = the robot's network.
    pub listen: Option<String>,
    /// Pictures per second at most (default 10).
    pub max_fps: Option<f64>,
    /// Pictures wider than this are downscaled (default 640).
    pub max_width: Option<usize>,
    /// JPEG quality 1..100 (default 80).
    pub jpeg_quality: Option<u8>,
    /// Concurrent connections; more get 503 (default 16).
    pub max_connections: Option<usize>,
}

#[cfg(feature = "console")]
impl HttpSection {
    /// Console options for `listen`, with this section's values.
    pub fn options(&self, listen: String) -> crate::Result<crate::console::ConsoleOptions> {
        let mut o = crate::console::ConsoleOptions::new(listen);
        o.max_fps = self.max_fps.unwrap_or(o.max_fps);
        o.max_width = self.max_width.unwrap_or(o.max_width);
        o.jpeg_quality = self.jpeg_quality.unwrap_or(o.jpeg_quality);
        o.limits.max_connections = self.max_connections.unwrap_or(o.limits.max_connections);
        // Every ConsoleError::Options message starts with its key.
        o.validate().map_err(|e| crate::invalid!("http.{e}"))?;
        Ok(o)
    }
}

impl RecordSection {
    /// Recording options for `dir`, with this section's values.
    pub fn options(&self, dir: PathBuf) -> crate::Result<crate::record::RecordOptions> {
        let mut o = crate::record::RecordOptions::new(dir);
        if let Some(f) = &self.frames {
            o.format = crate::record::FrameFormat::parse(f)
                .map_err(|e| crate::invalid!("record.frames: {e}"))?;
        }
        if let Some(d) = self.downscale {
            if !(1..=16).contains(&d) {
                return Err(crate::invalid!("record.downscale: {d} is outside 1..16"));
            }
            o.downscale = d;
        }
        if let Some(m) = self.max_file_mb {
            if !(1..=1 << 20).contains(&m) {
                return Err(crate::invalid!(
                    "record.max_file_mb: {m} is outside 1..1048576"
                ));
            }
            o.max_file_bytes = m << 20;
        }
        if let Some(k) = self.chunk_kb {
            if !(4..=1 << 16).contains(&k) {
                return Err(crate::invalid!("record.chunk_kb: {k} is outside 4..65536"));
            }
            o.chunk_bytes = k << 10;
        }
        if let Some(s) = self.chunk_seconds {
            number("record.chunk_seconds", Some(s), (0.01, 3600.0), "s")?;
            o.chunk_seconds = s;
        }
        if let Some(n) = self.slots {
            if !(1..=1024).contains(&n) {
                return Err(crate::invalid!("record.slots: {n} is outside 1..1024"));
            }
            o.slots = n;
        }
        if let Some(f) = self.fsync {
            o.fsync = f;
        }
        Ok(o)
    }
}

impl Config {
    /// Read, parse and validate; relative paths are made relative to the file's folder.
    pub fn load(path: &Path) -> crate::Result<Self> {
        use crate::limited_read::{read_text_limited, SMALL_TEXT_MAX};
        let text = read_text_limited(path, SMALL_TEXT_MAX, "config")?;
        let mut c =
            Self::from_toml_str(&text).map_err(|e| crate::invalid!("{}: {e}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let fix = |p: &mut Option<PathBuf>| {
            if let Some(x) = p {
                if x.is_relative() {
                    *x = base.join(&*x);
                }
            }
        };
        fix(&mut c.camera.calibration);
        fix(&mut c.markers.map);
        fix(&mut c.record.dir);
        Ok(c)
    }

    /// Parse and validate TOML text. Errors: "key: reason" (syntax/type errors with line/col).
    pub fn from_toml_str(text: &str) -> crate::Result<Self> {
        let c: Config = toml::from_str(text).map_err(|e| crate::invalid!("invalid config: {e}"))?;
        c.validate()?;
        Ok(c)
    }

    /// Value checks serde cannot express. Each error starts with the key.
    pub fn validate(&self) -> crate::Result<()> {
        number("markers.length", self.markers.length, MARKER_LENGTH_M, "m")?;
        if let Some(ls) = &self.markers.lengths {
            for (k, v) in ls {
                k.trim().parse::<u32>().map_err(|_| {
                    crate::invalid!(
                        "markers.lengths.{k}: the key must be a marker id (a whole number)"
                    )
                })?;
                number(
                    &format!("markers.lengths.{k}"),
                    Some(*v),
                    MARKER_LENGTH_M,
                    "m",
                )?;
            }
        }
        if let Some(d) = &self.markers.dictionary {
            if d.trim().is_empty() {
                return Err("markers.dictionary: empty".into());
            }
        }
        if let Some(m) = &self.robot.camera_to_robot {
            for (k, v) in [("x", m.x), ("y", m.y), ("z", m.z)] {
                number(&format!("robot.camera_to_robot.{k}"), Some(v), MOUNT_M, "m")?;
            }
            for (k, v) in [("roll", m.roll), ("pitch", m.pitch), ("yaw", m.yaw)] {
                number(
                    &format!("robot.camera_to_robot.{k}"),
                    Some(v),
                    ANGLE_DEG,
                    "degrees",
                )?;
            }
        }
        if let Some(p) = &self.robot.plane {
            parse_plane(p).map_err(|e| crate::invalid!("robot.plane: {e}"))?;
        }
        if let Some(s) = &self.source.spec {
            crate::source::parse_spec(s).map_err(|e| crate::invalid!("source.spec: {e}"))?;
        }
        if self.source.frames == Some(0) {
            return Err("source.frames: must be at least 1".into());
        }
        let syn = &self.source.synthetic;
        for (k, v) in [("width", syn.width), ("height", syn.height)] {
            if let Some(v) = v {
                if !(32..=4096).contains(&v) {
                    return Err(crate::invalid!(
                        "source.synthetic.{k}: {v} is outside 32..4096"
                    ));
                }
            }
        }
        synthetic_fps("source.synthetic.fps", syn.fps)?;
        if let Some(u) = syn.unique {
            if !(1..=1000).contains(&u) {
                return Err(crate::invalid!(
                    "source.synthetic.unique: {u} is outside 1..1000"
                ));
            }
            // Every distinct frame is cached: bound the cache (1 GiB of grey pixels).
            let px = syn.width.unwrap_or(640) * syn.height.unwrap_or(480);
            if u.saturating_mul(px) > 1 << 30 {
                return Err(crate::invalid!(
                    "source.synthetic.unique: {u} frames of {px} pixels would cache more than 1 GiB"
                ));
            }
        }
        self.check_v4l2()?;
        self.sink_options()?;
        if let Some(outs) = &self.output.targets {
            if outs.is_empty() {
                return Err(
                    "output.targets: empty list (give at least one, e.g. [\"jsonl:-\"])".into(),
                );
            }
            for (i, o) in outs.iter().enumerate() {
                crate::sink::check_spec(o)
                    .map_err(|e| crate::invalid!("output.targets[{i}]: {e}"))?;
            }
        }
        self.detector_params(DetectorParams::default())
            .map_err(|e| crate::invalid!("detector: {e}"))?;
        self.tracking_params(None)?;
        number(
            "pose.max_reproj_px",
            self.pose.max_reproj_px,
            (1e-3, 1e4),
            "pixels",
        )?;
        number(
            "pose.pixel_sigma_px",
            self.pose.pixel_sigma_px,
            (1e-4, 1e3),
            "pixels",
        )?;
        number(
            "pose.pixel_sigma_side_exponent",
            self.pose.pixel_sigma_side_exponent,
            (0.0, 3.0),
            "",
        )?;
        if let Some(a) = self.pose.ambiguity_threshold {
            if !(a.is_finite() && (0.0..=1.0).contains(&a)) {
                return Err(crate::invalid!(
                    "pose.ambiguity_threshold: must be in 0..1, got {a}"
                ));
            }
        }
        self.record.options(PathBuf::new())?;
        #[cfg(feature = "console")]
        self.http.options(String::new())?;
        number("health.every_s", self.health.every_s, (0.0, 86_400.0), "s")?;
        Ok(())
    }

    /// `run`'s command-line numbers, checked with the same ranges as their config keys (the
    /// flag named in the error), so no flag can reach a `Duration` or a cast unchecked.
    pub fn check_run_flags(
        fps: Option<f64>,
        health_every: Option<f64>,
        length: Option<f64>,
        frames: Option<u64>,
    ) -> crate::Result<()> {
        synthetic_fps("--fps", fps)?;
        number("--health-every", health_every, (0.0, 86_400.0), "s")?;
        number("--length", length, MARKER_LENGTH_M, "m")?;
        if frames == Some(0) {
            return Err("--frames: must be at least 1".into());
        }
        Ok(())
    }

    /// Tracking settings: the defaults with this file's `[tracking]` and `enabled` (the
    /// `--tracking` flag) on top, validated.
    pub fn tracking_params(&self, enabled: Option<bool>) -> crate::Result<TrackParams> {
        let t = &self.tracking;
        let d = TrackParams::default();
        let p = TrackParams {
            enabled: enabled.or(t.enabled).unwrap_or(d.enabled),
            full_search_ms: t.full_search_ms.unwrap_or(d.full_search_ms),
            margin_rate: t.margin_rate.unwrap_or(d.margin_rate),
            shrink_rate: t.shrink_rate.unwrap_or(d.shrink_rate),
            idle_full_search: t.idle_full_search.unwrap_or(d.idle_full_search),
            refine_in_place: t.refine_in_place.unwrap_or(d.refine_in_place),
            in_place_edge_correction: t
                .in_place_edge_correction
                .unwrap_or(d.in_place_edge_correction),
        };
        p.validate().map_err(|e| crate::invalid!("{e}"))?;
        Ok(p)
    }

    /// Detector parameters: `base` with this file's overrides, validated.
    pub fn detector_params(&self, base: DetectorParams) -> crate::Result<DetectorParams> {
        let d = &self.detector;
        let mut p = base;
        if let Some(v) = d.threads {
            if v == 0 {
                return Err("threads: must be at least 1".into());
            }
            p.threads = v;
        }
        if let Some(v) = d.adaptive_thresh_win_size_min {
            p.adaptive_thresh_win_size_min = v;
        }
        if let Some(v) = d.adaptive_thresh_win_size_max {
            p.adaptive_thresh_win_size_max = v;
        }
        if let Some(v) = d.adaptive_thresh_win_size_step {
            p.adaptive_thresh_win_size_step = v;
        }
        if let Some(v) = d.adaptive_thresh_constant {
            p.adaptive_thresh_constant = v;
        }
        if let Some(v) = d.half_resolution_min_window {
            p.half_resolution_min_window = v;
        }
        if let Some(v) = d.min_marker_perimeter_rate {
            p.min_marker_perimeter_rate = v;
        }
        if let Some(v) = d.error_correction_rate {
            p.error_correction_rate = v;
        }
        if let Some(v) = d.detect_inverted_marker {
            p.detect_inverted_marker = v;
        }
        if let Some(v) = d.edge_gamma {
            p.edge_gamma = v;
        }
        if let Some(v) = d.edge_ruler {
            p.edge_ruler = v;
        }
        if let Some(v) = d.edge_model {
            p.edge_model = v;
        }
        let flags = [
            (d.local_levels_directional, &mut p.local_levels_directional),
            (d.dark_hole_candidates, &mut p.dark_hole_candidates),
            (d.decode_refined_retry, &mut p.decode_refined_retry),
        ];
        for (value, field) in flags {
            if let Some(v) = value {
                *field = v;
            }
        }
        let numbers = [
            (d.min_marker_px, &mut p.min_marker_px),
            (d.min_confidence, &mut p.min_confidence),
            (
                d.adaptive_thresh_contrast_rate,
                &mut p.adaptive_thresh_contrast_rate,
            ),
            (
                d.adaptive_thresh_constant_min,
                &mut p.adaptive_thresh_constant_min,
            ),
            (
                d.adaptive_thresh_flat_range,
                &mut p.adaptive_thresh_flat_range,
            ),
            (
                d.local_levels_min_clearance,
                &mut p.local_levels_min_clearance,
            ),
            (d.decode_sharpening, &mut p.decode_sharpening),
            (d.sharpen_max_cell_px, &mut p.sharpen_max_cell_px),
            (d.quad_hull_solidity, &mut p.quad_hull_solidity),
        ];
        for (value, field) in numbers {
            if let Some(v) = value {
                *field = v;
            }
        }
        if let Some(v) = &d.corner_refinement {
            p.corner_refinement = match v.as_str() {
                "lines" => CornerRefinement::Lines,
                "none" => CornerRefinement::None,
                o => {
                    return Err(crate::invalid!(
                        "corner_refinement: '{o}' is not \"lines\" or \"none\""
                    ))
                }
            };
        }
        p.validate().map_err(|e| crate::invalid!("{e:#}"))?;
        Ok(p)
    }

    fn check_v4l2(&self) -> crate::Result<()> {
        let v = &self.source.v4l2;
        match (v.width, v.height) {
            (Some(w), Some(h)) if !(16..=16384).contains(&w) || !(16..=16384).contains(&h) => {
                return Err(crate::invalid!(
                    "source.v4l2.width/height: {w}x{h} is outside 16..16384"
                ))
            }
            (Some(_), None) | (None, Some(_)) => {
                return Err("source.v4l2.width/height: give both or neither".into())
            }
            _ => {}
        }
        // The driver is asked for 1000 / round(fps · 1000): below 0.1 that rounds badly.
        number("source.v4l2.fps", v.fps, (0.1, 1000.0), "frames per second")?;
        if let Some(f) = &v.format {
            if f != "auto" {
                crate::source::pixel_format::CameraFormat::parse(f)
                    .map_err(|e| crate::invalid!("source.v4l2.format: {e}"))?;
            }
        }
        if let Some(b) = v.buffers {
            if !(2..=32).contains(&b) {
                return Err(crate::invalid!("source.v4l2.buffers: {b} is outside 2..32"));
            }
        }
        seconds("source.v4l2.frame_timeout_s", v.frame_timeout_s)?;
        seconds("source.v4l2.reopen_max_s", v.reopen_max_s)?;
        Ok(())
    }

    /// The V4L2 camera settings for `device`, defaults filled in.
    #[cfg(feature = "v4l2")]
    pub fn v4l2_options(&self, device: &Path) -> crate::Result<crate::source::v4l2::V4l2Options> {
        self.check_v4l2()?;
        let v = &self.source.v4l2;
        let d = crate::source::v4l2::V4l2Options::default();
        let format = match v.format.as_deref() {
            None | Some("auto") => None,
            Some(f) => Some(
                crate::source::pixel_format::CameraFormat::parse(f).map_err(|e| e.to_string())?,
            ),
        };
        Ok(crate::source::v4l2::V4l2Options {
            device: device.into(),
            size: v.width.zip(v.height),
            fps: v.fps,
            format,
            buffers: v.buffers.unwrap_or(d.buffers),
            frame_timeout: v
                .frame_timeout_s
                .map_or(d.frame_timeout, std::time::Duration::from_secs_f64),
            reopen_max: v
                .reopen_max_s
                .map_or(d.reopen_max, std::time::Duration::from_secs_f64),
            ..d
        })
    }

    /// Settings of the serial and MAVLink outputs, defaults filled in.
    pub fn sink_options(&self) -> crate::Result<crate::sink::SinkOptions> {
        use crate::sink::{mavlink, serial};
        let s = &self.output.serial;
        let mut so = serial::SerialOptions::default();
        if let Some(b) = s.baud {
            if !(50..=12_000_000).contains(&b) {
                return Err(crate::invalid!(
                    "output.serial.baud: {b} is outside 50..12000000"
                ));
            }
            so.baud = b;
        }
        if let Some(p) = &s.parity {
            so.parity = serial::parse_parity(p)
                .map_err(|e| crate::invalid!("output.serial.parity: {e}"))?;
        }
        if let Some(n) = s.stop_bits {
            so.stop_bits = serial::parse_stop_bits(n)
                .map_err(|e| crate::invalid!("output.serial.stop_bits: {e}"))?;
        }
        seconds("output.serial.reopen_max_s", s.reopen_max_s)?;
        if let Some(r) = s.reopen_max_s {
            so.reopen_max = std::time::Duration::from_secs_f64(r);
        }
        let m = &self.output.mavlink;
        let mut mo = mavlink::MavlinkOptions::default();
        if let Some(v) = m.system_id {
            mo.endpoint.system_id = v;
        }
        if let Some(v) = m.component_id {
            mo.endpoint.component_id = v;
        }
        if let Some(v) = m.heartbeat {
            mo.heartbeat = v;
        }
        let nonneg = |key: &str, v: Option<f64>, hi: f64| {
            number(&format!("output.mavlink.{key}"), v, (0.0, hi), "")?;
            Ok::<_, crate::Error>(v)
        };
        mo.position_std_m = nonneg("position_std_m", m.position_std_m, 1e3)?;
        mo.angle_std_deg = nonneg("angle_std_deg", m.angle_std_deg, 360.0)?;
        if mo.position_std_m.is_some() != mo.angle_std_deg.is_some() {
            return Err("output.mavlink.position_std_m/angle_std_deg: give both or neither".into());
        }
        mo.covariance =
            match m.covariance.as_deref() {
                None | Some("fix") => mavlink::CovarianceSource::Fix,
                Some("config") if mo.position_std_m.is_some() => mavlink::CovarianceSource::Config,
                Some("config") => return Err(
                    "output.mavlink.covariance = \"config\" needs position_std_m and angle_std_deg"
                        .into(),
                ),
                Some(o) => {
                    return Err(crate::invalid!(
                        "output.mavlink.covariance: \"{o}\" is not \"fix\" or \"config\""
                    ))
                }
            };
        if let Some(p) = &self.robot.plane {
            mo.plane = parse_plane(p).map_err(|e| crate::invalid!("robot.plane: {e}"))?;
        }
        Ok(crate::sink::SinkOptions {
            serial: so,
            mavlink: mo,
        })
    }

    /// Per-id lengths as (id, metres).
    pub fn lengths(&self) -> Vec<(u32, f64)> {
        self.markers
            .lengths
            .iter()
            .flatten()
            .filter_map(|(k, v)| k.trim().parse().ok().map(|id| (id, *v)))
            .collect()
    }
}

/// Marker sides: 0.1 mm .. 1 km.
const MARKER_LENGTH_M: (f64, f64) = (1e-4, 1e3);
/// Camera mount offsets from the robot origin, metres.
const MOUNT_M: (f64, f64) = (-1e3, 1e3);
/// MountSection angles, degrees (one turn either way).
const ANGLE_DEG: (f64, f64) = (-360.0, 360.0);

/// A finite number in `range` (inclusive), if given; the error names the key, range and unit.
fn number(key: &str, v: Option<f64>, range: (f64, f64), unit: &str) -> crate::Result<()> {
    match v {
        Some(x) if !(x.is_finite() && x >= range.0 && x <= range.1) => {
            let unit = if unit.is_empty() {
                String::new()
            } else {
                format!(" {unit}")
            };
            Err(crate::invalid!(
                "{key}: must be a number in [{}, {}]{unit}, got {x:?}",
                range.0,
                range.1
            ))
        }
        _ => Ok(()),
    }
}

/// Synthetic pacing: 0 (unpaced) or 0.01..1000 frames per second (a period of at most 100 s;
/// `--fps 1e-20` would ask for a 1e20 s sleep, which no `Duration` holds).
fn synthetic_fps(key: &str, v: Option<f64>) -> crate::Result<()> {
    match v {
        Some(f) if f != 0.0 && !(f.is_finite() && (0.01..=1000.0).contains(&f)) => {
            Err(crate::invalid!(
                "{key}: must be 0 (unpaced) or in [0.01, 1000] frames per second, got {f:?}"
            ))
        }
        _ => Ok(()),
    }
}

/// A positive, finite number of seconds (at most a day), if given.
fn seconds(key: &str, v: Option<f64>) -> crate::Result<()> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0 && x <= 86_400.0) => Err(crate::invalid!(
            "{key}: must be a number of seconds in (0, 86400], got {x}"
        )),
        _ => Ok(()),
    }
}

/// "z-up" or "wall-marker".
pub fn parse_plane(s: &str) -> crate::Result<crate::locate::GroundPlane> {
    match s {
        "z-up" => Ok(crate::locate::GroundPlane::ZUp),
        "wall-marker" => Ok(crate::locate::GroundPlane::WallMarker),
        o => Err(crate::invalid!("'{o}' is not \"z-up\" or \"wall-marker\"")),
    }
}
