//! Chessboard detection on rendered views with exact corner truth, in front of clutter that
//! holds small printed checkers (some of exactly the board's size) and next to the board's own
//! outer L-junctions: every view must give every inner corner, in an order that is the board's
//! (row by row, or the same rotated by 180°, which calibration cannot tell apart), each within
//! 0.25 px of the truth. Scenes are those of `markerloc synth-board --chessboard 9x6:0.025
//! --random-camera S --seed S --blur 0.6 --noise 2` for seeds 12 and 13, where a first-found
//! lattice on a background checker, and a lattice shifted by one column onto the L-junctions,
//! had made whole views wrong.

use markerloc::calib::chessboard::find_chessboard;
use markerloc::synth::board::{
    random_camera, random_views, render_board, BoardPattern, BoardScene,
};
use markerloc::synth::{Background, Effects};

#[test]
fn rendered_chessboards_in_clutter_are_found_whole_and_in_order() {
    let (w, h, cols, rows) = (640, 480, 9, 6);
    let pattern = BoardPattern::Chessboard {
        cols,
        rows,
        square: 0.025,
    };
    let mut bad = Vec::new();
    for seed in [12u64, 13] {
        let cam = random_camera(seed, w, h);
        for (k, (rvec, tvec)) in random_views(seed, 25, &cam, w, h, &pattern)
            .into_iter()
            .enumerate()
        {
            let scene = BoardScene {
                width: w,
                height: h,
                camera: cam,
                pattern: pattern.clone(),
                margin: 0.01,
                rvec,
                tvec,
                background: Background::Procedural {
                    seed: seed * 1000 + k as u64,
                    clutter: 0.3,
                },
                effects: Effects {
                    blur_sigma: 0.6,
                    noise_sigma: 2.0,
                    seed: seed * 7919 + k as u64,
                    ..Effects::default()
                },
                levels: [25, 230],
            };
            let (img, truth) = render_board(&scene).unwrap();
            let t: Vec<[f64; 2]> = truth.corners.iter().flatten().copied().collect();
            if t.len() != cols * rows {
                continue; // a corner outside the image: no complete board to find
            }
            let Some(found) = find_chessboard(&img.view().unwrap(), cols, rows) else {
                bad.push(format!("seed {seed} view {k}: not found"));
                continue;
            };
            let err = |rev: bool| {
                found
                    .iter()
                    .enumerate()
                    .map(|(i, p)| {
                        let q = t[if rev { t.len() - 1 - i } else { i }];
                        ((p[0] as f64 - q[0]).powi(2) + (p[1] as f64 - q[1]).powi(2)).sqrt()
                    })
                    .fold(0f64, f64::max)
            };
            let worst = err(false).min(err(true));
            if worst > 0.25 {
                bad.push(format!(
                    "seed {seed} view {k}: worst corner {worst:.2} px off"
                ));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}
