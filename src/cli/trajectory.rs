//! `markerloc trajectory`: the fill trajectory of a rectangle given in marker coordinates, as
//! robot base-frame waypoints (CSV/JSON), with a preview, optionally sent to the controller.

use super::common::{build_detector, DetectorArgs};
use super::robot_args::{secs, RestArgs};
use markerloc::arm::handeye_file::read_handeye;
use markerloc::arm::limits::{MotionLimits, MotionPoint};
use markerloc::arm::pose_format::{read_poses, PoseFileOptions, PoseFormat, RotationFormat};
use markerloc::arm::tcp_sender::{send_targets, AckRule, LineTemplate, ReplyPattern, SentTarget};
use markerloc::arm::trajectory::{plan_fill, FillSpec, RasterDirection, Trajectory};
use markerloc::arm::trajectory_preview::{draw_on_camera, marker_plane_svg};
use markerloc::arm::workplace::{marker_in_base, read_workplace};
use markerloc::geometry::load_camera;
use markerloc::geometry::se3::{EulerOrder, Pose};
use markerloc::image::draw::Canvas;
use markerloc::pose::{estimate_marker_pose, PoseOptions};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Plan a raster (boustrophedon) fill of a rectangle given in marker coordinates and write the
/// waypoints in the robot base frame.
///
/// The marker (workplace) pose T_m^b comes from a workplace.json (`--workplace`), or from an
/// image of the marker (`--image` with `--camera --dict --length`, the camera's place on the
/// arm `--handeye`, and the robot pose at that image: `--robot URL` live, `--poses POSES.csv`,
/// or `--robot-pose x,y,z,qw,qx,qy,qz` in metres).
/// Marker frame: x right, y up, z out of the marker (OpenCV). All lengths in mm, angles in deg.
/// Waypoints are the end-effector pose T_e^b that puts the tool centre on the path (the TCP
/// itself when no --tool-offset is given), tool z pointing into the surface.
/// Stdout: one JSON object (passes, waypoint count, length, duration, corners in base).
///
/// Examples:
///   markerloc trajectory --workplace workplace.json --corner 30,-20 --size 200x100 --spacing 10 -o fill.csv --preview fill.svg
///   markerloc trajectory --workplace wp.json --corner 0,0 --size 200x100 --spacing 10 --send 192.168.0.2:23 --template kawasaki \
///       --workspace 200,-400,0,900,400,600 --ack '>'
/// Before anything is sent, every waypoint must lie in --workspace (mm, base frame), every speed
/// within --max-speed and every move within --max-step; each line then needs a reply matching
/// --ack (any other reply stops the trajectory, naming the waypoint and the reply).
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// workplace.json (or any JSON with a "T_m_b" 4x4 in metres): the marker in the base.
    #[arg(long, value_name = "FILE", conflicts_with = "image")]
    pub workplace: Option<PathBuf>,
    /// An image of the marker, to measure T_m^b now (needs --camera, --dict, --length, --handeye).
    #[arg(long, value_name = "IMAGE")]
    pub image: Option<PathBuf>,
    #[arg(long, value_name = "CAM.yml", requires = "image")]
    pub camera: Option<PathBuf>,
    /// Marker side length in metres (with --image).
    #[arg(long, value_name = "M", requires = "image", value_parser = super::common::parse_length)]
    pub length: Option<f64>,
    /// Which marker id is the workplace marker (default: the only one seen).
    #[arg(long, value_name = "ID")]
    pub id: Option<u32>,
    #[arg(long, value_name = "handeye.json", requires = "image")]
    pub handeye: Option<PathBuf>,
    /// The robot pose T_e^b at --image: x,y,z,qw,qx,qy,qz (metres).
    #[arg(long, value_name = "x,y,z,qw,qx,qy,qz", allow_hyphen_values = true)]
    pub robot_pose: Option<String>,
    /// The robot pose at --image from a POSES file (row matched by the image's name).
    #[arg(long, value_name = "POSES.csv")]
    pub poses: Option<PathBuf>,
    #[command(flatten)]
    pub rest: RestArgs,
    /// Dictionary of the marker in --image (an OpenCV name or a dictionary file).
    #[arg(long, value_name = "D", requires = "image")]
    pub dict: Option<String>,

    /// The rectangle's first corner relative to the marker centre, mm (x,y in the marker plane).
    #[arg(long, value_name = "X,Y", allow_hyphen_values = true)]
    pub corner: String,
    /// Width (along the rectangle's x) and height (along its y), mm.
    #[arg(long, value_name = "WxH")]
    pub size: String,
    /// Rotation of the rectangle's x edge from the marker's x axis, degrees (counter-clockwise).
    #[arg(
        long,
        default_value_t = 0.0,
        value_name = "DEG",
        allow_hyphen_values = true
    )]
    pub rotation: f64,
    /// Distance between passes, mm.
    #[arg(long, value_name = "MM")]
    pub spacing: f64,
    /// Passes run along the rectangle's x edge (x) or its y edge (y).
    #[arg(long, default_value = "x", value_parser = ["x", "y"])]
    pub direction: String,
    /// Tool height above the surface while filling, mm.
    #[arg(long, default_value_t = 0.0, value_name = "MM")]
    pub standoff: f64,
    /// Height of the first waypoint above the surface, mm.
    #[arg(long, default_value_t = 50.0, value_name = "MM")]
    pub approach: f64,
    /// Height of the last waypoint above the surface, mm.
    #[arg(long, default_value_t = 50.0, value_name = "MM")]
    pub retreat: f64,
    /// Fill speed, mm/s.
    #[arg(long, default_value_t = 50.0, value_name = "MM/S")]
    pub speed: f64,
    /// Approach/retreat speed, mm/s (default: the fill speed).
    #[arg(long, value_name = "MM/S")]
    pub travel_speed: Option<f64>,
    /// The tool centre in the end-effector frame: x,y,z mm [,rx,ry,rz rotation vector, deg].
    #[arg(long, value_name = "x,y,z[,rx,ry,rz]", allow_hyphen_values = true)]
    pub tool_offset: Option<String>,

    /// Waypoints file: .csv or .json.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Preview: .svg (the marker plane, true scale) or .png/.jpg (over --image, projected).
    #[arg(long, value_name = "FILE")]
    pub preview: Option<PathBuf>,
    /// Send the waypoints to HOST:PORT as text lines, each acknowledged.
    #[arg(long, value_name = "HOST:PORT")]
    pub send: Option<String>,
    /// Print the lines that would be sent, send nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Line template ("kawasaki" = DO LMOVE TRANS(x,y,z,o,a,t)), or text with {x} {y} {z}
    /// {qw} {qx} {qy} {qz} {rx} {ry} {rz} {a1} {a2} {a3} {speed} {i} {n} {kind}, {f:.N} for N decimals.
    #[arg(long, default_value = "kawasaki", value_name = "TEMPLATE")]
    pub template: String,
    /// Units and Euler order of a custom template (e.g. mm,deg,euler:ZYX).
    #[arg(long, default_value = "mm,deg,euler:ZYZ", value_name = "FORMAT")]
    pub template_format: String,
    /// Lines sent (and acknowledged) before the waypoints, e.g. "DO SPEED 50 MM/S ALWAYS".
    #[arg(long, value_name = "LINE")]
    pub preamble: Vec<String>,
    /// The positive acknowledgment: a pattern matched against the whole reply line (`*` any
    /// text, `?` one character). Any other reply (not the echo) stops the trajectory.
    #[arg(long, default_value = ">", value_name = "PATTERN")]
    pub ack: String,
    /// A reply matching this is reported as a refusal (it stops the trajectory like any
    /// other non-acknowledgment; empty: no refusal pattern).
    #[arg(long, default_value = "*ERROR*", value_name = "PATTERN")]
    pub ack_error: String,
    /// The box every waypoint (flange and tool centre) must stay in, robot base frame, mm:
    /// x0,y0,z0,x1,y1,z1 (opposite corners). Required with --send; checked before the first
    /// line is sent.
    #[arg(long, value_name = "X0,Y0,Z0,X1,Y1,Z1", allow_hyphen_values = true)]
    pub workspace: Option<String>,
    /// Highest speed of any waypoint, mm/s (checked before sending).
    #[arg(long, default_value_t = 250.0, value_name = "MM/S")]
    pub max_speed: f64,
    /// Longest straight move between consecutive waypoints, mm (checked before sending).
    #[arg(long, default_value_t = 300.0, value_name = "MM")]
    pub max_step: f64,
    /// Deadline for each acknowledgment, seconds.
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub ack_timeout: f64,
}

fn pair(name: &str, s: &str, sep: char) -> anyhow::Result<[f64; 2]> {
    let v: Vec<f64> = s
        .split(sep)
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("{name} '{s}': expected two numbers separated by '{sep}'"))?;
    match v[..] {
        [a, b] if a.is_finite() && b.is_finite() => Ok([a, b]),
        _ => anyhow::bail!("{name} '{s}': expected two numbers separated by '{sep}'"),
    }
}

fn numbers(name: &str, s: &str) -> anyhow::Result<Vec<f64>> {
    s.split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("{name} '{s}': expected comma-separated numbers"))
}

fn tool_pose(s: Option<&str>) -> anyhow::Result<Pose> {
    let Some(s) = s else {
        return Ok(Pose::identity());
    };
    let v = numbers("--tool-offset", s)?;
    let fmt = PoseFormat::parse("mm,deg,rvec").expect("valid");
    let r = match v.len() {
        3 => vec![0.0; 3],
        6 => v[3..].to_vec(),
        n => anyhow::bail!("--tool-offset '{s}': expected 3 or 6 numbers, got {n}"),
    };
    fmt.pose([v[0], v[1], v[2]], &r)
        .map_err(|e| anyhow::anyhow!("--tool-offset: {e}"))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let corner = pair("--corner", &args.corner, ',')?;
    let size = pair("--size", &args.size, 'x')?;
    let mm = 1e-3;
    let spec = FillSpec {
        corner: [corner[0] * mm, corner[1] * mm],
        width: size[0] * mm,
        height: size[1] * mm,
        rotation: args.rotation.to_radians(),
        spacing: args.spacing * mm,
        direction: if args.direction == "y" {
            RasterDirection::Y
        } else {
            RasterDirection::X
        },
        standoff: args.standoff * mm,
        approach_height: args.approach * mm,
        retreat_height: args.retreat * mm,
        speed: args.speed * mm,
        travel_speed: args.travel_speed.unwrap_or(args.speed) * mm,
        tool: tool_pose(args.tool_offset.as_deref())?,
    };
    let view = marker_pose(&args)?;
    let tr = plan_fill(&spec, &view.holder_from_marker)?;

    if let Some(out) = &args.output {
        write_waypoints(out, &tr)?;
    }
    if let Some(p) = &args.preview {
        write_preview(p, &tr, &view, args.length)?;
    }
    let summary = json!({
        "passes": tr.passes,
        "waypoints": tr.waypoints.len(),
        "length_mm": tr.length * 1e3,
        "duration_s": tr.duration,
        "T_m_b": markerloc::arm::pose_format::pose_to_matrix(&view.holder_from_marker),
        "corners_base_m": tr.corners_base.iter().map(|c| [c.x, c.y, c.z]).collect::<Vec<_>>(),
    });
    if args.send.is_some() || args.dry_run {
        send(&args, &tr)?;
    }
    println!("{summary}");
    Ok(ExitCode::SUCCESS)
}

/// T_m^b and, when it was measured in an image, what is needed to draw over that image.
struct MarkerView {
    holder_from_marker: Pose,
    image: Option<(
        markerloc::image::GrayImage,
        markerloc::geometry::Camera,
        Pose,
    )>,
}

fn marker_pose(args: &Args) -> anyhow::Result<MarkerView> {
    if let Some(w) = &args.workplace {
        return Ok(MarkerView {
            holder_from_marker: read_workplace(w)?,
            image: None,
        });
    }
    let Some(image) = &args.image else {
        anyhow::bail!("give the marker pose: --workplace FILE, or --image IMG with --camera, --dict, --length, --handeye and the robot pose");
    };
    let need = |o: Option<&PathBuf>, n: &str| {
        o.cloned()
            .ok_or_else(|| anyhow::anyhow!("--image needs {n}"))
    };
    let cam_path = need(args.camera.as_ref(), "--camera")?;
    let he_path = need(args.handeye.as_ref(), "--handeye")?;
    let length = args
        .length
        .ok_or_else(|| anyhow::anyhow!("--image needs --length (marker side, metres, > 0)"))?;
    let det_args = DetectorArgs {
        dict: vec![args
            .dict
            .clone()
            .ok_or_else(|| anyhow::anyhow!("--image needs --dict"))?],
        threads: 1,
        inverted: false,
        error_correction_rate: None,
        thresh_windows: None,
        half_resolution_min_window: None,
        min_confidence: None,
        min_marker_px: None,
        decode_sharpening: None,
        search_marker_px: None,
        thresh_constant: None,
        thresh_contrast: None,
        local_levels: None,
        no_refine: false,
        edge_gamma: None,
        no_edge_ruler: false,
        edge_model: false,
        opencv_quads: false,
    };
    let he = read_handeye(&he_path)?;
    let b_from_e = robot_pose_at(args, image)?;
    let img = markerloc::image::io::load_gray(image)?;
    let camera = load_camera(&cam_path)?
        .for_image(img.width() as u32, img.height() as u32)
        .map_err(|e| anyhow::anyhow!("{}: {e}", cam_path.display()))?;
    let mut detector = build_detector(&det_args)?;
    let markers = detector.detect(img.view()?).to_vec();
    let chosen: Vec<_> = markers
        .iter()
        .filter(|m| args.id.is_none_or(|id| m.id == id))
        .collect();
    let m = match (chosen.len(), args.id) {
        (1, _) => chosen[0],
        (0, Some(id)) => anyhow::bail!("{}: marker {id} not found", image.display()),
        (0, None) => anyhow::bail!("{}: no marker found", image.display()),
        (n, _) => anyhow::bail!(
            "{}: {n} markers found; choose one with --id",
            image.display()
        ),
    };
    let p = estimate_marker_pose(&m.corners, length, &camera, &PoseOptions::default(), None)
        .ok_or_else(|| anyhow::anyhow!("{}: marker {}: no pose", image.display(), m.id))?;
    if p.flagged {
        eprintln!(
            "markerloc: warning: {}: marker {} pose has reprojection error {:.2} px",
            image.display(),
            m.id,
            p.reproj_px
        );
    }
    let c_from_m = p.pose();
    let holder_from_marker = marker_in_base(&b_from_e, &he.holder_from_camera, &c_from_m, he.mount);
    Ok(MarkerView {
        holder_from_marker,
        image: Some((img, camera, c_from_m)),
    })
}

fn robot_pose_at(args: &Args, image: &Path) -> anyhow::Result<Pose> {
    if let Some(s) = &args.robot_pose {
        let v = numbers("--robot-pose", s)?;
        if v.len() != 7 {
            anyhow::bail!("--robot-pose '{s}': expected x,y,z,qw,qx,qy,qz (7 numbers)");
        }
        return PoseFormat::default()
            .pose([v[0], v[1], v[2]], &v[3..])
            .map_err(|e| anyhow::anyhow!("--robot-pose: {e}"));
    }
    if let Some(p) = &args.poses {
        let recs = read_poses(p, &PoseFileOptions::default())?;
        let poses =
            markerloc::arm::pose_format::poses_for_images(&recs, &[image.to_path_buf()], p)?;
        return Ok(poses[0]);
    }
    if let Some(api) = args.rest.api()? {
        return Ok(api.read_pose()?);
    }
    anyhow::bail!("--image needs the robot pose: --robot-pose, --poses or --robot URL")
}

fn write_waypoints(path: &Path, tr: &Trajectory) -> anyhow::Result<()> {
    let json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let text = if json {
        let wps: Vec<_> = tr
            .waypoints
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let (q, t) = (w.flange.quaternion(), w.flange.translation);
                let (tq, tt) = (w.tcp.quaternion(), w.tcp.translation);
                json!({"index": i, "kind": w.kind.as_str(), "pass": w.pass,
                       "T_e_b": {"position_m": [t.x, t.y, t.z], "quaternion_wxyz": [q.w, q.i, q.j, q.k]},
                       "tcp": {"position_m": [tt.x, tt.y, tt.z], "quaternion_wxyz": [tq.w, tq.i, tq.j, tq.k]},
                       "in_marker_m": [w.in_marker.x, w.in_marker.y, w.in_marker.z],
                       "speed_m_s": w.speed})
            })
            .collect();
        serde_json::to_string_pretty(&json!({"passes": tr.passes, "waypoints": wps}))? + "\n"
    } else {
        let mut s = String::from("index,kind,pass,x,y,z,qw,qx,qy,qz,speed\n");
        for (i, w) in tr.waypoints.iter().enumerate() {
            let (q, t) = (w.flange.quaternion(), w.flange.translation);
            s.push_str(&format!(
                "{i},{},{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?}\n",
                w.kind.as_str(),
                w.pass,
                t.x,
                t.y,
                t.z,
                q.w,
                q.i,
                q.j,
                q.k,
                w.speed
            ));
        }
        s
    };
    std::fs::write(path, text).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()))
}

fn write_preview(
    path: &Path,
    tr: &Trajectory,
    view: &MarkerView,
    length: Option<f64>,
) -> anyhow::Result<()> {
    let svg = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    if svg {
        return std::fs::write(path, marker_plane_svg(tr, length))
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", path.display()));
    }
    let Some((img, camera, c_from_m)) = &view.image else {
        anyhow::bail!(
            "{}: a raster preview is drawn over --image; without one use an .svg preview",
            path.display()
        );
    };
    let mut canvas = Canvas::from_gray(&img.view()?);
    draw_on_camera(&mut canvas, camera, c_from_m, tr);
    Ok(markerloc::image::io::save_rgb(
        canvas.width,
        canvas.height,
        canvas.rgb,
        path,
    )?)
}

fn send(args: &Args, tr: &Trajectory) -> anyhow::Result<()> {
    let template = if args.template == "kawasaki" {
        LineTemplate::kawasaki()
    } else {
        let f = PoseFormat::parse(&args.template_format)
            .map_err(|e| anyhow::anyhow!("--template-format: {e}"))?;
        let euler = match f.rotation {
            RotationFormat::Euler(o) => o,
            _ => EulerOrder::RPY,
        };
        LineTemplate::parse(
            &args.template,
            1.0 / f.length.to_metres(),
            f.angle == markerloc::arm::pose_format::AngleUnit::Degree,
            euler,
        )
        .map_err(|e| anyhow::anyhow!("--template: {e}"))?
    };
    check_limits(args, tr)?;
    let rule = AckRule {
        ok: ReplyPattern::parse(&args.ack).map_err(|e| anyhow::anyhow!("--ack: {e}"))?,
        error: if args.ack_error.trim().is_empty() {
            None
        } else {
            Some(
                ReplyPattern::parse(&args.ack_error)
                    .map_err(|e| anyhow::anyhow!("--ack-error: {e}"))?,
            )
        },
        timeout: secs("--ack-timeout", args.ack_timeout)?,
    };
    let targets: Vec<SentTarget> = tr
        .waypoints
        .iter()
        .enumerate()
        .map(|(i, w)| SentTarget {
            index: i,
            kind: w.kind.as_str(),
            pose: w.flange,
            speed: w.speed,
        })
        .collect();
    let sent = send_targets(
        args.send.as_deref(),
        &rule,
        &template,
        &args.preamble,
        &targets,
        args.dry_run,
        &mut std::io::stdout(),
    )?;
    if !args.dry_run {
        let worst = sent.iter().map(|s| s.round_trip).max().unwrap_or_default();
        eprintln!(
            "markerloc: sent {} lines to {}, all acknowledged (slowest {:.0} ms)",
            sent.len(),
            args.send.as_deref().unwrap_or("?"),
            worst.as_secs_f64() * 1e3
        );
    }
    Ok(())
}

/// Workspace box (required with --send), speed and step limits, before anything is sent.
fn check_limits(args: &Args, tr: &Trajectory) -> anyhow::Result<()> {
    let limits = match (&args.workspace, args.send.is_some() && !args.dry_run) {
        (Some(w), _) => MotionLimits::parse_workspace_mm(w, args.max_speed, args.max_step)?,
        (None, true) => anyhow::bail!(
            "--send needs --workspace x0,y0,z0,x1,y1,z1 (mm, robot base frame): the box every waypoint must stay in"
        ),
        (None, false) => MotionLimits::unbounded(args.max_speed, args.max_step)?,
    };
    let points: Vec<MotionPoint> = tr
        .waypoints
        .iter()
        .enumerate()
        .map(|(index, w)| MotionPoint {
            index,
            flange: w.flange.translation,
            tool: Some(w.tcp.translation),
            speed: w.speed,
        })
        .collect();
    limits
        .check(&points)
        .map_err(|e| anyhow::anyhow!("trajectory refused, nothing sent: {e}"))
}
