//! Steady-state allocation: the hand-over, the sinks' encoders and the UDP send allocate
//! nothing per frame (counted with a wrapping global allocator). The whole per-frame path's
//! count (detector and map fusion included, which are not allocation-free yet) is printed.

use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::locate::LocateOptions;
use markerloc::pipeline::{Fix, Localiser, Pipeline};
use markerloc::sink::jsonl::{format_fix, MAX_LINE};
use markerloc::sink::protocol::MAX_WIRE;
use markerloc::sink::udp::UdpSink;
use markerloc::sink::{message_of, Sink};
use markerloc::source::synthetic::{self, SyntheticOptions, SyntheticSource};
use markerloc::source::{Frame, FrameSource, Mailbox};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.load(Ordering::Relaxed)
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
        Localiser::SingleMarker {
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
    udp.send(&fix);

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
        udp.send(&fix);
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
    eprintln!(
        "whole per-frame path (detector + single-marker pose): {} allocations/frame",
        (allocs() - before) / 5
    );
    assert!(fix.pose.is_some());
}
