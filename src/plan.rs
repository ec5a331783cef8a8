//! Config + command-line overrides → one validated plan of a run: the source, the pipeline's
//! stages, the sinks and the recorder, built by the library so that the CLI only parses and
//! wires. Every default comes from [`crate::defaults`]; every value was checked by
//! `Config::validate` (when loaded from a file) and is checked again here where a flag can
//! override it.
//!
//! Also the source factory shared by every command that reads frames ([`open_source`]).

use crate::config::{parse_plane, Config};
use crate::defaults;
use crate::detect::{Detector, DetectorParams};
use crate::dictionary::Dictionary;
use crate::geometry::camera::Camera;
use crate::geometry::camera_file::load_camera;
use crate::locate::{CameraMount, Localiser, LocaliserKind, LocateOptions};
use crate::map::MarkerMap;
use crate::pipeline::{Pipeline, RunOptions};
use crate::record::log_source::LogSource;
use crate::record::Recorder;
use crate::sink::{self, Sink};
use crate::source::images::ImageFolderSource;
use crate::source::raw_stream::RawStreamSource;
use crate::source::synthetic::{self, SyntheticOptions, SyntheticSource};
use crate::source::{parse_spec, FrameSource, SourceSpec};
use std::path::{Path, PathBuf};

/// What the command line may override in a run's configuration (each `None` / empty = the
/// config's value, else the default).
#[derive(Clone, Debug, Default)]
pub struct RunOverrides {
    pub source: Option<String>,
    pub frames: Option<u64>,
    pub outputs: Vec<String>,
    pub calibration: Option<PathBuf>,
    pub dict: Option<String>,
    pub length: Option<f64>,
    pub map: Option<PathBuf>,
    pub robot_offset: Option<String>,
    pub fps: Option<f64>,
    pub health_every: Option<f64>,
    pub record: Option<PathBuf>,
    /// `--tracking on|off` (None = the config's `[tracking] enabled`, else on).
    pub tracking: Option<bool>,
    /// `--no-wait-for-devices` = Some(false); None = the config's `wait_for_devices` (true).
    pub wait_for_devices: Option<bool>,
    /// The run's stop flag: ends a wait for a device (then `build` returns None).
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

/// A run, ready to go: [`crate::pipeline::run`] takes it apart.
pub struct RunPlan {
    pub source: Box<dyn FrameSource>,
    pub pipeline: Pipeline,
    /// The outputs, and the recorder's handle last when recording.
    pub sinks: Vec<Box<dyn Sink>>,
    /// The recording's writer thread (its handle is among `sinks`); finish it after the run.
    pub recorder: Option<Recorder>,
    pub options: RunOptions,
}

impl RunPlan {
    /// Build every stage of a run from `cfg` with `o` on top. None: stopped while waiting for
    /// a device (`wait_for_devices`).
    pub fn build(cfg: &Config, o: &RunOverrides) -> crate::Result<Option<Self>> {
        let wait = o
            .wait_for_devices
            .unwrap_or(cfg.wait_for_devices.unwrap_or(true));
        let stop = o.stop.clone().unwrap_or_default();
        let spec_text = o
            .source
            .clone()
            .or(cfg.source.spec.clone())
            .unwrap_or_else(|| defaults::SOURCE.into());
        let spec = parse_spec(&spec_text).map_err(|e| crate::invalid!("--source: {e}"))?;
        let frames = o.frames.or(cfg.source.frames);
        let synthetic = matches!(spec, SourceSpec::Synthetic | SourceSpec::SyntheticWalk)
            .then(|| synthetic_options(cfg, o, frames));
        let open = || open_source(&spec, cfg, synthetic.as_ref());
        let (source, frame_size) = match &spec {
            SourceSpec::Images(p) | SourceSpec::Log(p) | SourceSpec::V4l2(p) if wait => {
                match wait_for_device(&p.display().to_string(), &stop, open) {
                    Some(s) => s,
                    None => return Ok(None),
                }
            }
            _ => open()?,
        };
        let camera = run_camera(cfg, o, synthetic.as_ref(), frame_size)?;
        let builtin = match (&spec, &synthetic) {
            (SourceSpec::SyntheticWalk, Some(s)) => Some((
                synthetic::walk(s)?.map,
                crate::locate::CameraMount::default(),
            )),
            (_, Some(_)) => Some((synthetic::builtin_map(), synthetic::builtin_mount())),
            _ => None,
        };
        let localiser = run_localiser(cfg, o, builtin)?;
        let params = cfg
            .detector_params(DetectorParams::default())
            .map_err(|e| crate::invalid!("detector: {e}"))?;
        let dict = Dictionary::resolve(
            o.dict
                .as_deref()
                .or(cfg.markers.dictionary.as_deref())
                .unwrap_or(defaults::DICTIONARY),
        )?;
        let detector = Detector::new(vec![dict], params)?;
        let tracking = cfg.tracking_params(o.tracking)?;
        let pipeline =
            Pipeline::from_stages(detector, camera, localiser).with_tracking(tracking)?;
        let mut sinks = open_sinks_waiting(cfg, &o.outputs, wait)?;
        let recorder = match o.record.clone().or(cfg.record.dir.clone()) {
            Some(dir) => {
                let opts = cfg
                    .record
                    .options(dir)
                    .map_err(|e| crate::invalid!("{e}"))?;
                let setup = pipeline.setup(source.describe(), &opts);
                let (w, h) = (
                    pipeline.camera.width as usize,
                    pipeline.camera.height as usize,
                );
                let what = opts.dir.display().to_string();
                let start = || Recorder::start(opts.clone(), setup.clone(), w, h);
                let r = if wait {
                    match wait_for_device(&what, &stop, start) {
                        Some(r) => r,
                        None => return Ok(None),
                    }
                } else {
                    start()?
                };
                sinks.push(Box::new(r.handle()));
                Some(r)
            }
            None => None,
        };
        let health_every_s = o
            .health_every
            .or(cfg.health.every_s)
            .unwrap_or(defaults::HEALTH_EVERY_S);
        if !(health_every_s.is_finite() && health_every_s >= 0.0) {
            crate::fail!("--health-every: must be a number of seconds >= 0, got {health_every_s}");
        }
        Ok(Some(Self {
            source,
            pipeline,
            sinks,
            recorder,
            options: RunOptions {
                health_every_s,
                max_frames: frames,
                ..RunOptions::default()
            },
        }))
    }
}

/// `wait_for_devices`: retry `open` with the unplug back-off until it works (Some) or the run
/// is stopped (None), with `waiting for WHAT (N s): why` on stderr.
fn wait_for_device<T>(
    what: &str,
    stop: &std::sync::atomic::AtomicBool,
    mut open: impl FnMut() -> crate::Result<T>,
) -> Option<T> {
    let opts = crate::fault::WaitOptions::default();
    crate::fault::wait_for(what, stop, &opts, || {
        open().map_err(|e| crate::invalid!("{e:#}"))
    })
}

fn synthetic_options(cfg: &Config, o: &RunOverrides, frames: Option<u64>) -> SyntheticOptions {
    let syn = &cfg.source.synthetic;
    SyntheticOptions {
        width: syn.width.unwrap_or(defaults::SYNTHETIC_WIDTH),
        height: syn.height.unwrap_or(defaults::SYNTHETIC_HEIGHT),
        fps: o.fps.or(syn.fps).unwrap_or(defaults::SYNTHETIC_FPS),
        frames: Some(frames.unwrap_or(defaults::SYNTHETIC_FRAMES)),
        unique: syn.unique.unwrap_or(defaults::SYNTHETIC_UNIQUE),
        seed: syn.seed.unwrap_or(defaults::SYNTHETIC_SEED),
    }
}

/// A source and its frame size when known before the first frame.
pub type OpenedSource = (Box<dyn FrameSource>, Option<(usize, usize)>);

/// Open any source: `synthetic` needs its options (None: refused, for commands that want a
/// camera-like source — the synthetic scene shows markers, not a calibration board).
pub fn open_source(
    spec: &SourceSpec,
    cfg: &Config,
    synthetic: Option<&SyntheticOptions>,
) -> crate::Result<OpenedSource> {
    Ok(match spec {
        SourceSpec::Synthetic | SourceSpec::SyntheticWalk => match synthetic {
            Some(s) => (
                Box::new(if *spec == SourceSpec::SyntheticWalk {
                    SyntheticSource::walk(s.clone())?
                } else {
                    SyntheticSource::new(s.clone())?
                }),
                Some((s.width, s.height)),
            ),
            None => crate::fail!(
                "the synthetic source renders a localisation scene, not a calibration board; \
                 use images:DIR (e.g. from `markerloc synth-board`), stdin:WxH:FMT or a camera"
            ),
        },
        SourceSpec::Images(dir) => (Box::new(ImageFolderSource::open(dir)?), None),
        SourceSpec::Log(path) => (Box::new(LogSource::open(path)?), None),
        SourceSpec::Stdin {
            width,
            height,
            format,
        } => (
            Box::new(RawStreamSource::new(
                std::io::stdin(),
                *width,
                *height,
                *format,
                "stdin",
            )),
            Some((*width, *height)),
        ),
        SourceSpec::V4l2(device) => open_v4l2(cfg, device)?,
    })
}

/// A camera-like source with default settings (live calibration, arm capture).
pub fn open_camera(spec: &SourceSpec) -> crate::Result<Box<dyn FrameSource>> {
    Ok(open_source(spec, &Config::default(), None)?.0)
}

/// A V4L2 camera with the config's `[source.v4l2]` settings; the negotiated size sizes the
/// calibration.
#[cfg(feature = "v4l2")]
fn open_v4l2(cfg: &Config, device: &Path) -> crate::Result<OpenedSource> {
    let opts = cfg
        .v4l2_options(device)
        .map_err(|e| crate::invalid!("{e}"))?;
    let src = crate::source::v4l2::V4l2Source::open(opts)?;
    let n = src.negotiated();
    let size = (n.width as usize, n.height as usize);
    Ok((Box::new(src), Some(size)))
}

#[cfg(not(feature = "v4l2"))]
fn open_v4l2(_cfg: &Config, device: &Path) -> crate::Result<OpenedSource> {
    crate::fail!(
        "--source v4l2:{}: this markerloc was built without the `v4l2` feature; rebuild with it, or use stdin:WxH:FMT",
        device.display()
    )
}

/// The synthetic source's own exact camera, or the calibration file scaled to the frame size.
fn run_camera(
    cfg: &Config,
    o: &RunOverrides,
    synthetic: Option<&SyntheticOptions>,
    frame_size: Option<(usize, usize)>,
) -> crate::Result<Camera> {
    let calibration = o.calibration.clone().or(cfg.camera.calibration.clone());
    if let Some(s) = synthetic {
        if calibration.is_some() {
            eprintln!(
                "markerloc: synthetic source: using its own exact camera, not the calibration file"
            );
        }
        return synthetic::pipeline_camera(s.width, s.height);
    }
    let Some(p) = calibration else {
        crate::fail!("a camera source needs a calibration: --calibration FILE or [camera] calibration in the config");
    };
    let c = load_camera(&p)?;
    match frame_size {
        Some((w, h)) => c
            .for_image(w as u32, h as u32)
            .map_err(|e| crate::invalid!("{}: {e}", p.display())),
        None => Ok(c),
    }
}

/// A marker map (file, or the synthetic scene's built-in one, given with its mount as `builtin`)
/// or single markers of a known side.
fn run_localiser(
    cfg: &Config,
    o: &RunOverrides,
    builtin: Option<(MarkerMap, CameraMount)>,
) -> crate::Result<Localiser> {
    let is_synthetic = builtin.is_some();
    let (builtin_map, builtin_mount) = builtin.unzip();
    let map_path = o.map.clone().or(cfg.markers.map.clone());
    let length = o.length.or(cfg.markers.length);
    if let Some(l) = length {
        check_length(l)?;
    }
    let kind = match (&map_path, length, is_synthetic) {
        (Some(p), _, _) => LocaliserKind::Map(Box::new(MarkerMap::load(p)?)),
        (None, None, true) => LocaliserKind::Map(Box::new(builtin_map.unwrap_or_default())),
        (None, Some(l), _) => LocaliserKind::SingleMarker {
            length: l,
            lengths: cfg.lengths(),
            plane: cfg
                .robot
                .plane
                .as_deref()
                .map(parse_plane)
                .transpose()
                .map_err(|e| crate::invalid!("robot.plane: {e}"))?
                .unwrap_or_default(),
        },
        (None, None, false) => crate::fail!(
            "no marker size: give --length METRES, [markers] length, or a map (--map / [markers] map)"
        ),
    };
    let mount = match (&o.robot_offset, &cfg.robot.camera_to_robot) {
        (Some(s), _) => {
            CameraMount::parse(s).map_err(|e| crate::invalid!("--robot-offset: {e}"))?
        }
        (None, Some(m)) => {
            CameraMount::forward_facing_rpy_deg([m.x, m.y, m.z], [m.roll, m.pitch, m.yaw])
        }
        (None, None) if is_synthetic => builtin_mount.unwrap_or_default(),
        (None, None) => CameraMount::default(),
    };
    let mut locate = LocateOptions::default();
    if let Some(v) = cfg.pose.max_reproj_px {
        locate.pose.max_reproj_px = v;
    }
    if let Some(v) = cfg.pose.ambiguity_threshold {
        locate.pose.ambiguity_threshold = v;
    }
    if let Some(v) = cfg.pose.pixel_sigma_px {
        locate.pose.pixel_sigma_px = v;
    }
    if let Some(v) = cfg.pose.pixel_sigma_side_exponent {
        locate.pose.pixel_sigma_side_exponent = v;
    }
    Ok(Localiser::new(kind, mount, locate))
}

/// A marker side length: a positive, finite number of metres (`--length` of every command).
pub fn check_length(l: f64) -> crate::Result<f64> {
    if !(l.is_finite() && l > 0.0) {
        crate::fail!("--length: must be a positive number of metres, got {l}");
    }
    Ok(l)
}

/// The outputs: the given specs, else the config's, else [`defaults::OUTPUT`].
pub fn open_sinks(cfg: &Config, specs: &[String]) -> crate::Result<Vec<Box<dyn Sink>>> {
    open_sinks_waiting(cfg, specs, false)
}

/// [`open_sinks`]; with `wait`, a serial port missing at start is waited for by its link.
pub fn open_sinks_waiting(
    cfg: &Config,
    specs: &[String],
    wait: bool,
) -> crate::Result<Vec<Box<dyn Sink>>> {
    let specs: Vec<String> = if !specs.is_empty() {
        specs.to_vec()
    } else {
        cfg.output
            .targets
            .clone()
            .unwrap_or_else(|| vec![defaults::OUTPUT.into()])
    };
    let mut sink_options = cfg.sink_options().map_err(|e| crate::invalid!("{e}"))?;
    sink_options.serial.wait_for_device = wait;
    specs
        .iter()
        .map(|s| sink::open_with(s, &sink_options))
        .collect()
}
