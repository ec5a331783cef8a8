//! Real photographs from ../shared/data: OpenCV's tutorial photos (gold corners from OpenCV's
//! tests, custom dictionary), AprilTag's regression photos (reference detector corners), the
//! marker-free backgrounds (no detection at all), and threads = 4 equal to threads = 1.

mod detect_util;

use detect_util::*;
use markerloc::detect::{CornerRefinement, Detector, DetectorParams, Marker};
use markerloc::dictionary::{predefined_names, Dictionary};
use markerloc::image::io::load_gray;
use serde_json::Value;
use std::path::Path;

fn jsonl(p: &Path) -> Vec<Value> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn corners(v: &Value) -> [[f64; 2]; 4] {
    std::array::from_fn(|i| [v[i][0].as_f64().unwrap(), v[i][1].as_f64().unwrap()])
}

fn tutorial_dict(base: &Path, image: &str) -> Dictionary {
    let spec: Value =
        serde_json::from_str(&std::fs::read_to_string(base.join("detect_spec.json")).unwrap())
            .unwrap();
    let name = spec["per_image"][image]
        .as_str()
        .unwrap_or(spec["default_dict"].as_str().unwrap());
    match name.strip_prefix("custom:") {
        Some(file) => Dictionary::load(&base.join(file)).unwrap(),
        None => Dictionary::predefined(name).unwrap(),
    }
}

fn detect(img: &Path, dict: Dictionary, params: DetectorParams) -> Vec<Marker> {
    let g = load_gray(img).unwrap();
    let mut det = Detector::new(vec![dict], params).unwrap();
    det.detect(g.view().unwrap()).to_vec()
}

#[test]
fn tutorial_photos_match_gold_corners() {
    let Some(base) = shared("data/opencv_aruco_tutorial") else {
        return;
    };
    for gold in jsonl(&base.join("gt_gold_corners.jsonl")) {
        let image = gold["image"].as_str().unwrap();
        let dict = tutorial_dict(&base, image);
        let Some(markers) = gold["markers"].as_array() else {
            // Diamonds: only the multiset of ids is known (OpenCV's test finds all 12).
            if let Some(want) = gold["expected_ids_multiset"].as_array() {
                let mut want: Vec<u32> = want.iter().map(|v| v.as_u64().unwrap() as u32).collect();
                let mut got: Vec<u32> = detect(&base.join(image), dict, DetectorParams::default())
                    .iter()
                    .map(|m| m.id)
                    .collect();
                want.sort();
                got.sort();
                assert_eq!(got, want, "{image}");
            }
            continue;
        };
        for (refine, tol) in [
            (CornerRefinement::None, 2.0),
            // The gold corners are OpenCV's integer polygon corners (its own test allows ±1 px),
            // at the centres of the border pixels; refined corners sit on the outer edge, and
            // since the edge ruler (2026-12-22) also undo the photo's gamma/blur bias, which
            // moves them a further 0.1–0.2 px out (gboriginal id 19: 1.42 → 1.61 px in y).
            (CornerRefinement::Lines, 2.0),
        ] {
            let p = DetectorParams {
                corner_refinement: refine,
                ..Default::default()
            };
            let got = detect(&base.join(image), dict.clone(), p);
            assert_eq!(got.len(), markers.len(), "{image} {refine:?}: {got:?}");
            for g in markers {
                let id = g["id"].as_u64().unwrap() as u32;
                let want = corners(&g["corners"]);
                let m = got
                    .iter()
                    .find(|m| m.id == id)
                    .unwrap_or_else(|| panic!("{image}: id {id} missing"));
                for (c, w) in m.corners.iter().zip(&want) {
                    let e = (c[0] as f64 - w[0]).abs().max((c[1] as f64 - w[1]).abs());
                    assert!(e <= tol, "{image} {refine:?} id {id}: {c:?} vs gold {w:?}");
                }
            }
        }
    }
}

#[test]
fn tutorial_photos_find_every_marker_opencv_finds() {
    let Some(base) = shared("data/opencv_aruco_tutorial") else {
        return;
    };
    for cv in jsonl(&base.join("opencv_detect.jsonl")) {
        let image = cv["image"].as_str().unwrap();
        let got = detect(
            &base.join(image),
            tutorial_dict(&base, image),
            DetectorParams::default(),
        );
        let mut ours: Vec<u32> = got.iter().map(|m| m.id).collect();
        let mut theirs: Vec<u32> = cv["markers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["id"].as_u64().unwrap() as u32)
            .collect();
        ours.sort();
        theirs.sort();
        // Every id OpenCV finds, as often as it finds it (we may find more: see the diamonds).
        for id in &theirs {
            let (a, b) = (
                ours.iter().filter(|x| *x == id).count(),
                theirs.iter().filter(|x| *x == id).count(),
            );
            assert!(a >= b, "{image}: id {id} found {a} times, OpenCV {b}");
        }
        // Same markers at the same place (OpenCV's NONE corners are pixel centres: within 1.5 px).
        for m in cv["markers"].as_array().unwrap() {
            let want = corners(&m["corners"]);
            let id = m["id"].as_u64().unwrap() as u32;
            let best = got
                .iter()
                .filter(|g| g.id == id)
                .map(|g| {
                    (0..4)
                        .map(|k| dist(g.corners[k], want[k]))
                        .fold(0.0, f64::max)
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best < 2.0, "{image} id {id}: {best}");
        }
    }
}

#[test]
fn apriltag_photos_find_at_least_the_tags_opencv_finds() {
    let Some(base) = shared("data/apriltag_test_data") else {
        return;
    };
    let dict = Dictionary::predefined("DICT_APRILTAG_36h11").unwrap();
    let cv = jsonl(&base.join("opencv_detect.jsonl"));
    let (mut total_ours, mut total_cv) = (0, 0);
    for line in &cv {
        let image = line["image"].as_str().unwrap();
        let gt_text = std::fs::read_to_string(base.join(image.replace(".jpg", ".txt"))).unwrap();
        let gt: Vec<(u32, [[f64; 2]; 4])> = gt_text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| {
                let nums: Vec<f64> = l
                    .replace(['(', ')', ','], " ")
                    .split_whitespace()
                    .map(|t| t.parse().unwrap())
                    .collect();
                (
                    nums[0] as u32,
                    std::array::from_fn(|k| [nums[1 + 2 * k], nums[2 + 2 * k]]),
                )
            })
            .collect();
        let ours = detect(&base.join(image), dict.clone(), DetectorParams::default());
        let theirs: Vec<(u32, [[f32; 2]; 4])> = line["markers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| {
                let c = corners(&m["corners"]);
                (
                    m["id"].as_u64().unwrap() as u32,
                    c.map(|p| [p[0] as f32, p[1] as f32]),
                )
            })
            .collect();
        let count = |dets: &[(u32, [[f32; 2]; 4])]| {
            gt.iter()
                .filter(|(id, c)| {
                    dets.iter()
                        .any(|(i, d)| i == id && max_dist_any_order(d, c) < 5.0)
                })
                .count()
        };
        let ours_v: Vec<(u32, [[f32; 2]; 4])> = ours.iter().map(|m| (m.id, m.corners)).collect();
        let (n_ours, n_cv) = (count(&ours_v), count(&theirs));
        eprintln!(
            "{image}: GT {} tags, ours {n_ours}, OpenCV {n_cv}",
            gt.len()
        );
        total_ours += n_ours;
        total_cv += n_cv;
        // Every one of our detections that lies on a GT tag has the GT id.
        for m in &ours {
            for (id, c) in &gt {
                if max_dist_any_order(&m.corners, c) < 5.0 {
                    assert_eq!(m.id, *id, "{image}: wrong id at {:?}", m.corners);
                }
            }
        }
    }
    // Over the data set: one very oblique 28 px tag of the first photo is found by OpenCV only,
    // while we find more of the small tags of the second photo.
    assert!(
        total_ours >= total_cv,
        "GT tags found: ours {total_ours} < OpenCV {total_cv}"
    );
}

#[test]
fn backgrounds_have_no_markers_in_any_dictionary() {
    let Some(dir) = shared("data/backgrounds/robo_industrial") else {
        return;
    };
    let dicts: Vec<Dictionary> = predefined_names()
        .iter()
        .map(|n| Dictionary::predefined(n).unwrap())
        .collect();
    let mut det = Detector::new(dicts, DetectorParams::default()).unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "png") {
            let g = load_gray(&p).unwrap();
            let m = det.detect(g.view().unwrap());
            assert!(m.is_empty(), "{}: {m:?}", p.display());
            n += 1;
        }
    }
    assert!(n > 0, "no background images read");
}

#[test]
fn four_threads_give_the_same_markers_as_one() {
    let Some(base) = shared("data/opencv_aruco_tutorial") else {
        return;
    };
    for image in [
        "images/choriginal.jpg",
        "images/gboriginal.jpg",
        "images/singlemarkersoriginal.jpg",
    ] {
        let one = detect(
            &base.join(image),
            tutorial_dict(&base, image),
            DetectorParams::default(),
        );
        let p = DetectorParams {
            threads: 4,
            ..Default::default()
        };
        let four = detect(&base.join(image), tutorial_dict(&base, image), p);
        assert!(!one.is_empty());
        assert_eq!(one, four, "{image}");
    }
}

/// The stages are compiled twice on x86_64 (baseline and x86-64-v3, chosen at run time, see
/// `markerloc::cpu`); both must find the same markers to the last bit. `MARKERLOC_SIMD=baseline`
/// forces the baseline in a process, so the CLI is run both ways on photos and on a rendered
/// cluttered scene. (Where the CPU has no AVX2, or on aarch64, both runs take the same path and
/// this only checks determinism.)
#[test]
fn x86_64_v3_stages_find_exactly_what_the_baseline_finds() {
    use std::process::Command;
    let exe = env!("CARGO_BIN_EXE_markerloc");
    let dir = std::env::temp_dir().join(format!("markerloc_simd_{}", std::process::id()));
    let synth = Command::new(exe)
        .args([
            "synth",
            "--count",
            "2",
            "--markers",
            "6",
            "--size",
            "1280x720",
        ])
        .args([
            "--seed",
            "5",
            "--clutter",
            "0.9",
            "--noise",
            "4",
            "--dict",
            "DICT_6X6_250",
        ])
        .arg("-o")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );
    let mut sets: Vec<(String, Vec<std::path::PathBuf>)> = vec![(
        "DICT_6X6_250".into(),
        (0..2)
            .map(|k| dir.join(format!("scene_{k:04}.png")))
            .collect(),
    )];
    if let Some(base) = shared("data/apriltag_test_data") {
        let jpgs = std::fs::read_dir(&base)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "jpg"))
            .collect();
        sets.push(("DICT_APRILTAG_36h11".into(), jpgs));
    }
    for (dict, images) in sets {
        let run = |baseline: bool| {
            let mut c = Command::new(exe);
            c.args(["detect", "--dict", &dict, "--inverted"])
                .args(&images);
            if baseline {
                c.env("MARKERLOC_SIMD", "baseline");
            } else {
                c.env_remove("MARKERLOC_SIMD");
            }
            let out = c.output().unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            String::from_utf8(out.stdout).unwrap()
        };
        let (fast, base) = (run(false), run(true));
        assert!(fast.matches("\"id\"").count() >= 4, "{dict}: {fast}");
        assert_eq!(fast, base, "{dict}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Two tags of the AprilTag photo 34139872896 that the reference detector finds and the
/// detector lost until issue 16's hull quads and second reading: a 35 px tag on the shadowed
/// underside of a cube, whose grey cells break its border so that the contour has a notch 5 px
/// deep in one side (no four-side fit; `quad_hull_solidity`), and a 42 × 10 px tag seen almost
/// edge-on, whose quad corners read the border cells half a cell off (it decodes at its refined
/// corners; `decode_refined_retry`). Truth: the reference detector's corners (its pixel
/// convention, 0.5 px from OpenCV's).
#[test]
fn apriltag_photo_tags_with_a_notched_border_or_half_a_cell_off_are_found() {
    let Some(base) = shared("data/apriltag_test_data") else {
        return;
    };
    let img = base.join("34139872896_defdb2f8d9_c.jpg");
    let dict = Dictionary::predefined("DICT_APRILTAG_36h11").unwrap();
    let at = |c: [[f64; 2]; 4]| c.map(|p| [p[0] - 0.5, p[1] - 0.5]);
    let notched = at([
        [449.6035, 294.2907],
        [408.7995, 289.9406],
        [394.2166, 316.1437],
        [435.2841, 319.5461],
    ]);
    let edge_on = at([
        [708.7199, 356.2537],
        [723.1980, 347.7975],
        [681.8147, 345.8170],
        [666.7383, 354.4589],
    ]);
    let found = |params: DetectorParams, truth: &[[f64; 2]; 4]| {
        let ms = detect(&img, dict.clone(), params);
        ms.iter()
            .filter(|m| m.id == 0)
            .map(|m| max_dist_any_order(&m.corners, truth))
            .fold(f64::INFINITY, f64::min)
    };
    let now = DetectorParams::default();
    for (name, truth) in [("notched", &notched), ("edge-on", &edge_on)] {
        let e = found(now.clone(), truth);
        assert!(e < 1.5, "{name} tag: nearest id-0 corners {e:.2} px off");
    }
    // Without the new stages each is lost (so this test can fail).
    let no_hull = DetectorParams {
        quad_hull_solidity: 0.0,
        ..now.clone()
    };
    assert!(found(no_hull, &notched) > 5.0);
    let no_retry = DetectorParams {
        decode_refined_retry: false,
        ..now
    };
    assert!(found(no_retry, &edge_on) > 5.0);
}
