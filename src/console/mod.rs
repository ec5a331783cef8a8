//! The live console of `markerloc run --http ADDR`: one self-contained page (embedded, no
//! external requests) with the annotated camera image, the fix, a top view of the map with
//! the robot's track, health, and the configuration and calibration in use; plus `/status`
//! (JSON), `/events` (server-sent events, one per fix), `/stream.mjpg`, `/frame.jpg` and
//! `/snapshot.png` (the full-resolution grey frame) for scripts.
//!
//! ```text
//! processing thread ──ConsoleTap::offer──▶ Feed (feed.rs) ──▶ renderer thread (≤ max_fps, only with viewers)
//!                                                   │              └─▶ annotated JPEG ──▶ /frame.jpg, /stream.mjpg
//!                                                   └─▶ HTTP threads: /status, /events, /snapshot.png
//! ```
//!
//! The pipeline comes first: the tap only updates counters and copies a fix into a ring per
//! frame, plus the pixels when the renderer asked (at most `max_fps` times a second, and never
//! with nobody watching); it allocates nothing and never waits for a browser. Downscaling,
//! drawing, JPEG/PNG encoding and all network I/O happen on the console's own threads, which
//! the server bounds (server.rs).

pub mod annotate;
pub mod calib;
pub mod feed;
pub mod server;
pub mod status;

use crate::clock::monotonic_us;
use crate::detect::Detector;
use crate::detect::Marker;
use crate::fix::{Fix, FrameReport, FrameTimes};
use crate::frame::Frame;
use crate::geometry::camera::Camera;
use crate::image::GrayImage;
use crate::locate::{Localiser, LocaliserKind};
use crate::sink::Sink;
use annotate::{Annotator, Scene};
use feed::Feed;
use server::{frame_head, respond, stream_head, Limits, Request, Server};
use std::collections::BTreeMap;
use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The page, embedded in the binary.
const PAGE: &str = include_str!("page.html");

/// Why the console could not start.
#[derive(Debug, thiserror::Error)]
pub enum ConsoleError {
    #[error("--http {addr}: cannot listen: {source}")]
    Bind {
        addr: String,
        source: std::io::Error,
    },
    #[error("console: cannot start a thread: {0}")]
    Thread(std::io::Error),
    /// "key: reason" (the key as in `[http]`).
    #[error("{0}")]
    Options(String),
}

/// Settings of the console (`[http]` in the config).
#[derive(Clone, Debug)]
pub struct ConsoleOptions {
    /// `HOST:PORT`; `127.0.0.1:8080` is this machine only, `0.0.0.0:8080` the robot's network.
    pub listen: String,
    /// Pictures rendered per second at most (while someone watches).
    pub max_fps: f64,
    /// Pictures wider than this are downscaled by an integer factor.
    pub max_width: usize,
    pub jpeg_quality: u8,
    pub limits: Limits,
    /// The recording folder, when recording (its files and size are shown).
    pub recording_dir: Option<PathBuf>,
    /// The devices that can fail and come back (the camera, serial outputs): their fault and
    /// reopen counts are shown.
    pub devices: Vec<Arc<crate::fault::DeviceHealth>>,
}

impl ConsoleOptions {
    pub fn new(listen: impl Into<String>) -> Self {
        Self {
            listen: listen.into(),
            max_fps: 10.0,
            max_width: 640,
            jpeg_quality: 80,
            limits: Limits::default(),
            recording_dir: None,
            devices: Vec::new(),
        }
    }

    /// Check the numbers (config values come from a file).
    pub fn validate(&self) -> Result<(), ConsoleError> {
        if !(self.max_fps.is_finite() && self.max_fps > 0.0 && self.max_fps <= 60.0) {
            return Err(ConsoleError::Options(format!(
                "max_fps: must be in (0, 60], got {}",
                self.max_fps
            )));
        }
        if !(64..=4096).contains(&self.max_width) {
            return Err(ConsoleError::Options(format!(
                "max_width: must be in 64..4096, got {}",
                self.max_width
            )));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(ConsoleError::Options(format!(
                "jpeg_quality: must be in 1..100, got {}",
                self.jpeg_quality
            )));
        }
        if !(1..=256).contains(&self.limits.max_connections) {
            return Err(ConsoleError::Options(format!(
                "max_connections: must be in 1..256, got {}",
                self.limits.max_connections
            )));
        }
        Ok(())
    }
}

/// What the console shows besides live data: the pipeline's effective settings (JSON for
/// `/config`) and what the renderer needs to draw poses.
#[derive(Clone, Debug)]
pub struct ConsoleInfo {
    pub scene: Scene,
    pub config: serde_json::Value,
}

impl ConsoleInfo {
    /// From the built pipeline (the same description a recording stores for replay, without
    /// the dictionaries' code tables), the source, the outputs and the config file. `tracking`
    /// is the pipeline's tracker settings (the stages alone do not hold them).
    pub fn of(
        detector: &Detector,
        camera: &Camera,
        localiser: &Localiser,
        tracking: &crate::detect::track::TrackParams,
        source: String,
        outputs: Vec<String>,
        config_file: Option<PathBuf>,
    ) -> Self {
        let mut setup = crate::record::Setup::of(
            detector,
            camera,
            localiser,
            source,
            &crate::record::RecordOptions::new(PathBuf::new()),
        );
        setup.tracking = tracking.clone();
        let mut config = serde_json::to_value(&setup).unwrap_or(serde_json::Value::Null);
        if let Some(o) = config.as_object_mut() {
            for k in ["version", "frames", "downscale", "dictionaries"] {
                o.remove(k);
            }
            let names: Vec<&str> = detector
                .dictionaries()
                .iter()
                .map(|d| d.name.as_str())
                .collect();
            o.insert("dictionaries".into(), serde_json::json!(names));
            o.insert("outputs".into(), serde_json::json!(outputs));
            o.insert(
                "config_file".into(),
                serde_json::json!(config_file.map(|p| p.display().to_string())),
            );
        }
        let (world_from_marker, lengths, default_length) = match localiser.kind() {
            LocaliserKind::Map(m) => (
                m.markers
                    .iter()
                    .map(|(&id, mm)| (id, mm.world_from_marker))
                    .collect(),
                m.markers
                    .iter()
                    .filter_map(|(&id, mm)| mm.length.map(|l| (id, l)))
                    .collect(),
                m.default_length.unwrap_or(0.1),
            ),
            LocaliserKind::SingleMarker {
                length, lengths, ..
            } => (BTreeMap::new(), lengths.iter().copied().collect(), *length),
        };
        Self {
            scene: Scene {
                camera: camera.clone(),
                robot_from_camera: localiser.mount().robot_from_camera,
                world_from_marker,
                lengths,
                default_length,
            },
            config,
        }
    }
}

/// The processing thread's side: cheap to clone, never blocks on a browser, allocates
/// nothing per frame.
#[derive(Clone)]
pub struct ConsoleTap {
    feed: Arc<Feed>,
}

impl std::fmt::Debug for ConsoleTap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ConsoleTap")
    }
}

impl ConsoleTap {
    /// One processed frame: its pixels, the detector's markers, the fix every sink got and the
    /// stage times.
    pub fn offer(&self, frame: &Frame, markers: &[Marker], fix: &Fix, times: &FrameTimes) {
        let m = markers.iter().map(|m| (m.id, m.corners));
        self.feed.offer(&frame.image, m, fix, times);
    }
}

/// The console is one more sink of the per-frame report (as the recorder is).
impl Sink for ConsoleTap {
    fn send(&mut self, report: &FrameReport) {
        self.offer(report.frame, report.markers, report.fix, report.times);
    }

    fn describe(&self) -> String {
        "console".into()
    }
}

/// The newest rendered picture, shared by the renderer and the HTTP threads.
struct Rendered {
    gen: u64,
    seq: u64,
    jpeg: Arc<Vec<u8>>,
    /// The full-resolution frame of this picture, kept only while a snapshot waits.
    gray: Option<Arc<GrayImage>>,
    figures: status::ConsoleFigures,
}

struct State {
    feed: Arc<Feed>,
    info: ConsoleInfo,
    opts: ConsoleOptions,
    rendered: Mutex<Rendered>,
    rendered_cv: Condvar,
    /// Connections waiting for pictures (the renderer idles at zero).
    viewers: AtomicUsize,
    /// Snapshot requests waiting (the renderer keeps the full frame for them).
    snapshots: AtomicUsize,
    stop: Arc<AtomicBool>,
    server_stats: Mutex<Option<Arc<server::ServerStats>>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Counts a waiting viewer for as long as it lives.
struct Viewer<'a>(&'a AtomicUsize);
impl<'a> Viewer<'a> {
    fn new(c: &'a AtomicUsize) -> Self {
        c.fetch_add(1, Ordering::AcqRel);
        Self(c)
    }
}
impl Drop for Viewer<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A running console: the HTTP server and the renderer.
pub struct Console {
    state: Arc<State>,
    server: Option<Server>,
    renderer: Option<std::thread::JoinHandle<()>>,
}

impl Console {
    /// Listen on `opts.listen` and start the renderer.
    pub fn start(opts: ConsoleOptions, info: ConsoleInfo) -> Result<Self, ConsoleError> {
        opts.validate()?;
        let stop = Arc::new(AtomicBool::new(false));
        let state = Arc::new(State {
            feed: Arc::new(Feed::new()),
            info,
            rendered: Mutex::new(Rendered {
                gen: 0,
                seq: 0,
                jpeg: Arc::new(Vec::new()),
                gray: None,
                figures: status::ConsoleFigures::default(),
            }),
            rendered_cv: Condvar::new(),
            viewers: AtomicUsize::new(0),
            snapshots: AtomicUsize::new(0),
            stop: Arc::clone(&stop),
            server_stats: Mutex::new(None),
            opts: opts.clone(),
        });
        let handler: Arc<server::Handler> = {
            let state = Arc::clone(&state);
            Arc::new(move |req: &Request, s: &mut TcpStream| route(&state, req, s))
        };
        let server =
            Server::start(&opts.listen, opts.limits.clone(), handler, stop).map_err(|source| {
                ConsoleError::Bind {
                    addr: opts.listen.clone(),
                    source,
                }
            })?;
        *lock(&state.server_stats) = Some(Arc::clone(&server.stats));
        let renderer = {
            let state = Arc::clone(&state);
            std::thread::Builder::new()
                .name("markerloc-console".into())
                .spawn(move || render_loop(&state))
                .map_err(ConsoleError::Thread)?
        };
        Ok(Self {
            state,
            server: Some(server),
            renderer: Some(renderer),
        })
    }

    /// The bound address (the port chosen for `:0`).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.server.as_ref().map(|s| s.local_addr())
    }

    pub fn tap(&self) -> ConsoleTap {
        ConsoleTap {
            feed: Arc::clone(&self.state.feed),
        }
    }
}

impl Drop for Console {
    fn drop(&mut self) {
        self.state.stop.store(true, Ordering::Release);
        self.state.feed.close();
        self.state.rendered_cv.notify_all();
        self.server.take();
        if let Some(t) = self.renderer.take() {
            let _ = t.join();
        }
    }
}

fn render_loop(state: &State) {
    let period = Duration::from_secs_f64(1.0 / state.opts.max_fps);
    let mut annotator = Annotator::new(state.opts.max_width, state.opts.jpeg_quality);
    let mut last = Instant::now() - period;
    let mut pictures = 0u64;
    while !state.stop.load(Ordering::Acquire) {
        let watching =
            state.viewers.load(Ordering::Acquire) + state.snapshots.load(Ordering::Acquire);
        if watching == 0 {
            std::thread::sleep(Duration::from_millis(20));
            continue;
        }
        let wait = (last + period).saturating_duration_since(Instant::now());
        if !wait.is_zero() {
            std::thread::sleep(wait);
        }
        last = Instant::now();
        state.feed.want_picture();
        let Some(pic) = state.feed.take_picture(Duration::from_millis(500)) else {
            continue;
        };
        let t0 = Instant::now();
        let mut jpeg = Vec::with_capacity(64 << 10);
        let ok = annotator.render(&pic, &state.info.scene, &mut jpeg).is_ok();
        let render_ms = t0.elapsed().as_secs_f64() * 1e3;
        let gray =
            (state.snapshots.load(Ordering::Acquire) > 0).then(|| Arc::new(pic.image.clone()));
        let seq = pic.fix.seq;
        state.feed.recycle(pic);
        if !ok {
            continue;
        }
        pictures += 1;
        {
            let mut r = lock(&state.rendered);
            r.gen += 1;
            r.seq = seq;
            r.figures = status::ConsoleFigures {
                pictures,
                jpeg_bytes: jpeg.len(),
                render_ms,
                viewers: watching,
            };
            r.jpeg = Arc::new(jpeg);
            r.gray = gray;
        }
        state.rendered_cv.notify_all();
    }
}

/// A rendered picture: (generation, frame seq, JPEG bytes, the full frame if kept).
type PictureRef = (u64, u64, Arc<Vec<u8>>, Option<Arc<GrayImage>>);

/// Wait for a picture newer than `after`.
fn wait_picture(state: &State, after: u64, timeout: Duration) -> Option<PictureRef> {
    let deadline = Instant::now() + timeout;
    let mut r = lock(&state.rendered);
    while r.gen <= after {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() || state.stop.load(Ordering::Acquire) {
            return None;
        }
        r = state
            .rendered_cv
            .wait_timeout(r, left.min(Duration::from_millis(250)))
            .map(|(g, _)| g)
            .unwrap_or_else(|e| e.into_inner().0);
    }
    Some((r.gen, r.seq, Arc::clone(&r.jpeg), r.gray.clone()))
}

fn route(state: &State, req: &Request, s: &mut TcpStream) -> std::io::Result<()> {
    match req.path.as_str() {
        "/" | "/index.html" => respond(s, 200, "text/html; charset=utf-8", PAGE.as_bytes()),
        "/status" => {
            let body = status_body(state);
            respond(s, 200, "application/json", body.as_bytes())
        }
        "/config" => {
            let body = state.info.config.to_string();
            respond(s, 200, "application/json", body.as_bytes())
        }
        "/events" => events(state, s),
        "/frame.jpg" => {
            let after = req.param("after").and_then(|v| v.parse().ok()).unwrap_or(0);
            let _v = Viewer::new(&state.viewers);
            match wait_picture(state, after, Duration::from_secs(3)) {
                Some((gen, seq, jpeg, _)) => {
                    frame_head(s, jpeg.len(), gen, seq)?;
                    s.write_all(&jpeg)
                }
                None => respond(s, 504, "text/plain", b"no picture (no frames?)\n"),
            }
        }
        "/stream.mjpg" => mjpeg(state, s),
        "/snapshot.png" => snapshot(state, s),
        _ => respond(s, 404, "text/plain", b"not found\n"),
    }
}

fn status_body(state: &State) -> String {
    let c = state.feed.counters();
    let n = state.feed.fixes_pushed();
    let mut last = feed::blank_fix();
    let have = n > 0
        && state
            .feed
            .next_fix(n - 1, &mut last, Duration::ZERO)
            .is_some();
    let figures = lock(&state.rendered).figures;
    let stats = lock(&state.server_stats).clone().unwrap_or_default();
    let mut v = status::status(
        &c,
        have.then_some(&last),
        monotonic_us(),
        &stats,
        figures,
        state.opts.recording_dir.as_deref(),
        &state.opts.devices,
    );
    v["track"] = status::track(&c);
    v.to_string()
}

/// Server-sent events: one `fix` event per processed frame (the stdout JSON line as data),
/// from the moment of connecting; a comment line every second keeps idle proxies open and
/// finds dead clients.
fn events(state: &State, s: &mut TcpStream) -> std::io::Result<()> {
    stream_head(s, "text/event-stream")?;
    let mut cursor = state.feed.fixes_pushed();
    let mut fix = feed::blank_fix();
    let mut line = heapless::String::<{ crate::sink::jsonl::MAX_LINE }>::new();
    while !state.stop.load(Ordering::Acquire) {
        match state
            .feed
            .next_fix(cursor, &mut fix, Duration::from_secs(1))
        {
            Some((next, skipped)) => {
                cursor = next;
                if skipped > 0 {
                    write!(s, ": skipped {skipped}\n\n")?;
                }
                if crate::sink::jsonl::format_fix(&fix, &mut line).is_ok() {
                    write!(s, "id: {}\nevent: fix\ndata: {}\n\n", fix.seq, line)?;
                }
            }
            None if state.feed.is_closed() => break,
            None => s.write_all(b": keepalive\n\n")?,
        }
    }
    Ok(())
}

/// `multipart/x-mixed-replace` JPEG parts, one per rendered picture.
fn mjpeg(state: &State, s: &mut TcpStream) -> std::io::Result<()> {
    let _v = Viewer::new(&state.viewers);
    stream_head(s, "multipart/x-mixed-replace; boundary=markerloc")?;
    let mut gen = 0;
    while !state.stop.load(Ordering::Acquire) {
        let Some((g, seq, jpeg, _)) = wait_picture(state, gen, Duration::from_secs(1)) else {
            if state.feed.is_closed() {
                break;
            }
            continue;
        };
        gen = g;
        write!(
            s,
            "--markerloc\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\nX-Frame-Seq: {seq}\r\n\r\n",
            jpeg.len()
        )?;
        s.write_all(&jpeg)?;
        s.write_all(b"\r\n")?;
    }
    Ok(())
}

/// The full-resolution grey frame of the next picture, as PNG.
fn snapshot(state: &State, s: &mut TcpStream) -> std::io::Result<()> {
    let _v = Viewer::new(&state.snapshots);
    let after = lock(&state.rendered).gen;
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut gen = after;
    while Instant::now() < deadline {
        let Some((g, _, _, gray)) = wait_picture(state, gen, Duration::from_secs(1)) else {
            continue;
        };
        gen = g;
        let Some(gray) = gray else { continue };
        let mut png = Vec::new();
        let enc = image::codecs::png::PngEncoder::new(&mut png);
        use image::ImageEncoder as _;
        if enc
            .write_image(
                gray.data(),
                gray.width() as u32,
                gray.height() as u32,
                image::ExtendedColorType::L8,
            )
            .is_err()
        {
            break;
        }
        return respond(s, 200, "image/png", &png);
    }
    respond(s, 504, "text/plain", b"no frame (no frames?)\n")
}

#[cfg(test)]
mod tests {
    use crate::config::Config;

    #[test]
    fn http_section_sets_options_and_names_bad_keys() {
        let c = Config::from_toml_str(
            "[http]\nlisten = \"127.0.0.1:0\"\nmax_fps = 5\nmax_width = 320\njpeg_quality = 60\nmax_connections = 4\n",
        )
        .unwrap();
        assert_eq!(c.http.listen.as_deref(), Some("127.0.0.1:0"));
        let o = c.http.options("x:1".into()).unwrap();
        assert_eq!(
            (
                o.max_fps,
                o.max_width,
                o.jpeg_quality,
                o.limits.max_connections
            ),
            (5.0, 320, 60, 4)
        );
        assert!(Config::default().http.listen.is_none(), "off by default");
        for (bad, key) in [
            ("max_fps = 0.0", "http.max_fps"),
            ("max_width = 10", "http.max_width"),
            ("jpeg_quality = 0", "http.jpeg_quality"),
            ("max_connections = 0", "http.max_connections"),
            ("port = 1", "port"),
        ] {
            let e = Config::from_toml_str(&format!("[http]\n{bad}\n"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{bad}: {e}");
        }
    }
}
