//! `cargo bench --bench run_latency [-- --frames N]`: the figures of `markerloc run` on the
//! synthetic source at 640x480 and 1280x720 (built-in map, 4 markers, detector on one thread):
//!
//! - latency from "frame available" (the source has the pixels in the hand-over buffer and
//!   stamps the capture time) to "datagram sent" (the UDP sink's `send_to` returned), p50/p99,
//!   with the source paced at 30 fps through the real `pipeline::run` loop, with and without
//!   `--record`;
//! - sustained frames per second on one core: frames back to back on this thread, divided by
//!   the thread's CPU time (so other processes on a shared machine do not count), and by wall
//!   time;
//! - heap allocations per frame on the processing thread in the steady state (a counting global
//!   allocator, per thread, as in tests/run_alloc.rs);
//! - the same latency, pipeline time and allocations with the live console running and 0 or 3
//!   viewers connected (each viewer does what the page does: pictures from /frame.jpg as fast
//!   as they come, /events, /status twice a second).
//!
//! Frames are rendered once before timing (rendering is far slower than the pipeline).
//!
//! `-- --viewers-only --rounds R [--size WxH]`: only the console comparison, each variant (no console, 0
//! viewers, 3 viewers) R times interleaved in alternating order (a loaded machine changes
//! under the runs; interleaving spreads that over all variants), with medians, the rounds'
//! values and the 3-viewer / 0-viewer ratios. The processing thread's CPU time per frame is
//! its own CPU clock over the run loop divided by the frames.

use markerloc::clock::monotonic_us;
// The viewer traffic of tests/console_util (what the page does).
#[path = "../tests/console_util/mod.rs"]
mod console_util;

use markerloc::console::{Console, ConsoleInfo, ConsoleOptions};
use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::fix::FrameReport;
use markerloc::frame::Frame;
use markerloc::locate::LocaliserKind;
use markerloc::locate::LocateOptions;
use markerloc::pipeline::{run, Pipeline, RunOptions, Samples};
use markerloc::record::{RecordOptions, Recorder};
use markerloc::sink::udp::UdpSink;
use markerloc::sink::Sink;
use markerloc::source::synthetic::{self, SyntheticOptions, SyntheticSource};
use markerloc::source::FrameSource;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct Counting;
thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, n) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_THREAD_CPUTIME_ID exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn pipeline(w: usize, h: usize) -> Pipeline {
    Pipeline::new(
        Detector::new(
            vec![Dictionary::predefined("DICT_4X4_50").unwrap()],
            DetectorParams::default(),
        )
        .unwrap(),
        synthetic::pipeline_camera(w, h).unwrap(),
        synthetic::builtin_mount(),
        LocaliserKind::Map(Box::new(synthetic::builtin_map())),
        LocateOptions::default(),
    )
}

/// Pre-rendered frames delivered at a fixed rate, stamped when their pixels are in the buffer.
struct Paced {
    frames: Arc<Vec<Frame>>,
    n: u64,
    k: u64,
    period: Duration,
    next: Option<Instant>,
}

impl FrameSource for Paced {
    fn fill(&mut self, f: &mut Frame) -> markerloc::Result<bool> {
        if self.k >= self.n {
            return Ok(false);
        }
        let now = Instant::now();
        let due = self.next.unwrap_or(now);
        if due > now {
            std::thread::sleep(due - now);
        }
        self.next = Some(due.max(now) + self.period);
        let src = &self.frames[(self.k % self.frames.len() as u64) as usize];
        f.image.resize(src.image.width(), src.image.height());
        f.image.data_mut().copy_from_slice(src.image.data());
        f.truth = src.truth;
        f.seq = self.k;
        f.t_capture_us = monotonic_us();
        self.k += 1;
        Ok(true)
    }
    fn is_live(&self) -> bool {
        true
    }
    fn describe(&self) -> String {
        "paced".into()
    }
}

/// After the UDP sink: capture → datagram sent (µs) and the thread's allocation count.
struct Probe(Arc<Mutex<(Vec<u32>, Vec<u64>)>>);
impl Sink for Probe {
    fn send(&mut self, report: &FrameReport) {
        let fix = report.fix;
        let lat = monotonic_us().saturating_sub(fix.t_capture_us) as u32;
        let mut g = self.0.lock().unwrap();
        if g.0.len() < g.0.capacity() {
            g.0.push(lat);
            g.1.push(allocs());
        }
    }
    fn describe(&self) -> String {
        "probe".into()
    }
}

fn render(w: usize, h: usize, unique: usize) -> Vec<Frame> {
    let mut src = SyntheticSource::new(SyntheticOptions {
        width: w,
        height: h,
        fps: 0.0,
        frames: Some(unique as u64),
        unique,
        seed: 1,
    })
    .unwrap();
    (0..unique)
        .map(|_| {
            let mut f = Frame::empty();
            src.fill(&mut f).unwrap();
            f
        })
        .collect()
}

fn pct(v: &[u32], p: f64) -> f64 {
    let mut s = Samples::with_capacity(v.len());
    for &x in v {
        s.push(x);
    }
    s.percentile(p, &mut Vec::new()).unwrap_or(0) as f64 / 1e3
}

/// What one latency run measured.
struct Measured {
    p50: f64,
    p99: f64,
    alloc: f64,
    fixes: u64,
    /// Pipeline time per frame (detect + pose + localise), p50 and p99, ms.
    total_p50: f64,
    total_p99: f64,
    /// Pictures and events the viewers received.
    seen: (u64, u64),
    /// CPU time of the processing thread (the run loop: pipeline, sinks, console tap) per
    /// frame, ms: what other processes on a shared machine do not inflate.
    cpu_ms: f64,
}

/// Latency through the real run loop at 30 fps, optionally recording, optionally with the
/// console and this many viewers.
fn latency(frames: &Arc<Vec<Frame>>, n: u64, record: bool, console: Option<usize>) -> Measured {
    let (w, h) = (frames[0].image.width(), frames[0].image.height());
    let mut p = pipeline(w, h);
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let probe = Arc::new(Mutex::new((
        Vec::with_capacity(n as usize),
        Vec::with_capacity(n as usize),
    )));
    let mut sinks: Vec<Box<dyn Sink>> = vec![
        Box::new(UdpSink::open(&rx.local_addr().unwrap().to_string()).unwrap()),
        Box::new(Probe(Arc::clone(&probe))),
    ];
    let dir = std::env::temp_dir().join(format!("markerloc-bench-rec-{}", std::process::id()));
    let rec = record.then(|| {
        let _ = std::fs::remove_dir_all(&dir);
        let o = RecordOptions::new(dir.clone());
        let s = p.setup("bench".into(), &o);
        Recorder::start(o, s, w, h).unwrap()
    });
    let con = console.map(|_| {
        let info = ConsoleInfo::of(
            &p.detector,
            &p.camera,
            &p.localiser,
            p.tracker.params(),
            "bench".into(),
            vec![],
            None,
        );
        Console::start(ConsoleOptions::new("127.0.0.1:0"), info).unwrap()
    });
    let stop_viewers = Arc::new(AtomicBool::new(false));
    let viewers: Vec<_> = match (&con, console) {
        (Some(c), Some(k)) => (0..k)
            .map(|_| console_util::viewer(c.local_addr().unwrap(), Arc::clone(&stop_viewers)))
            .collect(),
        _ => vec![],
    };
    if let Some(r) = &rec {
        sinks.push(Box::new(r.handle()));
    }
    if let Some(c) = &con {
        sinks.push(Box::new(c.tap()));
    }
    let opts = RunOptions {
        health_every_s: 0.0,
        ..RunOptions::default()
    };
    let src = Paced {
        frames: Arc::clone(frames),
        n,
        k: 0,
        period: Duration::from_secs_f64(1.0 / 30.0),
        next: None,
    };
    let cpu0 = thread_cpu_s();
    let stats = run(
        Box::new(src),
        &mut p,
        &mut sinks,
        &opts,
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    let cpu_ms = (thread_cpu_s() - cpu0) * 1e3 / stats.frames.max(1) as f64;
    drop(sinks);
    stop_viewers.store(true, std::sync::atomic::Ordering::Relaxed);
    let seen = viewers
        .into_iter()
        .map(|v| v.join().unwrap())
        .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    drop(con);
    if let Some(r) = rec {
        let s = r.finish().unwrap();
        assert_eq!(s.dropped, 0, "the recorder kept up");
        let _ = std::fs::remove_dir_all(&dir);
    }
    let g = probe.lock().unwrap();
    let warm = (g.0.len() / 10).max(5).min(g.0.len().saturating_sub(1));
    let lat = &g.0[warm..];
    let a = &g.1;
    let per = (a[a.len() - 1] - a[warm]) as f64 / (a.len() - 1 - warm).max(1) as f64;
    let mut scratch = Vec::new();
    let mut tp = |q: f64| stats.total_us.percentile(q, &mut scratch).unwrap_or(0) as f64 / 1e3;
    Measured {
        p50: pct(lat, 50.0),
        p99: pct(lat, 99.0),
        alloc: per,
        fixes: stats.fixes,
        total_p50: tp(50.0),
        total_p99: tp(99.0),
        seen,
        cpu_ms,
    }
}

/// Frames back to back on this thread: (fps per CPU second, fps wall).
fn sustained(frames: &[Frame], n: usize) -> (f64, f64) {
    let (w, h) = (frames[0].image.width(), frames[0].image.height());
    let mut p = pipeline(w, h);
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut udp = UdpSink::open(&rx.local_addr().unwrap().to_string()).unwrap();
    for f in frames {
        udp.send_fix(&p.process(f));
    }
    let (c0, t0) = (thread_cpu_s(), Instant::now());
    for k in 0..n {
        let fix = p.process(&frames[k % frames.len()]);
        udp.send_fix(&fix);
    }
    let cpu = thread_cpu_s() - c0;
    let wall = t0.elapsed().as_secs_f64();
    (n as f64 / cpu.max(1e-9), n as f64 / wall.max(1e-9))
}

/// One figure of a run.
type Field = dyn Fn(&Measured) -> f64;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

fn r3(v: f64) -> f64 {
    (v * 1e3).round() / 1e3
}

/// The console variants (none, 0 viewers, 3 viewers) run `rounds` times, interleaved and in
/// alternating order, so that a change in the machine's load hits all of them alike; medians
/// over the rounds and the 3-viewer / 0-viewer ratios.
fn viewers(frames: &Arc<Vec<Frame>>, n: u64, rounds: usize) -> serde_json::Value {
    const VARIANTS: [(&str, Option<usize>); 3] = [
        ("no_console", None),
        ("console_0_viewers", Some(0)),
        ("console_3_viewers", Some(3)),
    ];
    let mut runs: Vec<Vec<Measured>> = (0..VARIANTS.len()).map(|_| Vec::new()).collect();
    for r in 0..rounds {
        let mut order: Vec<usize> = (0..VARIANTS.len()).collect();
        if r % 2 == 1 {
            order.reverse();
        }
        for k in order {
            runs[k].push(latency(frames, n, false, VARIANTS[k].1));
        }
    }
    let med = |k: usize, f: &Field| median(runs[k].iter().map(f).collect());
    let fields: [(&str, &Field); 6] = [
        ("latency_p50_ms", &|m| m.p50),
        ("latency_p99_ms", &|m| m.p99),
        ("pipeline_p50_ms", &|m| m.total_p50),
        ("pipeline_p99_ms", &|m| m.total_p99),
        ("cpu_ms_per_frame", &|m| m.cpu_ms),
        ("allocations_per_frame", &|m| m.alloc),
    ];
    let mut out = serde_json::Map::new();
    for (k, (name, _)) in VARIANTS.iter().enumerate() {
        let mut v = serde_json::Map::new();
        for (f, get) in &fields {
            v.insert(format!("{f}_median"), serde_json::json!(r3(med(k, get))));
            v.insert(
                format!("{f}_rounds"),
                serde_json::json!(runs[k].iter().map(|m| r3(get(m))).collect::<Vec<_>>()),
            );
        }
        v.insert(
            "allocations_per_frame_max".into(),
            serde_json::json!(runs[k].iter().map(|m| m.alloc).fold(0.0, f64::max)),
        );
        v.insert(
            "viewers_received".into(),
            serde_json::json!(runs[k]
                .iter()
                .map(|m| [m.seen.0, m.seen.1])
                .collect::<Vec<_>>()),
        );
        out.insert((*name).into(), serde_json::Value::Object(v));
    }
    let mut ratio = serde_json::Map::new();
    for (f, get) in &fields[..5] {
        let (a, b) = (med(1, get), med(2, get));
        ratio.insert(
            (*f).into(),
            serde_json::json!(r3(if a > 0.0 { b / a } else { 0.0 })),
        );
    }
    out.insert(
        "ratio_3_viewers_to_0".into(),
        serde_json::Value::Object(ratio),
    );
    out.insert("rounds".into(), serde_json::json!(rounds));
    serde_json::Value::Object(out)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let frames: u64 = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let rounds: usize = args
        .iter()
        .position(|a| a == "--rounds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    // `--viewers-only`: just the console comparison (0 vs 3 viewers), `--rounds` times.
    let viewers_only = args.iter().any(|a| a == "--viewers-only");
    // `--size WxH`: only this one of the two sizes.
    let only: Option<&String> = args
        .iter()
        .position(|a| a == "--size")
        .and_then(|i| args.get(i + 1));
    for (w, h) in [(640usize, 480usize), (1280, 720)] {
        if only.is_some_and(|s| *s != format!("{w}x{h}")) {
            continue;
        }
        let rendered = Arc::new(render(w, h, 8));
        if viewers_only || rounds > 1 {
            println!(
                "{}",
                serde_json::json!({
                    "size": format!("{w}x{h}"),
                    "frames": frames,
                    "viewers": viewers(&rendered, frames, rounds),
                })
            );
            if viewers_only {
                continue;
            }
        }
        let (fps_cpu, fps_wall) = sustained(&rendered, frames as usize);
        let plain = latency(&rendered, frames, false, None);
        let rec = latency(&rendered, frames, true, None);
        let c0 = latency(&rendered, frames, false, Some(0));
        let c3 = latency(&rendered, frames, false, Some(3));
        let ms = |m: &Measured| {
            serde_json::json!({
                "latency_ms": {"p50": m.p50, "p99": m.p99},
                "pipeline_ms": {"p50": m.total_p50, "p99": m.total_p99},
                "allocations_per_frame": m.alloc,
                "cpu_ms_per_frame": m.cpu_ms,
                "fixes": m.fixes,
                "viewers_received": {"pictures": m.seen.0, "events": m.seen.1},
            })
        };
        println!(
            "{}",
            serde_json::json!({
                "size": format!("{w}x{h}"),
                "frames": frames,
                "fixes": plain.fixes,
                "latency_ms": {"p50": plain.p50, "p99": plain.p99},
                "latency_recording_ms": {"p50": rec.p50, "p99": rec.p99},
                "fps_one_core_cpu": (fps_cpu * 10.0).round() / 10.0,
                "fps_one_core_wall": (fps_wall * 10.0).round() / 10.0,
                "allocations_per_frame": plain.alloc,
                "allocations_per_frame_recording": rec.alloc,
                "no_console": ms(&plain),
                "console_0_viewers": ms(&c0),
                "console_3_viewers": ms(&c3),
            })
        );
    }
}
