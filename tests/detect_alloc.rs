//! `Detector::detect` does not allocate once it has seen a frame of the same size: a counting
//! global allocator checks the second call on a frame with markers and clutter.

mod detect_util;

use detect_util::*;
use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::image::GrayImage;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Counts per thread: the test harness runs the tests of this file on parallel threads, and a
/// shared counter once caught the other test's allocations. With `threads == 1` the detector
/// runs on the caller's thread, so the caller's count is the detector's.
struct Counting;
thread_local! {
    // const-initialised: touching it never allocates (no lazy init inside the allocator).
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}
fn bump() {
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}
/// Allocations made so far by the calling thread.
fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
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
static A: Counting = Counting;

#[test]
fn second_detect_on_same_size_does_not_allocate() {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    // A scene: noise texture, a few markers drawn from the dictionary's bits, some dark squares.
    let (w, h) = (320, 240);
    let mut img = GrayImage::filled(w, h, 200);
    let mut seed = 12345u64;
    for v in img.data_mut() {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *v = 150 + (seed >> 58) as u8;
    }
    for (k, id) in [3usize, 17, 41].iter().enumerate() {
        let bits = dict.bits(*id).unwrap();
        let mut m = GrayImage::filled(6, 6, 0);
        for r in 0..4 {
            for c in 0..4 {
                m.set(c + 1, r + 1, if bits[r * 4 + c] { 255 } else { 0 });
            }
        }
        let x = 20.0 + 95.0 * k as f64;
        let quad = [
            [x, 60.0],
            [x + 70.0, 65.0],
            [x + 66.0, 140.0],
            [x - 2.0, 132.0],
        ];
        warp_onto(&mut img, &m, &marker_to_quad(6, quad), 3);
    }
    let mut det = Detector::new(vec![dict], DetectorParams::default()).unwrap();
    let view = img.view().unwrap();
    let first = det.detect(view).len();
    assert_eq!(first, 3);
    let before = allocs();
    let second = det.detect(view).len();
    let after = allocs();
    assert_eq!(second, 3);
    assert_eq!(
        after - before,
        0,
        "detect allocated {} times on the second frame",
        after - before
    );
}

#[test]
fn pyramid_search_of_a_large_frame_does_not_allocate() {
    // 4608x3456: the search runs on levels 1–3 of the pyramid (see `detect::pyramid::plan`).
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let (w, h) = (4608, 3456);
    let mut img = GrayImage::filled(w, h, 190);
    let mut seed = 99u64;
    for v in img.data_mut() {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *v = 160 + (seed >> 59) as u8;
    }
    for (k, id) in [5usize, 23].iter().enumerate() {
        let bits = dict.bits(*id).unwrap();
        let mut m = GrayImage::filled(6, 6, 0);
        for r in 0..4 {
            for c in 0..4 {
                m.set(c + 1, r + 1, if bits[r * 4 + c] { 255 } else { 0 });
            }
        }
        let x = 400.0 + 2000.0 * k as f64;
        let s = 300.0 + 900.0 * k as f64;
        let quad = [
            [x, 500.0],
            [x + s, 520.0],
            [x + s - 10.0, 500.0 + s],
            [x, 490.0 + s],
        ];
        warp_onto(&mut img, &m, &marker_to_quad(6, quad), 1);
    }
    let mut det = Detector::new(vec![dict], DetectorParams::default()).unwrap();
    let view = img.view().unwrap();
    assert_eq!(det.detect(view).len(), 2);
    let before = allocs();
    let n = det.detect(view).len();
    let after = allocs();
    assert_eq!(n, 2);
    assert_eq!(
        after - before,
        0,
        "detect allocated {} times",
        after - before
    );
}
