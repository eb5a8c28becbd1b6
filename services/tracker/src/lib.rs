//! Colour-blob tracking: [`table`] (colour tables, their file format, building them from
//! labelled samples), [`cmvision`] (the CMVision-class tracker on YUYV), [`prefilter`] (its SIMD chroma
//! prefilter), [`baseline`] (the
//! OpenCV reference tracker) and [`service`] (the `dualcam-tracker` process).

#[cfg(feature = "opencv-baseline")]
pub mod baseline;
pub mod cmvision;
pub mod prefilter;
pub mod service;
pub mod table;
