//! The ground camera's pan/tilt head, the paper's Sony EVI-D30.
//!
//! - [`visca`]: the VISCA protocol as bytes (commands, replies, a stream splitter), shared
//!   by the driver and the simulated device;
//! - [`device`]: a simulated EVI-D30 (the head's motion within its limits and speeds, the
//!   lag of its position replies) answering VISCA like the real unit;
//! - [`session`]: the driver's policy (one request in flight, timeouts, retries, a lost head
//!   and its reconnect, the angles at any instant from stamped position replies);
//! - [`driver`]: the session over a serial port, reopened when it goes away;
//! - [`pty`]: the simulated device on a pseudo-terminal, for the real driver to drive;
//! - [`service`]: `dualcam-head`, the head as a service of the set (`head/command` in,
//!   `head/state` out);
//! - [`track`]: the head controller's law (the central blob toward the image centre).

pub mod device;
pub mod driver;
pub mod pty;
pub mod service;
pub mod session;
pub mod track;
pub mod visca;
