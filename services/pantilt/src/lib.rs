//! The ground camera's pan/tilt head, the paper's Sony EVI-D30.
//!
//! - [`visca`]: the VISCA protocol as bytes (commands, replies, a stream splitter), shared
//!   by the driver and the simulated device.

pub mod visca;
