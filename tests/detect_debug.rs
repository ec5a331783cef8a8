//! `Detector::detect_debug` / `detect --debug DIR`: the stage pictures show what the stages did.
//! Truth: markers drawn from the dictionary's own bits at known places, the plain adaptive
//! threshold recomputed here by brute force, and `detect` itself (same markers).

mod detect_util;

use detect_util::{marker_to_quad, warp_onto};
use markerloc::detect::debug::{CandidateFate, StageImages};
use markerloc::detect::{Detector, DetectorParams};
use markerloc::dictionary::Dictionary;
use markerloc::image::GrayImage;

const IDS: [usize; 3] = [3, 17, 41];

fn scene(dict: &Dictionary) -> GrayImage {
    let (w, h) = (320, 240);
    let mut img = GrayImage::filled(w, h, 200);
    let mut seed = 99u64;
    for v in img.data_mut() {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *v = 150 + (seed >> 58) as u8;
    }
    for (k, id) in IDS.iter().enumerate() {
        let m = marker_cells(dict, *id);
        let x = 20.0 + 95.0 * k as f64;
        let quad = [[x, 60.0], [x + 72.0, 62.0], [x + 70.0, 134.0], [x, 132.0]];
        warp_onto(&mut img, &m, &marker_to_quad(6, quad), 3);
    }
    img
}

/// The 6x6 marker (one border cell): 255 = white.
fn marker_cells(dict: &Dictionary, id: usize) -> GrayImage {
    let bits = dict.bits(id).unwrap();
    let mut m = GrayImage::filled(6, 6, 0);
    for r in 0..4 {
        for c in 0..4 {
            m.set(c + 1, r + 1, if bits[r * 4 + c] { 255 } else { 0 });
        }
    }
    m
}

#[test]
fn stage_pictures_match_the_stages() {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let img = scene(&dict);
    let view = img.view().unwrap();
    // The fixed threshold constant, whose picture is recomputed below by its definition (the
    // default contrast-relative constant has its own tests in `detect::threshold`).
    let params = DetectorParams {
        adaptive_thresh_contrast_rate: 0.0,
        ..DetectorParams::default()
    };
    let mut det = Detector::new(vec![dict.clone()], params.clone()).unwrap();
    let plain: Vec<_> = det.detect(view).to_vec();
    let mut out = StageImages::default();
    let debug: Vec<_> = det.detect_debug(view, &mut out).to_vec();
    assert_eq!(
        plain, debug,
        "detect_debug must find exactly what detect finds"
    );
    assert_eq!(plain.len(), 3);

    let names: Vec<&str> = out.images.iter().map(|i| i.name.as_str()).collect();
    assert!(names[0].starts_with("1-threshold-p0-L0-w"), "{names:?}");
    assert!(names.contains(&"2-contours-p0"), "{names:?}");
    assert_eq!(&names[names.len() - 2..], ["3-candidates", "4-cells"]);

    // Pass 0's threshold picture is OpenCV's adaptiveThreshold(MEAN_C, BINARY_INV) with
    // replicated borders, recomputed here pixel by pixel.
    let win: usize = names[0].rsplit('w').next().unwrap().parse().unwrap();
    let thr = &out.images[0].canvas;
    assert_eq!((thr.width, thr.height), (320, 240));
    let (r, c) = (win as i64 / 2, params.adaptive_thresh_constant);
    let at = |x: i64, y: i64| img.data()[(y.clamp(0, 239) * 320 + x.clamp(0, 319)) as usize] as i64;
    let mut wrong = 0;
    for y in 0..240i64 {
        for x in 0..320i64 {
            let mut sum = 0;
            for dy in -r..=r {
                for dx in -r..=r {
                    sum += at(x + dx, y + dy);
                }
            }
            let n = (2 * r + 1) * (2 * r + 1);
            let mean = (sum as f64 / n as f64).round();
            let dark = (at(x, y) as f64) <= mean - c.ceil();
            let shown_dark = thr.rgb[((y * 320 + x) * 3) as usize] == 0;
            wrong += (dark != shown_dark) as usize;
        }
    }
    assert_eq!(
        wrong, 0,
        "threshold picture differs from the brute-force threshold"
    );

    // Every marker is a kept (green) candidate; the fates count them.
    let kept = out
        .fates
        .iter()
        .filter(|f| **f == CandidateFate::Kept)
        .count();
    assert_eq!(kept, plain.len());
    assert!(
        out.fates.contains(&CandidateFate::Rejected),
        "noise gives rejected quads"
    );

    // The cell mosaic tile of each kept candidate shows the marker's own bits (cells are 8 px,
    // tiles 16 per row, 6*8+4+4 wide, 6*8+4+9+4 high; the grid starts 2+2 px in, 9+2 px down).
    let cells = &out.images[names.len() - 1].canvas;
    let (tw, th) = (6 * 8 + 8, 6 * 8 + 4 + 9 + 4);
    let mut matched = 0;
    for (i, fate) in out.fates.iter().enumerate() {
        if *fate != CandidateFate::Kept {
            continue;
        }
        let (x0, y0) = ((i % 16) * tw + 4, (i / 16) * th + 9 + 2);
        let read = |r: usize, col: usize| {
            let (x, y) = (x0 + col * 8 + 4, y0 + r * 8 + 4);
            cells.rgb[(y * cells.width + x) * 3] > 128
        };
        let border_black = (0..6).all(|k| !read(0, k) && !read(5, k) && !read(k, 0) && !read(k, 5));
        assert!(border_black, "tile {i}: the border cells are not black");
        let code: Vec<bool> = (0..16).map(|k| read(1 + k / 4, 1 + k % 4)).collect();
        // The tile is in the candidate's own orientation: match any rotation of a drawn id.
        let rot = |b: &[bool], q: usize| -> Vec<bool> {
            let mut v = b.to_vec();
            for _ in 0..q {
                v = (0..16).map(|k| v[(3 - k % 4) * 4 + k / 4]).collect();
            }
            v
        };
        if IDS
            .iter()
            .any(|id| (0..4).any(|q| rot(&dict.bits(*id).unwrap(), q) == code))
        {
            matched += 1;
        }
    }
    assert_eq!(matched, 3, "every kept tile shows a drawn marker's bits");
}

#[test]
fn detect_cli_writes_the_pictures() {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let dir = std::env::temp_dir().join(format!("markerloc-debug-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("scene.png");
    markerloc::image::io::save_gray(&scene(&dict), &png).unwrap();
    let out_dir = dir.join("debug");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_markerloc"))
        .args(["detect", "--dict", "DICT_4X4_50", "--debug"])
        .arg(&out_dir)
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut names: Vec<String> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert!(
        names.iter().any(|n| n.starts_with("scene-1-threshold-p0-")),
        "{names:?}"
    );
    assert!(
        names.contains(&"scene-3-candidates.png".to_string()),
        "{names:?}"
    );
    let cand = markerloc::image::io::load_gray(&out_dir.join("scene-3-candidates.png"));
    assert!(cand.is_ok(), "the candidates picture is a readable PNG");
    let _ = std::fs::remove_dir_all(&dir);
}
