//! From u1..u4 to RC channels: the channel map (which stick or switch each output channel
//! carries, e.g. "AETR1234": aileron = roll, elevator = pitch, throttle, rudder = yaw, then
//! AUX1..AUX4) and per-channel calibration in microseconds.
//!
//! Sticks are proportional to the inputs' eq. (32) envelope: throttle spans
//! [0, u1max] over [min, max]; roll (u3), pitch (u2) and yaw (u4) span ±limit over
//! [min, max] around the centre. AUX1 is the arm switch (max armed, min disarmed); the other
//! AUX channels sit at min.

use dualcam_ipc::AttitudeSetpoint;

pub use crate::arming::Arm;
use dualcam_model::{InputLimits, QuadParams};
use serde::Deserialize;

/// What an output channel carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Roll stick (aileron), from u3.
    Roll,
    /// Pitch stick (elevator), from u2.
    Pitch,
    /// Throttle, from u1.
    Throttle,
    /// Yaw stick (rudder), from u4.
    Yaw,
    /// AUX n (1-based); AUX1 is the arm switch.
    Aux(u8),
}

/// Calibration of one channel, µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct Calibration {
    pub min: u16,
    pub center: u16,
    pub max: u16,
    pub reversed: bool,
}

impl Default for Calibration {
    fn default() -> Self {
        Self {
            min: 1000,
            center: 1500,
            max: 2000,
            reversed: false,
        }
    }
}

/// What the sticks carry.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Setpoints {
    /// The paper's inputs: throttle from u1, roll, pitch and yaw sticks from u3, u2, u4
    /// over their eq. (32) envelope (a receiver straight to the motors' mixer).
    #[default]
    Rotor,
    /// A flight controller in angle mode: throttle for the thrust, the roll and pitch
    /// sticks the angles (over the firmware's angle limit), the yaw stick a rate.
    Angle(AngleMode),
}

/// How a flight controller in angle mode reads the sticks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AngleMode {
    /// The angle at full stick, rad.
    pub angle_limit: f64,
    /// The yaw rate per unit of stick near the centre, rad/s.
    pub yaw_rate: f64,
    /// The motor output at zero throttle (armed), 0..1.
    pub motor_idle: f64,
    /// The throttle stick's zero, µs.
    pub min_check: u16,
}

impl AngleMode {
    /// The throttle stick position (0..1 over 1000..2000 µs) for a thrust of `u1` m/s², by
    /// the motor model of `dualcam-fc` (F = Fmax·s², s = idle + (1 − idle)·t with t the
    /// throttle over min_check..2000).
    pub fn throttle(&self, p: &QuadParams, u1: f64) -> f64 {
        let per_rotor = (p.mass * u1 / 4.0).max(0.0);
        let s = (per_rotor / p.fmax).sqrt().min(1.0);
        let t = ((s - self.motor_idle) / (1.0 - self.motor_idle)).clamp(0.0, 1.0);
        let lo = (f64::from(self.min_check) - 1000.0) / 1000.0;
        lo + (1.0 - lo) * t
    }
}

/// A set-point's roll, pitch (rad) and yaw rate (rad/s); level and no rate when the law gave
/// none (`valid` 0).
pub fn angles(a: &AttitudeSetpoint) -> (f64, f64, f64) {
    if a.valid == 1 {
        (a.roll, a.pitch, a.yaw_rate)
    } else {
        (0.0, 0.0, 0.0)
    }
}

/// A channel map with calibrations.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelMap {
    /// Role of each output channel, in order.
    pub roles: Vec<Role>,
    /// Calibration of each output channel.
    pub calibration: Vec<Calibration>,
    /// What the sticks carry.
    pub setpoints: Setpoints,
}

/// A channel map or calibration that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MapError {
    /// A letter that is none of A, E, T, R, 1–8.
    #[error(
        "channel map {map:?}: {c:?} is not a channel (use A E T R for the sticks and 1-8 for AUX)"
    )]
    Unknown { map: String, c: char },
    /// The same role twice.
    #[error("channel map {map:?}: {c:?} appears twice")]
    Duplicate { map: String, c: char },
    /// A stick missing.
    #[error("channel map {map:?}: needs all of A, E, T and R")]
    MissingStick { map: String },
    /// More channels than a frame carries.
    #[error("channel map {map:?}: at most 16 channels")]
    TooMany { map: String },
    /// Calibration out of order or out of 800..=2200 µs.
    #[error(
        "calibration of channel {channel}: need 800 <= min < center < max <= 2200 µs, got {min}/{center}/{max}"
    )]
    Calibration {
        channel: usize,
        min: u16,
        center: u16,
        max: u16,
    },
    /// Calibration list length differs from the map.
    #[error("{got} calibrations for a map of {want} channels")]
    CalibrationCount { got: usize, want: usize },
}

impl ChannelMap {
    /// Parses a map such as "AETR1234" with default calibrations.
    pub fn parse(map: &str) -> Result<Self, MapError> {
        let mut roles = Vec::new();
        for c in map.chars() {
            let role = match c.to_ascii_uppercase() {
                'A' => Role::Roll,
                'E' => Role::Pitch,
                'T' => Role::Throttle,
                'R' => Role::Yaw,
                d @ '1'..='8' => Role::Aux(d as u8 - b'0'),
                _ => return Err(MapError::Unknown { map: map.into(), c }),
            };
            if roles.contains(&role) {
                return Err(MapError::Duplicate { map: map.into(), c });
            }
            roles.push(role);
        }
        if roles.len() > 16 {
            return Err(MapError::TooMany { map: map.into() });
        }
        for r in [Role::Roll, Role::Pitch, Role::Throttle, Role::Yaw] {
            if !roles.contains(&r) {
                return Err(MapError::MissingStick { map: map.into() });
            }
        }
        let calibration = vec![Calibration::default(); roles.len()];
        Ok(Self {
            roles,
            calibration,
            setpoints: Setpoints::Rotor,
        })
    }

    /// Replaces the calibrations, checking each.
    pub fn with_calibration(mut self, cal: Vec<Calibration>) -> Result<Self, MapError> {
        if cal.len() != self.roles.len() {
            return Err(MapError::CalibrationCount {
                got: cal.len(),
                want: self.roles.len(),
            });
        }
        for (channel, c) in cal.iter().enumerate() {
            if !(800 <= c.min && c.min < c.center && c.center < c.max && c.max <= 2200) {
                return Err(MapError::Calibration {
                    channel,
                    min: c.min,
                    center: c.center,
                    max: c.max,
                });
            }
        }
        self.calibration = cal;
        Ok(self)
    }

    /// The channel values (µs) for inputs `u` (already limited), armed or not. Disarmed:
    /// throttle at min, sticks centred, arm switch off, whatever `u` says.
    pub fn channels(&self, u: &[f64; 4], limits: &InputLimits, armed: bool) -> Vec<u16> {
        self.channels_for(u, None, limits, armed)
    }

    /// The channel values (µs) for inputs `u` and, in angle mode, the set-point `att`
    /// (`None`, or invalid: level, no yaw rate; its thrust is always `u`'s u1, already
    /// rate-limited). `p` is the vehicle, for the thrust map.
    pub fn channels_for(
        &self,
        u: &[f64; 4],
        att: Option<(&AttitudeSetpoint, &QuadParams)>,
        limits: &InputLimits,
        arm: impl Into<Arm>,
    ) -> Vec<u16> {
        let arm = arm.into();
        // the sticks carry the command only when armed; the switch is on while arming too
        let armed = arm == Arm::On;
        let switch = arm != Arm::Off;
        let angle = match (self.setpoints, att) {
            (Setpoints::Angle(m), Some((a, p))) => {
                let (roll, pitch, yaw_rate) = angles(a);
                Some((
                    m.throttle(p, u[0]),
                    roll / m.angle_limit,
                    // the stick forward is nose down: our pitch about y (left) is positive
                    // nose down
                    pitch / m.angle_limit,
                    // the stick right is a yaw to the right: our yaw rate is positive left
                    -yaw_rate / m.yaw_rate,
                ))
            }
            (Setpoints::Angle(_), None) => Some((0.0, 0.0, 0.0, 0.0)),
            _ => None,
        };
        self.roles
            .iter()
            .zip(&self.calibration)
            .map(|(role, cal)| {
                // position in [-1, 1] (sticks) or [0, 1] (throttle, switches)
                let (pos, unipolar) = match (role, angle) {
                    (Role::Throttle, Some((t, ..))) if armed => (t.clamp(0.0, 1.0), true),
                    (Role::Roll, Some((_, r, ..))) if armed => (r.clamp(-1.0, 1.0), false),
                    (Role::Pitch, Some((_, _, p, _))) if armed => (p.clamp(-1.0, 1.0), false),
                    (Role::Yaw, Some((.., y))) if armed => (y.clamp(-1.0, 1.0), false),
                    (role, _) => match role {
                        Role::Throttle if armed => ((u[0] / limits.hi[0]).clamp(0.0, 1.0), true),
                        Role::Throttle => (0.0, true),
                        Role::Pitch if armed => ((u[1] / limits.hi[1]).clamp(-1.0, 1.0), false),
                        Role::Roll if armed => ((u[2] / limits.hi[2]).clamp(-1.0, 1.0), false),
                        Role::Yaw if armed => ((u[3] / limits.hi[3]).clamp(-1.0, 1.0), false),
                        Role::Pitch | Role::Roll | Role::Yaw => (0.0, false),
                        Role::Aux(1) => (if switch { 1.0 } else { 0.0 }, true),
                        Role::Aux(_) => (0.0, true),
                    },
                };
                let pos = if pos.is_finite() { pos } else { 0.0 };
                let (lo, mid, hi) = (
                    f64::from(cal.min),
                    f64::from(cal.center),
                    f64::from(cal.max),
                );
                let us = if unipolar {
                    let p = if cal.reversed { 1.0 - pos } else { pos };
                    lo + (hi - lo) * p
                } else {
                    let p = if cal.reversed { -pos } else { pos };
                    if p >= 0.0 {
                        mid + (hi - mid) * p
                    } else {
                        mid + (mid - lo) * p
                    }
                };
                us.round() as u16
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_model::QuadParams;

    #[test]
    fn angle_mode_sticks_are_angles_and_the_throttle_follows_the_motor_model() {
        let p = QuadParams::PAPER;
        let m = AngleMode {
            angle_limit: 60f64.to_radians(),
            yaw_rate: 70f64.to_radians(),
            motor_idle: 0.055,
            min_check: 1050,
        };
        let mut map = ChannelMap::parse("AETR1234").unwrap();
        map.setpoints = Setpoints::Angle(m);
        let limits = InputLimits::eq32(&p);
        let att = AttitudeSetpoint {
            valid: 1,
            thrust: p.g,
            roll: 6f64.to_radians(),
            pitch: -12f64.to_radians(),
            yaw_rate: 7f64.to_radians(),
            body_rates: [0.0; 3],
        };
        let u = [p.g, 0.0, 0.0, 0.0];
        let ch = map.channels_for(&u, Some((&att, &p)), &limits, true);
        // roll 6° of 60: +0.1; pitch −12° (nose up): −0.2; yaw 7°/s left: −0.1 of 70°/s
        assert_eq!((ch[0], ch[1], ch[3], ch[4]), (1550, 1400, 1450, 2000));
        // hover: each rotor m g / 4 = 1.373 N of 10 → output 0.3706 → throttle 0.334 over
        // 1050..2000
        let s: f64 = (p.mass * p.g / 4.0 / p.fmax).sqrt();
        let want = 1050.0 + 950.0 * (s - 0.055) / 0.945;
        assert!((f64::from(ch[2]) - want).abs() <= 1.0, "{ch:?} {want}");
        // an invalid set-point (a failsafe's) is level, the thrust stays
        let level = map.channels_for(&u, Some((&AttitudeSetpoint::default(), &p)), &limits, true);
        assert_eq!(
            (level[0], level[1], level[2], level[3]),
            (1500, 1500, ch[2], 1500)
        );
        // disarmed: throttle low, arm switch off, whatever the set-point
        let off = map.channels_for(&u, Some((&att, &p)), &limits, false);
        assert_eq!((off[2], off[4]), (1000, 1000));
        // arming: the switch on, the throttle still low, the sticks centred
        let arming = map.channels_for(&u, Some((&att, &p)), &limits, Arm::Arming);
        assert_eq!(arming[..5], [1500, 1500, 1000, 1500, 2000]);
        // rotor outputs ignore the set-point
        let rotor = ChannelMap::parse("AETR1234").unwrap();
        assert_eq!(
            rotor.channels_for(&u, Some((&att, &p)), &limits, true),
            rotor.channels(&u, &limits, true)
        );
    }

    #[test]
    fn maps_are_checked() {
        assert!(ChannelMap::parse("AETR1234").is_ok());
        assert!(matches!(
            ChannelMap::parse("AETRA"),
            Err(MapError::Duplicate { c: 'A', .. })
        ));
        assert!(matches!(
            ChannelMap::parse("AETX"),
            Err(MapError::Unknown { c: 'X', .. })
        ));
        assert!(matches!(
            ChannelMap::parse("AET1"),
            Err(MapError::MissingStick { .. })
        ));
        let bad = Calibration {
            min: 1600,
            ..Calibration::default()
        };
        let e = ChannelMap::parse("AETR")
            .unwrap()
            .with_calibration(vec![bad; 4])
            .unwrap_err();
        assert!(e.to_string().contains("channel 0"), "{e}");
    }

    #[test]
    fn sticks_follow_the_inputs_and_disarmed_is_safe() {
        let p = QuadParams::PAPER;
        let lim = InputLimits::eq32(&p);
        let m = ChannelMap::parse("AETR1").unwrap();
        let u = [lim.hi[0] / 2.0, lim.hi[1], -lim.hi[2] / 2.0, 0.0];
        assert_eq!(
            m.channels(&u, &lim, true),
            vec![1250, 2000, 1500, 1500, 2000]
        );
        assert_eq!(
            m.channels(&u, &lim, false),
            vec![1500, 1500, 1000, 1500, 1000]
        );
        let rev = m
            .with_calibration(vec![
                Calibration {
                    reversed: true,
                    ..Default::default()
                };
                5
            ])
            .unwrap();
        assert_eq!(rev.channels(&u, &lim, true)[1], 1000);
    }
}
