//! The flight controller's firmware in the loop: Betaflight's own code, built for Linux as
//! its SITL target, stands between the transmitter and the simulated plant, as a flight
//! controller stands between a radio receiver and the motors.
//!
//! - [`sitl`]: the SITL's UDP packets (vehicle state in on 9003, RC in on 9004, motor
//!   outputs out on 9002) and the frame conversions from the plant's truth;
//! - [`motor`]: the motor model from the firmware's outputs to the plant's rotor forces;
//! - [`setup`]: the firmware's configuration as CLI lines, applied and read back by our
//!   code (receiver, arming switch, angle mode, failsafe, motor direction);
//! - [`link`]: the firmware's MSP/CLI port (TCP 5761) and the SITL process;
//! - [`rc`]: the gate that passes the transmitter's RC to the firmware once it has started;
//! - [`service`]: the `dualcam-fc` process.
//!
//! The RC packet the SITL reads is written by the transmitter (`protocol = "sitl-rc"`), to
//! the bridge's gate (UDP 9014), which passes it on to the SITL's RC input.
//!
//! ```
//! use dualcam_fc::motor::Motors;
//! let mut m = Motors::new(10.0, 0.0);
//! assert_eq!(m.step(&[0.5; 4], 0.001), [2.5; 4]);
//! ```

pub mod link;
pub mod motor;
pub mod rc;
pub mod service;
pub mod setup;
pub mod sitl;
