//! Ground truth of a rendered scene, in OpenCV's conventions so OpenCV's detector output can be
//! scored against it directly (see `scripts/eval_detect.py`).

use super::{SceneSpec, SynthCamera};
use serde::{Deserialize, Serialize};

/// What a scene contains, as the detector should report it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Image file name (set by the writer of `truth.jsonl`, relative to that file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    pub width: usize,
    pub height: usize,
    pub camera: SynthCamera,
    /// OpenCV's dictionary name (e.g. `DICT_4X4_50`).
    pub dictionary: String,
    pub markers: Vec<MarkerTruth>,
}

/// One marker's truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarkerTruth {
    pub id: u32,
    pub dictionary: String,
    /// TL, TR, BR, BL of the black border square (the marker's canonical orientation), in
    /// pixels with the centre of the top-left pixel at (0, 0) — what `detectMarkers` returns.
    pub corners: [[f64; 2]; 4],
    /// Mean side of the projected corner quad (perimeter / 4), pixels.
    pub side_px: f64,
    /// Marker → camera pose, `solvePnP` convention for the object corners
    /// (−L/2, L/2, 0), (L/2, L/2, 0), (L/2, −L/2, 0), (−L/2, −L/2, 0).
    pub rvec: [f64; 3],
    pub tvec: [f64; 3],
    pub length_m: f64,
    pub border_bits: u32,
    /// All four corners project in front of the camera, inside the image, with the printed face
    /// towards the camera. A detector can only be expected to find markers with this set.
    pub visible: bool,
}

impl GroundTruth {
    /// The truth of `spec`: the four 3D corners projected through the spec's camera.
    pub fn from_spec(spec: &SceneSpec) -> Self {
        let markers = spec
            .markers
            .iter()
            .map(|m| {
                let mut visible = true;
                let corners = m.corners_camera().map(|p| {
                    spec.camera.project([p.x, p.y, p.z]).unwrap_or_else(|| {
                        visible = false;
                        [-1.0e9, -1.0e9]
                    })
                });
                let (w, h) = (spec.width as f64, spec.height as f64);
                visible &= corners
                    .iter()
                    .all(|c| c[0] >= -0.5 && c[1] >= -0.5 && c[0] <= w - 0.5 && c[1] <= h - 0.5);
                let normal = m.rotation().column(2).into_owned();
                visible &= normal.dot(&nalgebra::Vector3::from(m.tvec)) < 0.0;
                let side_px = (0..4)
                    .map(|k| {
                        let (a, b) = (corners[k], corners[(k + 1) % 4]);
                        (a[0] - b[0]).hypot(a[1] - b[1])
                    })
                    .sum::<f64>()
                    / 4.0;
                MarkerTruth {
                    id: m.id,
                    dictionary: spec.dictionary.name.clone(),
                    corners,
                    side_px,
                    rvec: m.rvec,
                    tvec: m.tvec,
                    length_m: m.length_m,
                    border_bits: m.border_bits,
                    visible,
                }
            })
            .collect();
        Self {
            image: None,
            width: spec.width,
            height: spec.height,
            camera: spec.camera,
            dictionary: spec.dictionary.name.clone(),
            markers,
        }
    }
}
