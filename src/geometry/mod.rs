//! Geometry: the camera model and its files, rigid transforms, and the pose solvers
//! (IPPE for squares, Levenberg–Marquardt refinement) that `pose` and `locate` build on.

pub mod camera;
pub mod camera_file;
pub mod homography;
pub mod ippe;
pub mod lm;
pub mod se3;
mod yaml_subset;

pub use camera::Camera;
pub use camera_file::{load_camera, parse_camera, save_camera, CameraFileFormat};
pub use se3::{EulerOrder, Pose};
