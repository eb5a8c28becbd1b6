//! Cameras: the one definition of the geometry ([`model`]: intrinsics, distortion,
//! extrinsics, the blob layout), the YUV conversions ([`yuv`]), the simulated camera
//! ([`render`]) and its sensor ([`sensor`]: light, noise, timing), the frame
//! sources of the camera process ([`source`]: sim, V4L2, file) and the V4L2 cameras ([`v4l2`]).

/// The camera model and the blob layout live in `dualcam-model`, shared with the estimators.
pub use dualcam_model::camera as model;
pub mod render;
pub mod sensor;
#[cfg(feature = "capture")]
pub mod service;
#[cfg(feature = "capture")]
pub mod source;
pub mod v4l2;
/// The YUYV conversions, in the model (the live view uses them without the camera).
pub use dualcam_model::yuv;
