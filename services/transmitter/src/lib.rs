//! The transmitter's domain code: the one process that touches the vehicle.
//!
//! - [`arbiter`]: active-generation forwarding with an exact switch at a frame seq, eq. (32)
//!   limits, a rate limit, NaN rejection, the watchdog failsafe and arming;
//! - [`arming`]: the arm sequence a flight controller accepts, paced by its read-back;
//! - [`channels`]: u1..u4 to RC channels through a channel map and calibrations;
//! - [`msp`]: MultiWii Serial Protocol v1 and v2, MSP_SET_RAW_RC;
//! - [`crsf`]: CRSF RC-channels frames;
//! - [`crc`]: CRC-8/DVB-S2, shared by MSP v2 and CRSF;
//! - [`mav`]: MAVLink out (RC override, attitude targets, heartbeat, arming) and read back;
//! - [`rate`]: each serial output's frame schedule (its rate exactly, commands at once);
//! - [`serial`]: the serial link with fault handling and reconnect;
//! - [`config`]: the TOML configuration, checked;
//! - [`service`]: the `dualcam-transmitter` process.

pub mod arbiter;
pub mod arming;
pub mod channels;
pub mod config;
pub use dualcam_msp::crc;
pub mod crsf;
pub use dualcam_msp as msp;
pub mod mav;
pub mod origin;
pub mod rate;
pub mod serial;
pub mod service;
