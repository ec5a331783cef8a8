//! `detect` never panics: random sizes (1x1, 1xN, long thin, larger), strides wider than the
//! width, all-black, all-white and noise images, every refinement and polarity option.

use markerloc::detect::{CornerRefinement, Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::image::ImageView;
use proptest::prelude::*;

fn detectors() -> Vec<Detector> {
    let dicts = vec![
        Dictionary::predefined("DICT_4X4_50").unwrap(),
        Dictionary::predefined("DICT_APRILTAG_36h11").unwrap(),
    ];
    let mut out = vec![Detector::new(dicts.clone(), DetectorParams::default()).unwrap()];
    let p = DetectorParams {
        corner_refinement: CornerRefinement::None,
        detect_inverted_marker: true,
        adaptive_thresh_win_size_min: 3,
        adaptive_thresh_win_size_max: 23,
        min_distance_to_border: 0,
        min_marker_perimeter_rate: 0.0,
        ..Default::default()
    };
    out.push(Detector::new(dicts, p).unwrap());
    out
}

fn run_all(dets: &mut [Detector], data: &[u8], w: usize, h: usize, stride: usize) {
    let v = ImageView::new(data, w, h, stride).unwrap();
    for d in dets.iter_mut() {
        for m in d.detect(v) {
            assert!(m
                .corners
                .iter()
                .all(|c| c[0].is_finite() && c[1].is_finite()));
        }
    }
}

#[test]
fn tiny_and_flat_images() {
    let mut dets = detectors();
    for (w, h) in [
        (1, 1),
        (1, 7),
        (7, 1),
        (2, 2),
        (3, 3),
        (4, 100),
        (100, 4),
        (5, 5),
    ] {
        for fill in [0u8, 255, 128] {
            run_all(&mut dets, &vec![fill; w * h], w, h, w);
        }
    }
    for fill in [0u8, 255] {
        let m = {
            let v = vec![fill; 640 * 480];
            let view = ImageView::new(&v, 640, 480, 640).unwrap();
            dets[0].detect(view).len()
        };
        assert_eq!(m, 0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
    #[test]
    fn random_images_never_panic(w in 1usize..160, h in 1usize..120, pad in 0usize..9, seed in any::<u64>(), kind in 0u8..4) {
        let stride = w + pad;
        let mut s = seed | 1;
        let mut data = vec![0u8; stride * h];
        for (i, v) in data.iter_mut().enumerate() {
            s ^= s << 13; s ^= s >> 7; s ^= s << 17;
            let (x, y) = (i % stride, i / stride);
            *v = match kind {
                0 => s as u8,
                1 => if (s >> 20) % 3 == 0 { 0 } else { 255 },
                // Blocky pattern: squares of random darkness (many quads).
                2 => if ((x / 7) + (y / 5)) % 2 == 0 { (s >> 40) as u8 & 0x3f } else { 255 },
                _ => ((x * 37 + y * 11) % 256) as u8,
            };
        }
        let mut dets = detectors();
        run_all(&mut dets, &data, w, h, stride);
    }
}

#[test]
fn larger_noise_and_long_thin_images() {
    let mut dets = detectors();
    let mut s = 0x9E3779B97F4A7C15u64;
    for (w, h) in [(2000, 3), (3, 1500), (400, 300)] {
        let data: Vec<u8> = (0..w * h)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                s as u8
            })
            .collect();
        run_all(&mut dets, &data, w, h, w);
    }
}
