//! Recording a set to MCAP and replaying it.
//!
//! - [`service`]: `dualcam-recorder`, every topic of a set into one MCAP file, at background
//!   priority, never blocking the loop (what it cannot keep up with it counts as missed);
//! - [`topics`] and [`fox`]: the channels and schemas of a recording and Foxglove's forms
//!   of dualcam's messages, from `dualcam-schemas` (the live view shares them);
//! - [`policy`]: what is kept and how losses are counted (pure);
//! - [`writer`]: the file;
//! - [`read`]: reading one back, whole or damaged;
//! - [`ring`]: the flight recorder's ring and its triggers (pure);
//! - [`player`]: `dualcam-player`, a recording's topics published again for a replay;
//! - [`compare`]: a replay's messages against the recording's.

pub mod compare;
pub mod player;
pub mod policy;
pub mod read;
pub mod ring;
pub mod service;
pub mod writer;

pub use dualcam_schemas::{fox, topics};
