//! Steady-state allocation: the hand-over, the sinks' encoders and the UDP send allocate
//! nothing per frame, nor does the whole per-frame path — detector, single-marker pose, map
//! fusion — nor the `run` loop itself with a map, a UDP sink and the recorder. Counted with a
//! wrapping global allocator, per thread (the source and recorder threads may allocate; the
//! processing thread must not).

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::fix::{Fix, FrameReport};
use markerloc::frame::Frame;
use markerloc::locate::LocaliserKind;
use markerloc::locate::LocateOptions;
use markerloc::pipeline::Pipeline;
use markerloc::sink::jsonl::{format_fix, MAX_LINE};
use markerloc::sink::protocol::MAX_WIRE;
use markerloc::sink::udp::UdpSink;
use markerloc::sink::{message_of, Sink};
use markerloc::source::synthetic::{self, SyntheticOptions, SyntheticSource};
use markerloc::source::{FrameSource, Mailbox};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

#[cfg(feature = "console")]
mod console_util;

struct Counting;
thread_local! {
    // const-initialised: touching it never allocates (no lazy init inside the allocator).
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}
fn bump() {
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        bump();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        bump();
        unsafe { System.realloc(p, l, n) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made so far by the calling thread.
fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

#[test]
fn steady_state_stages_do_not_allocate() {
    let (w, h) = (640, 480);
    let mut src = SyntheticSource::new(SyntheticOptions {
        width: w,
        height: h,
        fps: 0.0,
        frames: Some(2),
        unique: 1,
        seed: 5,
    })
    .unwrap();
    let mut frame = Frame::empty();
    assert!(src.fill(&mut frame).unwrap());
    let detector = Detector::new(
        vec![Dictionary::predefined("DICT_4X4_50").unwrap()],
        DetectorParams::default(),
    )
    .unwrap();
    let mut single = Pipeline::new(
        detector,
        synthetic::pipeline_camera(w, h).unwrap(),
        synthetic::builtin_mount(),
        LocaliserKind::SingleMarker {
            length: 0.2,
            lengths: vec![],
            plane: Default::default(),
        },
        LocateOptions::default(),
    );
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut udp = UdpSink::open(&rx.local_addr().unwrap().to_string()).unwrap();
    let mailbox = Mailbox::new(true);
    // Warm-up: first frame sizes every buffer.
    let mut fix: Fix = single.process(&frame);
    assert!(fix.pose.is_some(), "the synthetic frame gives a fix");
    for _ in 0..2 {
        let f = mailbox.spare();
        mailbox.publish(f);
        let f = mailbox.take().unwrap();
        mailbox.recycle(f);
    }
    udp.send_fix(&fix);

    let before = allocs();
    let mut line = heapless::String::<MAX_LINE>::new();
    let mut wire = [0u8; MAX_WIRE];
    for k in 0..20 {
        let f = mailbox.spare();
        mailbox.publish(f);
        let f = mailbox.take().unwrap();
        mailbox.recycle(f);
        fix.seq = k;
        format_fix(&fix, &mut line).unwrap();
        let n = message_of(&fix).encode_frame(&mut wire);
        assert!(n > 0);
        udp.send_fix(&fix);
    }
    assert_eq!(
        allocs() - before,
        0,
        "mailbox + encoders + UDP send allocate nothing"
    );

    let before = allocs();
    for _ in 0..5 {
        fix = single.process(&frame);
    }
    assert_eq!(
        allocs() - before,
        0,
        "whole per-frame path (detector + single-marker pose) allocates nothing"
    );
    assert!(fix.pose.is_some());
}

fn map_pipeline(w: usize, h: usize) -> Pipeline {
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

#[test]
fn map_fusion_does_not_allocate_after_warm_up() {
    let (w, h) = (640, 480);
    let mut src = SyntheticSource::new(SyntheticOptions {
        width: w,
        height: h,
        fps: 0.0,
        frames: Some(3),
        unique: 3,
        seed: 2,
    })
    .unwrap();
    let mut frames = vec![Frame::empty(), Frame::empty(), Frame::empty()];
    for f in &mut frames {
        assert!(src.fill(f).unwrap());
    }
    let mut p = map_pipeline(w, h);
    for f in &frames {
        p.process(f);
    }
    let before = allocs();
    let mut fused = 0;
    for k in 0..9 {
        let fix = p.process(&frames[k % 3]);
        if fix.pose.as_ref().is_some_and(|q| q.ids.len() >= 2) {
            fused += 1;
        }
    }
    assert_eq!(
        allocs() - before,
        0,
        "detect + pose + map fusion allocate nothing"
    );
    assert!(fused >= 6, "frames fused from several markers: {fused}");
}

/// Grabs the processing thread's allocation count at every send (reading it does not allocate).
struct Probe(Arc<Mutex<Vec<u64>>>);
impl Sink for Probe {
    fn send(&mut self, _report: &FrameReport) {
        let mut v = self.0.lock().unwrap();
        if v.len() < v.capacity() {
            v.push(allocs());
        }
    }
    fn describe(&self) -> String {
        "probe".into()
    }
}

/// Replays one rendered frame (copied into the reused buffer), as fast as the consumer takes them.
struct Repeat {
    img: markerloc::image::GrayImage,
    n: u64,
    k: u64,
}
impl FrameSource for Repeat {
    fn fill(&mut self, f: &mut Frame) -> markerloc::Result<bool> {
        if self.k >= self.n {
            return Ok(false);
        }
        f.image.resize(self.img.width(), self.img.height());
        f.image.data_mut().copy_from_slice(self.img.data());
        f.seq = self.k;
        f.t_capture_us = markerloc::clock::monotonic_us();
        f.truth = None;
        self.k += 1;
        Ok(true)
    }
    fn is_live(&self) -> bool {
        false
    }
    fn describe(&self) -> String {
        "repeat".into()
    }
}

#[test]
fn run_loop_with_map_udp_and_recorder_does_not_allocate_per_frame() {
    let (w, h) = (320, 240);
    let mut src = SyntheticSource::new(SyntheticOptions {
        width: w,
        height: h,
        fps: 0.0,
        frames: Some(1),
        unique: 1,
        seed: 4,
    })
    .unwrap();
    let mut frame = Frame::empty();
    assert!(src.fill(&mut frame).unwrap());
    let mut p = map_pipeline(w, h);
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let probe = Arc::new(Mutex::new(Vec::with_capacity(400)));
    let mut sinks: Vec<Box<dyn Sink>> = vec![
        Box::new(UdpSink::open(&rx.local_addr().unwrap().to_string()).unwrap()),
        Box::new(Probe(Arc::clone(&probe))),
    ];
    let dir = std::env::temp_dir().join(format!("markerloc-alloc-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut ropts = markerloc::record::RecordOptions::new(dir.clone());
    ropts.slots = 64;
    let setup = p.setup("repeat".into(), &ropts);
    let rec = markerloc::record::Recorder::start(ropts, setup, w, h).unwrap();
    sinks.push(Box::new(rec.handle()));
    let opts = markerloc::pipeline::RunOptions {
        health_every_s: 0.0,
        ..Default::default()
    };
    let n = 300;
    let source = Repeat {
        img: frame.image.clone(),
        n,
        k: 0,
    };
    let stats = markerloc::pipeline::run(
        Box::new(source),
        &mut p,
        &mut sinks,
        &opts,
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    drop(sinks);
    let rs = rec.finish().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(stats.frames, n);
    assert_eq!(stats.fixes, n, "every frame of the scene gives a fix");
    assert_eq!(rs.frames_written + rs.dropped, n, "recorded or counted");
    let v = probe.lock().unwrap();
    // From frame 20 on (buffers sized, recorder slots seen), nothing on the processing thread.
    let steady = v[v.len() - 1] - v[20];
    eprintln!(
        "run loop with map + UDP + recorder: {steady} allocations over {} frames",
        v.len() - 21
    );
    assert_eq!(steady, 0, "the run loop allocates per frame");
}

/// The live console with three viewers (pictures, events and status, as the page asks for
/// them) costs the processing thread no allocation: the tap copies into recycled buffers.
#[cfg(feature = "console")]
#[test]
fn run_loop_with_console_and_three_viewers_does_not_allocate_per_frame() {
    use markerloc::console::{Console, ConsoleInfo, ConsoleOptions};
    let (w, h) = (320, 240);
    let mut src = SyntheticSource::new(SyntheticOptions {
        width: w,
        height: h,
        fps: 0.0,
        frames: Some(1),
        unique: 1,
        seed: 4,
    })
    .unwrap();
    let mut frame = Frame::empty();
    assert!(src.fill(&mut frame).unwrap());
    let mut p = map_pipeline(w, h);
    let probe = Arc::new(Mutex::new(Vec::with_capacity(400)));
    let mut sinks: Vec<Box<dyn Sink>> = vec![Box::new(Probe(Arc::clone(&probe)))];
    let console = Console::start(
        ConsoleOptions::new("127.0.0.1:0"),
        ConsoleInfo::of(
            &p.detector,
            &p.camera,
            &p.localiser,
            p.tracker.params(),
            "repeat".into(),
            vec![],
            None,
        ),
    )
    .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let viewers: Vec<_> = (0..3)
        .map(|_| console_util::viewer(console.local_addr().unwrap(), Arc::clone(&stop)))
        .collect();
    // Let the viewers connect before the frames start.
    std::thread::sleep(std::time::Duration::from_millis(300));
    sinks.push(Box::new(console.tap()));
    let opts = markerloc::pipeline::RunOptions {
        health_every_s: 0.0,
        ..Default::default()
    };
    // Paced at about 100 fps so the renderer (10 pictures/s) asks for pixels many times.
    let n = 300;
    let source = Paced(Repeat {
        img: frame.image.clone(),
        n,
        k: 0,
    });
    let stats = markerloc::pipeline::run(
        Box::new(source),
        &mut p,
        &mut sinks,
        &opts,
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let seen: Vec<(u64, u64)> = viewers.into_iter().map(|v| v.join().unwrap()).collect();
    assert_eq!(stats.frames, n);
    eprintln!("viewers received (pictures, events): {seen:?}");
    for (pictures, events) in &seen {
        assert!(*pictures >= 5, "each viewer got pictures: {seen:?}");
        assert!(*events >= 100, "each viewer got events: {seen:?}");
    }
    let v = probe.lock().unwrap();
    let steady = v[v.len() - 1] - v[20];
    eprintln!(
        "run loop with the console and 3 viewers: {steady} allocations over {} frames",
        v.len() - 21
    );
    assert_eq!(
        steady, 0,
        "the run loop allocates per frame with the console"
    );
}

/// [`Repeat`] at about 100 frames per second.
#[cfg(feature = "console")]
struct Paced(Repeat);
#[cfg(feature = "console")]
impl FrameSource for Paced {
    fn fill(&mut self, f: &mut Frame) -> markerloc::Result<bool> {
        std::thread::sleep(std::time::Duration::from_millis(10));
        self.0.fill(f)
    }
    fn is_live(&self) -> bool {
        false
    }
    fn describe(&self) -> String {
        "paced repeat".into()
    }
}

/// Video mode: tracked searches (regions around the last markers), the periodic full search
/// and the fall-back when tracking finds fewer markers allocate nothing after warm-up.
#[test]
fn tracking_does_not_allocate_after_warm_up() {
    use markerloc::detect::track::{Search, TrackParams};
    let (w, h) = (640, 480);
    let mut src = SyntheticSource::new(SyntheticOptions {
        width: w,
        height: h,
        fps: 0.0,
        frames: Some(2),
        unique: 2,
        seed: 3,
    })
    .unwrap();
    let mut frames = vec![Frame::empty(), Frame::empty()];
    for f in &mut frames {
        assert!(src.fill(f).unwrap());
    }
    // A blank frame: every tracked marker lost (tracked search, then the full one).
    let mut blank = frames[0].clone();
    blank.image.data_mut().fill(128);
    let mut p = map_pipeline(w, h)
        .with_tracking(TrackParams::default())
        .unwrap();
    // Two views in turn, every 12th frame blank; 30 fps capture times.
    let seq: Vec<Frame> = (0..48)
        .map(|k| {
            let mut f = if k % 12 == 11 {
                blank.clone()
            } else {
                frames[(k / 12) % 2].clone()
            };
            f.t_capture_us = (k as u64 + 1) * 33_333;
            f
        })
        .collect();
    // Warm-up: each kind of search at least once.
    for f in &seq[..24] {
        p.process(f);
    }
    let before = allocs();
    let mut kinds = [0usize; 3];
    for f in &seq[24..] {
        p.process(f);
        kinds[p.tracker.search() as usize] += 1;
    }
    assert_eq!(allocs() - before, 0, "tracking allocates nothing");
    assert!(kinds[Search::Tracked as usize] >= 12, "{kinds:?}");
    assert!(kinds[Search::TrackedThenFull as usize] >= 1, "{kinds:?}");
    assert!(kinds[Search::Full as usize] >= 2, "{kinds:?}");
}
