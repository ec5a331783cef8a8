//! Custom dictionaries: deterministic per seed, the reported minimum distance equals an
//! independent brute force, a small 4x4 set beats DICT_4X4_50's distance, and the file works
//! with Dictionary::load / resolve and with `--dict` on the command line.

use markerloc::dictionary::generate::{generate, GenerateOptions};
use markerloc::dictionary::Dictionary;

fn opts(n: usize, k: usize, seed: u64) -> GenerateOptions {
    GenerateOptions {
        marker_size: n,
        count: k,
        seed,
        patience: 2000,
        improve_iterations: 5000,
        name: format!("t{n}_{k}_{seed}"),
    }
}

/// Brute force on bit matrices, independent of the library's `rotate`: rotating a matrix by a
/// quarter turn maps (r, c) to (c, n-1-r); any consistent direction gives the same distances.
fn brute_min_distance(codes: &[u64], n: usize) -> u32 {
    let grid = |code: u64| -> Vec<Vec<bool>> {
        (0..n)
            .map(|r| (0..n).map(|c| (code >> (r * n + c)) & 1 == 1).collect())
            .collect()
    };
    let rot = |g: &Vec<Vec<bool>>| -> Vec<Vec<bool>> {
        (0..n)
            .map(|r| (0..n).map(|c| g[n - 1 - c][r]).collect())
            .collect()
    };
    let dist = |a: &Vec<Vec<bool>>, b: &Vec<Vec<bool>>| -> u32 {
        (0..n)
            .flat_map(|r| (0..n).map(move |c| (r, c)))
            .filter(|&(r, c)| a[r][c] != b[r][c])
            .count() as u32
    };
    let mut best = u32::MAX;
    for (i, &a) in codes.iter().enumerate() {
        let ga = grid(a);
        let mut g = ga.clone();
        for _ in 0..3 {
            g = rot(&g);
            best = best.min(dist(&ga, &g));
        }
        for &b in &codes[i + 1..] {
            let mut gb = grid(b);
            for _ in 0..4 {
                best = best.min(dist(&ga, &gb));
                gb = rot(&gb);
            }
        }
    }
    best
}

#[test]
fn same_seed_same_dictionary_other_seed_other_dictionary() {
    let a = generate(&opts(5, 20, 42)).unwrap();
    let b = generate(&opts(5, 20, 42)).unwrap();
    let c = generate(&opts(5, 20, 43)).unwrap();
    assert_eq!(a.codes, b.codes);
    assert_ne!(a.codes, c.codes);
    assert_eq!(a.len(), 20);
}

#[test]
fn reported_distance_is_the_brute_force_distance() {
    for (n, k, seed) in [(4, 8, 1), (4, 30, 2), (5, 25, 3), (6, 40, 4)] {
        let d = generate(&opts(n, k, seed)).unwrap();
        let brute = brute_min_distance(&d.codes, n);
        assert_eq!(d.min_distance(), brute, "{n}x{n} k={k}");
        let f = d.to_file();
        assert_eq!(f.min_distance, Some(brute));
        assert_eq!(f.max_correction_bits, (brute - 1) / 2);
        assert!(brute >= 1);
    }
}

#[test]
fn small_custom_4x4_beats_dict_4x4_50() {
    let custom = generate(&opts(4, 8, 1)).unwrap();
    let opencv = Dictionary::predefined("DICT_4X4_50").unwrap();
    let c = brute_min_distance(&custom.codes, 4);
    let o = brute_min_distance(&opencv.codes, 4);
    let o8 = brute_min_distance(&opencv.codes[..8], 4);
    eprintln!(
        "min distance: custom 4x4 (8 markers, seed 1) = {c}; DICT_4X4_50 = {o}; its first 8 = {o8}"
    );
    assert!(c > o, "custom {c} vs DICT_4X4_50 {o}");
    assert!(c >= o8, "custom {c} vs first 8 of DICT_4X4_50 {o8}");
}

#[test]
fn generated_file_loads_and_every_dict_command_accepts_it() {
    let dir = std::env::temp_dir().join(format!("markerloc-dictgen-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("custom.json");
    let exe = env!("CARGO_BIN_EXE_markerloc");
    let p = path.to_str().unwrap();
    let o = std::process::Command::new(exe)
        .args([
            "dictionary",
            "--marker-size",
            "4",
            "--count",
            "12",
            "--seed",
            "9",
            "--max-iterations",
            "2000",
            "-o",
            p,
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "marker_size",
        "count",
        "min_distance",
        "max_correction_bits",
        "seed",
    ] {
        assert!(line.get(k).is_some(), "summary lacks {k}: {line}");
    }
    let loaded = Dictionary::load(&path).unwrap();
    let resolved = Dictionary::resolve(p).unwrap();
    assert_eq!(loaded.codes, resolved.codes);
    assert_eq!(loaded.len(), 12);
    assert_eq!(
        line["min_distance"].as_u64().unwrap() as u32,
        brute_min_distance(&loaded.codes, 4)
    );
    assert_eq!(
        loaded.max_correction_bits as u64,
        line["max_correction_bits"].as_u64().unwrap()
    );
    let out = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let cmds: Vec<Vec<String>> = vec![
        vec![
            "marker",
            "--dict",
            p,
            "--id",
            "11",
            "--size",
            "60",
            "-o",
            &out("m.png"),
        ],
        vec![
            "charuco",
            "--dict",
            p,
            "--squares",
            "4x5",
            "--square-length",
            "1",
            "--marker-length",
            "0.7",
            "--size",
            "200x250",
            "-o",
            &out("b.png"),
        ],
        vec![
            "sheet",
            "--dict",
            p,
            "--ids",
            "0-11",
            "--marker-mm",
            "30",
            "-o",
            &out("s.pdf"),
        ],
    ]
    .into_iter()
    .map(|v| v.into_iter().map(String::from).collect())
    .collect();
    for c in cmds {
        let o = std::process::Command::new(exe).args(&c).output().unwrap();
        assert!(
            o.status.success(),
            "{c:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let img = markerloc::image::io::load_gray(&dir.join("m.png")).unwrap();
    assert_eq!(
        img,
        markerloc::render::marker::render_marker(&loaded, 11, 60, 1).unwrap()
    );
    let o = std::process::Command::new(exe)
        .args([
            "marker",
            "--dict",
            p,
            "--id",
            "12",
            "--size",
            "60",
            "-o",
            &out("x.png"),
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("valid ids: 0..=11"));
    let _ = std::fs::remove_dir_all(&dir);
}
