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
    /// sticks the angles (through the firmware's rates and angle limit), the yaw stick a
    /// rate.
    Angle(FcSticks),
    /// A flight controller in acro (rate) mode: throttle for the thrust, the three sticks
    /// the body rates through the firmware's rates, with AUX2 high (acro in dualcam-fc's
    /// set-up; AUX2 low is angle mode). Without a set-point (the failsafe, a law without an
    /// outer loop) AUX2 goes low with the sticks centred: the firmware levels itself.
    Acro(FcSticks),
}

/// A firmware's stick-to-rate curve, Betaflight's ACTUAL rates (its default type): over the
/// stick x in [−1, 1],
/// rate(x) = c·x + (m − c)·|x|·(e·x⁵ + (1 − e)·x),
/// with the centre sensitivity c (`rc_rate` × 10 °/s), the rate at full stick m (`srate` ×
/// 10 °/s) and the expo e (`expo` / 100) (`applyActualRates` in its `fc/rc.c`). With m = c
/// and e = 0 the curve is linear, as ArduPilot's pilot rates are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    /// Centre sensitivity, rad/s per unit of stick.
    pub center: f64,
    /// The rate at full stick, rad/s (not below `center`).
    pub max: f64,
    /// Expo, 0..1.
    pub expo: f64,
}

impl Rates {
    /// Betaflight 4.6's defaults: 70 °/s centre, 670 °/s full stick, no expo.
    pub fn betaflight() -> Self {
        Self {
            center: 70f64.to_radians(),
            max: 670f64.to_radians(),
            expo: 0.0,
        }
    }

    /// The rate the firmware makes of stick `x` (clamped to [−1, 1]), rad/s.
    pub fn rate(&self, x: f64) -> f64 {
        let x = x.clamp(-1.0, 1.0);
        let e = self.expo;
        let curve = x.abs() * (e * x.powi(5) + (1.0 - e) * x);
        self.center * x + (self.max - self.center).max(0.0) * curve
    }

    /// The stick that asks for the rate `w` (rad/s): the curve inverted (it is odd and
    /// increasing), full stick beyond its end, centred for NaN.
    pub fn stick(&self, w: f64) -> f64 {
        if !w.is_finite() {
            return 0.0;
        }
        let want = w.abs();
        if want >= self.rate(1.0) {
            return w.signum();
        }
        let (mut lo, mut hi) = (0.0, 1.0);
        // 40 halvings: 1e-12 of the stick, far below the 1 µs (0.002) a channel resolves
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if self.rate(mid) < want {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi) * w.signum()
    }
}

/// How a flight controller reads the sticks in angle and acro modes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FcSticks {
    /// The angle at full stick, rad.
    pub angle_limit: f64,
    /// The stick-to-rate curve, the same on the three axes.
    pub rates: Rates,
    /// The motor output at zero throttle (armed), 0..1.
    pub motor_idle: f64,
    /// The throttle stick's zero, µs.
    pub min_check: u16,
}

impl FcSticks {
    /// Betaflight 4.6's defaults, what `dualcam-fc` sets on the SITL: angle limit 60°, its
    /// ACTUAL rates ([`Rates::betaflight`]), idle 5.5 %, `min_check` 1050 µs.
    pub fn betaflight() -> Self {
        Self {
            angle_limit: 60f64.to_radians(),
            rates: Rates::betaflight(),
            motor_idle: 0.055,
            min_check: 1050,
        }
    }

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

    /// The stick for the angle `a` (rad) in angle mode. Betaflight's angle target is the
    /// stick's rate over the rate at full stick, times the angle limit (`pidLevel` in its
    /// `flight/pid.c`), so the stick is the rate curve's inverse at that fraction of its end.
    pub fn angle_stick(&self, a: f64) -> f64 {
        self.rates
            .stick(a / self.angle_limit * self.rates.rate(1.0))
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
        // (throttle, roll, pitch, yaw) stick positions and whether AUX2 selects acro
        let sticks = match (self.setpoints, att) {
            (Setpoints::Angle(m), Some((a, p))) => {
                let (roll, pitch, yaw_rate) = angles(a);
                Some((
                    m.throttle(p, u[0]),
                    m.angle_stick(roll),
                    // the stick forward is nose down: our pitch about y (left) is positive
                    // nose down
                    m.angle_stick(pitch),
                    // the stick right is a yaw to the right: our yaw rate is positive left
                    -m.rates.stick(yaw_rate),
                    false,
                ))
            }
            (Setpoints::Acro(m), Some((a, p))) if a.valid == 1 => {
                let [rate_p, rate_q, rate_r] = a.body_rates;
                Some((
                    m.throttle(p, u[0]),
                    m.rates.stick(rate_p),
                    m.rates.stick(rate_q),
                    -m.rates.stick(rate_r),
                    true,
                ))
            }
            // no set-point: angle mode, level, no yaw rate
            (Setpoints::Acro(m), Some((_, p))) => Some((m.throttle(p, u[0]), 0.0, 0.0, 0.0, false)),
            (Setpoints::Angle(_) | Setpoints::Acro(_), None) => Some((0.0, 0.0, 0.0, 0.0, false)),
            (Setpoints::Rotor, _) => None,
        };
        let fc = sticks.map(|(t, r, p, y, _)| (t, r, p, y));
        let acro = armed && sticks.is_some_and(|s| s.4);
        self.roles
            .iter()
            .zip(&self.calibration)
            .map(|(role, cal)| {
                // position in [-1, 1] (sticks) or [0, 1] (throttle, switches)
                let (pos, unipolar) = match (role, fc) {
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
                        Role::Aux(2) if acro => (1.0, true),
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

    /// What Betaflight 4.6 makes of a channel (µs) with its default rates, in °/s: the
    /// expression of `applyActualRates` (rc_rate 7, srate 67, expo 0), written out here apart
    /// from [`Rates`].
    fn firmware_rate(us: u16) -> f64 {
        let x = (f64::from(us) - 1500.0) / 500.0;
        x * 70.0 + (670.0 - 70.0) * x.abs() * x
    }

    #[test]
    fn the_rate_curve_inverts_with_expo_and_linear() {
        for r in [
            Rates::betaflight(),
            Rates {
                expo: 0.4,
                ..Rates::betaflight()
            },
            Rates {
                center: 3.5,
                max: 3.5,
                expo: 0.0,
            },
        ] {
            for i in -20..=20 {
                let x = f64::from(i) / 20.0;
                let back = r.stick(r.rate(x));
                assert!((back - x).abs() < 1e-9, "{r:?}: {x} came back {back}");
            }
            assert_eq!(r.stick(r.rate(1.0) * 3.0), 1.0);
            assert_eq!(r.stick(-r.rate(1.0) * 3.0), -1.0);
            assert_eq!(r.stick(f64::NAN), 0.0);
        }
        // linear: rate = c x
        let lin = Rates {
            center: 2.0,
            max: 2.0,
            expo: 0.0,
        };
        assert!((lin.stick(0.5) - 0.25).abs() < 1e-9);
    }

    #[test]
    fn angle_mode_sticks_are_angles_and_the_throttle_follows_the_motor_model() {
        let p = QuadParams::PAPER;
        let mut map = ChannelMap::parse("AETR1234").unwrap();
        map.setpoints = Setpoints::Angle(FcSticks::betaflight());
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
        // roll 6° is 6/60 of the rate at full stick, 67 °/s: 600 x² + 70 x = 67, x = 0.281;
        // pitch −12° (nose up): −134 °/s, x = −0.418; yaw 7 °/s left: the stick left,
        // 600 x² + 70 x = 7, x = −0.064. AUX2 low: angle mode
        assert_eq!(ch[..6], [1640, 1291, ch[2], 1468, 2000, 1000]);
        // the firmware's own angle targets (its angle target is limit · rate / rate(1)),
        // within the half microsecond of rounding (0.04°, 0.05° and 0.15 °/s there)
        let angle = |us| 60.0 * firmware_rate(us) / 670.0;
        assert!((angle(ch[0]) - 6.0).abs() < 0.04, "{}", angle(ch[0]));
        assert!((angle(ch[1]) + 12.0).abs() < 0.06, "{}", angle(ch[1]));
        assert!(
            (firmware_rate(ch[3]) + 7.0).abs() < 0.15,
            "{}",
            firmware_rate(ch[3])
        );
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
    fn acro_sticks_are_body_rates_with_aux2_high_and_a_failsafe_levels_in_angle_mode() {
        let p = QuadParams::PAPER;
        let mut map = ChannelMap::parse("AETR1234").unwrap();
        map.setpoints = Setpoints::Acro(FcSticks::betaflight());
        let limits = InputLimits::eq32(&p);
        let att = AttitudeSetpoint {
            valid: 1,
            thrust: p.g,
            roll: 0.0,
            pitch: 0.0,
            yaw_rate: 0.3,
            // 30 °/s roll right, 100 °/s nose up, 7 °/s yaw left
            body_rates: [30f64.to_radians(), -100f64.to_radians(), 7f64.to_radians()],
        };
        let u = [p.g, 0.0, 0.0, 0.0];
        let ch = map.channels_for(&u, Some((&att, &p)), &limits, true);
        for (i, want) in [(0, 30.0), (1, -100.0), (3, -7.0)] {
            let got = firmware_rate(ch[i]);
            assert!(
                (got - want).abs() < 0.7,
                "channel {i}: {got} °/s for {want}: {ch:?}"
            );
        }
        // AUX1 armed, AUX2 high (acro); the throttle as in angle mode
        let mut angle = map.clone();
        angle.setpoints = Setpoints::Angle(FcSticks::betaflight());
        let a = angle.channels_for(&u, Some((&att, &p)), &limits, true);
        assert_eq!((ch[2], ch[4], ch[5]), (a[2], 2000, 2000));
        // without a set-point (the failsafe's): angle mode, level, the thrust kept
        let level = map.channels_for(&u, Some((&AttitudeSetpoint::default(), &p)), &limits, true);
        assert_eq!(level[..6], [1500, 1500, a[2], 1500, 2000, 1000]);
        // disarmed or arming: AUX2 low with the throttle
        let off = map.channels_for(&u, Some((&att, &p)), &limits, false);
        assert_eq!((off[2], off[4], off[5]), (1000, 1000, 1000));
        let arming = map.channels_for(&u, Some((&att, &p)), &limits, Arm::Arming);
        assert_eq!(arming[..6], [1500, 1500, 1000, 1500, 2000, 1000]);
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
