//! The ground robot of the paper's §6 plan: a differential-drive robot that carries the
//! ground camera and a landing platform (the rig's `[rover]` section).
//!
//! ```toml
//! [rover]
//! camera-height = 0.30        # m: the ground camera's optical centre above the floor …
//! camera-offset = [0.0, 0.0]  # … and ahead of / left of the axle's centre, m
//! platform-size = [0.60, 0.60]  # m: the landing platform, centred on the camera, x by y
//! platform-z = 0.0            # m: its top in the robot's frame R (0: the stand over the lens)
//! wheel-base = 0.40           # m: between the wheels
//! max-speed = 1.0             # m/s
//! max-turn-rate-deg = 90.0    # deg/s
//! max-accel = 0.5             # m/s²
//! max-turn-accel-deg = 180.0  # deg/s²
//! slip = 0.0                  # mean fraction of the wheels' speed lost to slip (realism)
//! slip-noise = 0.0            # its standard deviation, per wheel, redrawn every 0.1 s
//! odometry-scale-error = 0.0  # the encoders' scale error (left +, right −): odometry drifts
//! seed = 1
//! ```
//!
//! The robot's frame R: origin at the ground camera's optical centre (as W is for a fixed
//! camera, so that the rig's ground camera and ground blobs are written in R unchanged),
//! x forward, z up. Blobs `on = "ground"` ride the robot. The estimator's poses are in R.

use serde::Deserialize;

use crate::config::{ConfigError, Range};

/// The `[rover]` section of a rig, checked.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RoverSpec {
    pub camera_height: f64,
    pub camera_offset: [f64; 2],
    pub platform_size: [f64; 2],
    pub platform_z: f64,
    pub wheel_base: f64,
    pub max_speed: f64,
    pub max_turn_rate_deg: f64,
    pub max_accel: f64,
    pub max_turn_accel_deg: f64,
    pub slip: f64,
    pub slip_noise: f64,
    pub odometry_scale_error: f64,
    pub seed: u64,
}

impl Default for RoverSpec {
    fn default() -> Self {
        Self {
            camera_height: 0.30,
            camera_offset: [0.0, 0.0],
            platform_size: [0.60, 0.60],
            platform_z: 0.0,
            wheel_base: 0.40,
            max_speed: 1.0,
            max_turn_rate_deg: 90.0,
            max_accel: 0.5,
            max_turn_accel_deg: 180.0,
            slip: 0.0,
            slip_noise: 0.0,
            odometry_scale_error: 0.0,
            seed: 1,
        }
    }
}

impl RoverSpec {
    /// Every number in its range, declared once.
    fn ranges(&self) -> [Range; 14] {
        let f = "(a fraction)";
        [
            Range::closed("camera-height", self.camera_height, 0.0, 3.0, "m"),
            Range::closed("camera-offset", self.camera_offset[0], -2.0, 2.0, "m"),
            Range::closed("camera-offset", self.camera_offset[1], -2.0, 2.0, "m"),
            Range::closed("platform-size", self.platform_size[0], 0.1, 5.0, "m"),
            Range::closed("platform-size", self.platform_size[1], 0.1, 5.0, "m"),
            Range::closed("platform-z", self.platform_z, -1.0, 1.0, "m"),
            Range::closed("wheel-base", self.wheel_base, 0.05, 5.0, "m"),
            Range::closed("max-speed", self.max_speed, 0.01, 10.0, "m/s"),
            Range::closed(
                "max-turn-rate-deg",
                self.max_turn_rate_deg,
                1.0,
                720.0,
                "deg/s",
            ),
            Range::closed("max-accel", self.max_accel, 0.01, 20.0, "m/s²"),
            Range::closed(
                "max-turn-accel-deg",
                self.max_turn_accel_deg,
                1.0,
                3600.0,
                "deg/s²",
            ),
            Range::closed("slip", self.slip, 0.0, 0.5, f),
            Range::closed("slip-noise", self.slip_noise, 0.0, 0.5, f),
            Range::closed(
                "odometry-scale-error",
                self.odometry_scale_error,
                -0.2,
                0.2,
                f,
            ),
        ]
    }

    /// Checks every number; errors name the file, the line and the key under `prefix`.
    pub fn check(&self, prefix: &str, text: &str, file: &str) -> Result<(), ConfigError> {
        if self.camera_height + self.platform_z < 0.05 {
            return Err(ConfigError::at(
                file,
                text,
                &format!("{prefix}.platform-z"),
                format!(
                    "{}: the platform's top would be {:.2} m above the floor (camera-height {} plus platform-z): put it at least 0.05 m above",
                    self.platform_z,
                    self.camera_height + self.platform_z,
                    self.camera_height
                ),
            ));
        }
        match crate::config::out_of_range(&self.ranges()) {
            Some((key, message)) => Err(ConfigError::at(
                file,
                text,
                &format!("{prefix}.{key}"),
                message,
            )),
            None => Ok(()),
        }
    }

    /// True when the point (x, y) of R is over the platform.
    pub fn over_platform(&self, x: f64, y: f64) -> bool {
        x.abs() <= self.platform_size[0] / 2.0 && y.abs() <= self.platform_size[1] / 2.0
    }

    /// The floor's height in R, m.
    pub fn floor_z(&self) -> f64 {
        -self.camera_height
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_number_out_of_range_is_named_with_its_line() {
        let text = "[rover]\nwheel-base = 0.4\nmax-speed = -1.0\n";
        let spec = RoverSpec {
            max_speed: -1.0,
            ..RoverSpec::default()
        };
        let e = spec.check("rover", text, "r.toml").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (3, "rover.max-speed"));
        assert!(e.message.contains("[0.01, 10] m/s"), "{e}");
        assert!(RoverSpec::default().check("rover", "", "r.toml").is_ok());
        let floor = RoverSpec {
            camera_height: 0.1,
            platform_z: -0.1,
            ..RoverSpec::default()
        };
        let e = floor.check("rover", text, "r.toml").unwrap_err();
        assert!(e.message.contains("above the floor"), "{e}");
    }

    #[test]
    fn the_platform_is_centred_on_the_camera() {
        let s = RoverSpec::default();
        assert!(s.over_platform(0.29, -0.29));
        assert!(!s.over_platform(0.31, 0.0));
        assert_eq!(s.floor_z(), -0.30);
    }
}
