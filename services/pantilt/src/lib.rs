//! The ground camera's pan/tilt head, the paper's Sony EVI-D30: its driver and its service.
//!
//! - [`visca`], [`device`], [`pty`]: the `dualcam-visca` library (the protocol as bytes, the
//!   simulated EVI-D30, that device on a pty), re-exported;
//! - [`session`]: the driver's policy (one request in flight, timeouts, retries, a lost head
//!   and its reconnect, the angles at any instant from stamped position replies);
//! - [`driver`]: the session over a serial port, reopened when it goes away;
//! - [`service`]: `dualcam-head`, the head as a service of the set (`head/command` in,
//!   `head/state` out, and with `--follow` the head controller on `blobs/ground`);
//! - [`track`]: the head controller's law (the central blob toward the image centre).

pub use dualcam_visca::{self as visca, device, pty};

pub mod driver;
pub mod service;
pub mod session;
pub mod track;
