//! `markerloc map build` / `markerloc map check`: marker maps from a walk of images (or a
//! recording), and the check of a map against new images. The work is `markerloc::mapping`;
//! this file only reads the frames, detects, and writes the results.

use super::common::{build_detector, DetectorArgs, ImageArgs};
use markerloc::config::Config;
use markerloc::geometry::camera::Camera;
use markerloc::geometry::load_camera;
use markerloc::map::MarkerMap;
use markerloc::mapping::{
    build_map, check_map, BuildOptions, CheckOptions, Gauge, Lengths, Placement, Sighting,
};
use markerloc::plan::check_length;
use markerloc::record::reader::LogReader;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Subcommand, Debug)]
pub enum MapCommand {
    Build(Box<BuildArgs>),
    Check(Box<CheckArgs>),
}

/// Build a marker map from a walk: every marker's pose in one world frame, with its σ.
///
/// Take images (or a `run --record` recording) walking past the markers so that each marker is
/// seen together with others, from several angles — or map live from a camera (--source). The
/// world frame is --origin's marker, or the markers of --anchors held at their known poses
/// (a map file with just those markers), or else the most seen marker. Writes the map TOML that `run --map` and `locate --map` read,
/// each marker with `sigma = [σ_position_m, σ_angle_deg]`, and prints a JSON report (frames
/// per marker, residuals, markers seen in one view only, rejected frames, components).
///
/// Examples:
///   markerloc map build --camera cam.yml --dict 4x4_50 --length 0.15 --origin 0 walk/*.png -o map.toml
///   markerloc map build --camera cam.yml --dict 4x4_50 --length 0.15 --log rec/ --planar floor -o map.toml
///   markerloc map build --camera cam.yml --dict 4x4_50 --length 0.15 walk/*.png -o map.toml --svg map.svg
///   markerloc map build --camera cam.yml --dict 4x4_50 --length 0.15 --source v4l2:/dev/video0 --frames 3600 --anchors known.toml -o map.toml
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct BuildArgs {
    /// Camera calibration (OpenCV FileStorage YAML or ROS camera_info YAML).
    #[arg(long, value_name = "CAM.yml")]
    pub camera: PathBuf,
    /// Marker side length, metres (black border outer edge), for every marker without its own
    /// length in --config (`[markers] lengths`) or --anchors (`length`).
    #[arg(long, value_name = "M")]
    pub length: Option<f64>,
    /// `run`'s configuration: its `[markers] length` and per-id `[markers] lengths` size the
    /// markers (--length wins for the default).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub image: ImageArgs,
    /// This marker's frame is the world (default: the most seen marker).
    #[arg(long, value_name = "ID", conflicts_with = "anchors")]
    pub origin: Option<u32>,
    /// Markers with known world poses (a map file: TOML or JSON as `run --map` reads), held
    /// there: the built map is in their world.
    #[arg(long, value_name = "known.toml")]
    pub anchors: Option<PathBuf>,
    /// Markers known to lie on the floor (z = 0) or to hang upright on walls.
    #[arg(long, value_enum)]
    pub planar: Option<PlanarArg>,
    /// A recording (`run --record` folder or .mcap file) instead of images.
    #[arg(long, value_name = "DIR", conflicts_with = "images")]
    pub log: Option<PathBuf>,
    #[command(flatten)]
    pub live: LiveArgs,
    /// The map file to write.
    #[arg(short, long, value_name = "MAP.toml")]
    pub output: PathBuf,
    /// Also write a top view of the map (markers, camera path, σ ellipses) as SVG.
    #[arg(long, value_name = "FILE.svg")]
    pub svg: Option<PathBuf>,
    /// The same top view as a PNG (100 px per metre; grid, camera path, markers with their
    /// facing tick and σ ellipse).
    #[arg(long, value_name = "FILE.png")]
    pub png: Option<PathBuf>,
    #[arg(value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
}

/// A live source instead of images or a recording.
#[derive(clap::Args, Debug)]
pub struct LiveArgs {
    /// Frames from a camera: v4l2:/dev/videoN | stdin:WxH:yuv420|gray (e.g. from rpicam-vid),
    /// as `run --source` takes them; the walk ends after --frames or when the source ends.
    #[arg(long, value_name = "SPEC", conflicts_with_all = ["images", "log"])]
    pub source: Option<String>,
    /// Frames to take from --source.
    #[arg(long, value_name = "N", default_value_t = 3600, requires = "source")]
    pub frames: u64,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum PlanarArg {
    Floor,
    Vertical,
}

/// Check a map against new images: reprojection residuals per marker; markers that moved since
/// the map was made are named (JSON on stdout; exit 1 when one moved).
///
/// Example:
///   markerloc map check --camera cam.yml --dict 4x4_50 --map map.toml today/*.png
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct CheckArgs {
    #[arg(long, value_name = "CAM.yml")]
    pub camera: PathBuf,
    #[arg(long, value_name = "MAP.toml")]
    pub map: PathBuf,
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub image: ImageArgs,
    /// A marker whose median residual exceeds this many pixels has moved.
    #[arg(long, default_value_t = 3.0, value_name = "PX")]
    pub moved_px: f64,
    #[arg(long, value_name = "DIR", conflicts_with = "images")]
    pub log: Option<PathBuf>,
    #[arg(value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
}

pub fn run(cmd: MapCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        MapCommand::Build(a) => build(*a),
        MapCommand::Check(a) => check(*a),
    }
}

fn build(args: BuildArgs) -> anyhow::Result<ExitCode> {
    let known = args.anchors.as_deref().map(MarkerMap::load).transpose()?;
    let config = args.config.as_deref().map(Config::load).transpose()?;
    let lengths = marker_lengths(args.length, config.as_ref(), known.as_ref())?;
    let gauge = match (&known, args.origin) {
        (Some(known), _) => {
            if known.markers.is_empty() {
                anyhow::bail!("--anchors: no markers in the file");
            }
            let poses = known.markers.iter();
            Gauge::Anchors(poses.map(|(id, m)| (*id, m.world_from_marker)).collect())
        }
        (None, Some(id)) => Gauge::Origin(id),
        (None, None) => Gauge::MostSeen,
    };
    let frames_from = match &args.live.source {
        Some(spec) => Frames::Live(spec, args.live.frames),
        None => Frames::Files(args.log.as_deref(), &args.images),
    };
    let (obs, frames, camera) = observe(&args.camera, &args.detector, &args.image, frames_from)?;
    let opts = BuildOptions {
        gauge,
        placement: match args.planar {
            None => Placement::Free,
            Some(PlanarArg::Floor) => Placement::Floor,
            Some(PlanarArg::Vertical) => Placement::Vertical,
        },
        ..BuildOptions::default()
    };
    let built = build_map(&obs, frames, &camera, &lengths, &opts)?;
    let map = built.marker_map(&lengths);
    std::fs::write(&args.output, map.to_toml_string())
        .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", args.output.display()))?;
    if args.svg.is_some() || args.png.is_some() {
        let tv = markerloc::mapping::svg::TopView::of(&built, &lengths);
        if let Some(p) = &args.svg {
            std::fs::write(p, markerloc::mapping::svg::svg_of(&tv))
                .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", p.display()))?;
        }
        if let Some(p) = &args.png {
            let (canvas, _) = markerloc::mapping::top_png::render(&tv);
            markerloc::image::io::save_rgb(canvas.width, canvas.height, canvas.rgb, p)?;
        }
    }
    let mut report = serde_json::to_value(&built.report)?;
    report["map"] = args.output.display().to_string().into();
    println!("{report}");
    Ok(ExitCode::SUCCESS)
}

/// Side lengths: the default from --length, else the config's `[markers] length`, else the
/// anchors' `default_length`; per id from the config's `[markers] lengths`, then the anchors'
/// own `length` (a measured anchor is what it says).
fn marker_lengths(
    length: Option<f64>,
    config: Option<&Config>,
    anchors: Option<&MarkerMap>,
) -> anyhow::Result<Lengths> {
    let default = length
        .or(config.and_then(|c| c.markers.length))
        .or(anchors.and_then(|a| a.default_length))
        .ok_or_else(|| {
            anyhow::anyhow!(
                "no marker size: give --length METRES, --config with [markers] length, or --anchors with default_length"
            )
        })?;
    let mut lengths = Lengths::uniform(check_length(default)?);
    for (id, l) in config.map(Config::lengths).unwrap_or_default() {
        lengths.per_id.insert(id, check_length(l)?);
    }
    for (id, m) in anchors.iter().flat_map(|a| &a.markers) {
        if let Some(l) = m.length {
            lengths.per_id.insert(*id, check_length(l)?);
        }
    }
    Ok(lengths)
}

fn check(args: CheckArgs) -> anyhow::Result<ExitCode> {
    if !(args.moved_px.is_finite() && args.moved_px > 0.0) {
        anyhow::bail!("--moved-px: must be a positive number of pixels");
    }
    let map = MarkerMap::load(&args.map)?;
    let frames_from = Frames::Files(args.log.as_deref(), &args.images);
    let (obs, frames, camera) = observe(&args.camera, &args.detector, &args.image, frames_from)?;
    let opts = CheckOptions {
        moved_px: args.moved_px,
        ..CheckOptions::default()
    };
    let report = check_map(&obs, frames, &camera, &map, &opts);
    println!("{}", serde_json::to_string(&report)?);
    Ok(if report.moved.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// Where the walk's frames come from.
enum Frames<'a> {
    /// A recording, else image files.
    Files(Option<&'a Path>, &'a [PathBuf]),
    /// A camera spec and how many frames to take from it.
    Live(&'a str, u64),
}

/// Detect every frame (images, a recording's frames or a live source's) into observations; the
/// camera is scaled to the frames' size.
fn observe(
    camera_file: &Path,
    detector_args: &DetectorArgs,
    image_args: &ImageArgs,
    from: Frames,
) -> anyhow::Result<(Vec<Sighting>, usize, Camera)> {
    let calib = load_camera(camera_file)?;
    let mut detector = build_detector(detector_args)?;
    let mut obs = Vec::new();
    let mut camera: Option<Camera> = None;
    let mut frames = 0usize;
    let mut add = |img: &markerloc::image::GrayImage| -> anyhow::Result<()> {
        if camera.is_none() {
            let c = calib
                .for_image(img.width() as u32, img.height() as u32)
                .map_err(|e| anyhow::anyhow!("{}: {e}", camera_file.display()))?;
            camera = Some(c);
        }
        for m in detector.detect(img.view()?) {
            obs.push(Sighting {
                frame: frames,
                id: m.id,
                corners: m.corners.map(|p| [p[0] as f64, p[1] as f64]),
            });
        }
        frames += 1;
        Ok(())
    };
    let total = match &from {
        Frames::Files(_, images) => images.len() as u64,
        Frames::Live(_, n) => *n,
    };
    let bar = indicatif::ProgressBar::new(total);
    bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
    match from {
        Frames::Live(spec, n) => {
            let spec = markerloc::source::parse_spec(spec)?;
            let mut source = markerloc::plan::open_camera(&spec)?;
            let mut frame = markerloc::frame::Frame::empty();
            let mut taken = 0u64;
            while taken < n && source.fill(&mut frame)? {
                add(&frame.image)?;
                taken += 1;
                bar.inc(1);
            }
        }
        Frames::Files(Some(dir), _) => {
            let mut reader = LogReader::open(dir)?;
            while let Some(f) = reader.next_frame() {
                if let Some(img) = &f.image {
                    add(img)?;
                }
                bar.inc(1);
            }
        }
        Frames::Files(None, images) => {
            if images.is_empty() {
                anyhow::bail!("no frames: give IMAGE files, --log DIR or --source SPEC");
            }
            for p in images {
                let img = image_args.load(p)?.image;
                add(&img)?;
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    let camera = camera.ok_or_else(|| anyhow::anyhow!("no frame with pixels was read"))?;
    Ok((obs, frames, camera))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_come_from_the_flag_the_config_and_the_anchors() {
        let cfg =
            Config::from_toml_str("[markers]\nlength = 0.2\nlengths = { 7 = 0.05 }\n").unwrap();
        let anchors = MarkerMap::from_toml_str(
            "default_length = 0.3\n[markers.9]\nposition = [0, 0, 0]\nrpy_deg = [0, 0, 0]\nlength = 0.12\n",
        )
        .unwrap();
        let l = marker_lengths(None, Some(&cfg), Some(&anchors)).unwrap();
        assert_eq!(
            (l.default, l.of(7), l.of(9), l.of(1)),
            (0.2, 0.05, 0.12, 0.2)
        );
        let l = marker_lengths(Some(0.1), Some(&cfg), None).unwrap();
        assert_eq!((l.default, l.of(7)), (0.1, 0.05));
        assert_eq!(
            marker_lengths(None, None, Some(&anchors)).unwrap().default,
            0.3
        );
        let e = marker_lengths(None, None, None).unwrap_err().to_string();
        assert!(e.starts_with("no marker size"), "{e}");
        assert!(marker_lengths(Some(-1.0), None, None).is_err());
    }
}
