//! The transmitter's configuration file (TOML). Every key is optional; unknown keys are
//! errors. Example:
//!
//! ```toml
//! [arbiter]
//! watchdog-ms = 100          # no valid command for this long → failsafe (3 frames at 30 Hz)
//! max-capture-age-ms = 150   # a command from an older capture is refused (a stalled camera's backlog)
//! hold-s = 1.0               # failsafe: hold hover thrust this long,
//! descend-rate = 0.3         # then sink at this rate (m/s),
//! max-descend-s = 10.0       # then cut and disarm, or earlier below ground_z (m)
//! ground-z = 0.05
//! rate-limit = [80.0, 600.0, 600.0, 200.0]   # largest change per second of u1..u4
//! active-generation = 1      # the controller generation forwarded at start
//! armed = false              # arming is explicit (the control channel, or this)
//!
//! [sim-link]
//! enabled = true             # publish rotor forces to the plant process
//!
//! [[serial]]                 # as many outputs as wanted
//! port = "/dev/ttyACM0"
//! protocol = "msp-v2"        # msp-v1 | msp-v2 | crsf | sitl-rc | mavlink-rc | mavlink-attitude
//! baud = 115200              # default 115200 (MSP) or 420000 (CRSF)
//! rate-hz = 30.0             # frames per second, 5..=500, kept exactly; a command goes at once
//! map = "AETR1234"           # A E T R sticks, 1-8 AUX (AUX1 is the arm switch)
//! write-timeout-ms = 20
//! calibration = [ { min = 1000, center = 1500, max = 2000, reversed = false }, … ]
//! setpoints = "rotor"        # rotor (u1..u4 as sticks) | angle | acro (a flight
//!                            # controller's angle or rate mode: angle-limit-deg,
//!                            # center-rate-dps, max-rate-dps, rate-expo, motor-idle and
//!                            # min-check describe the firmware; acro raises AUX2)
//! arming = "switch"          # switch (AUX1 follows the armed state) | fc-status (the arm
//!                            # sequence a firmware accepts, paced by fc/status: see arming.rs)
//! # port = "udp:127.0.0.1:9014" with protocol = "sitl-rc": the Betaflight SITL's RC input,
//! # through dualcam-fc's gate
//! # protocol = "mavlink-rc" (ArduPilot: RC_CHANNELS_OVERRIDE) or "mavlink-attitude" (PX4
//! # offboard: SET_ATTITUDE_TARGET), on a serial port or udp:HOST:PORT, with
//! # system-id = 255, component-id = 190, target-system = 1 (0: the first autopilot heard),
//! # target-component = 1, hover-thrust = 0.5 (mavlink-attitude's thrust at u1 = g)
//! ```

use std::path::Path;

use dualcam_model::config::ConfigError;
use serde::Deserialize;

use crate::arbiter::ArbiterConfig;
use crate::arming::Arming;
use crate::channels::{Calibration, ChannelMap, FcSticks, Rates, Setpoints};
use crate::serial::Protocol;

/// Baud rates accepted (the standard termios rates plus the CRSF and ELRS rates).
pub const BAUD_RATES: [u32; 16] = [
    9600, 19200, 38400, 57600, 115_200, 230_400, 250_000, 400_000, 416_666, 420_000, 460_800,
    500_000, 921_600, 1_000_000, 1_500_000, 2_000_000,
];

/// The file as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ConfigFile {
    #[serde(default)]
    pub arbiter: ArbiterSection,
    #[serde(default)]
    pub sim_link: SimLinkSection,
    #[serde(default)]
    pub serial: Vec<SerialSection>,
}

/// `[arbiter]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct ArbiterSection {
    pub watchdog_ms: f64,
    pub hold_s: f64,
    pub descend_rate: f64,
    pub max_descend_s: f64,
    pub ground_z: f64,
    pub rate_limit: [f64; 4],
    /// Oldest capture a command may come from, ms (a stalled camera's backlog is refused).
    pub max_capture_age_ms: f64,
    pub active_generation: u32,
    pub armed: bool,
}

impl Default for ArbiterSection {
    fn default() -> Self {
        let a = ArbiterConfig::default();
        Self {
            watchdog_ms: a.watchdog_s * 1e3,
            hold_s: a.hold_s,
            descend_rate: a.descend_rate,
            max_descend_s: a.max_descend_s,
            ground_z: a.ground_z,
            rate_limit: a.rate_limit,
            max_capture_age_ms: a.max_capture_age_s * 1e3,
            active_generation: 1,
            armed: false,
        }
    }
}

/// `[sim-link]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct SimLinkSection {
    pub enabled: bool,
}

impl Default for SimLinkSection {
    fn default() -> Self {
        Self { enabled: true }
    }
}

/// One `[[serial]]` output.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct SerialSection {
    pub port: String,
    pub protocol: String,
    pub baud: Option<u32>,
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    #[serde(default = "default_map")]
    pub map: String,
    #[serde(default = "default_timeout")]
    pub write_timeout_ms: u64,
    pub calibration: Option<Vec<Calibration>>,
    /// What the sticks mean: "rotor" (the paper's inputs u1..u4, the default), "angle"
    /// (a flight controller's angle mode: thrust, roll and pitch, yaw rate) or "acro" (its
    /// rate mode: thrust and body rates).
    #[serde(default)]
    pub setpoints: Option<String>,
    /// Angle mode: the firmware's angle limit (Betaflight's `angle_limit`), degrees.
    pub angle_limit_deg: Option<f64>,
    /// Angle and acro modes: the firmware's rate curve ([`Rates`]): the centre sensitivity
    /// (Betaflight's `rc_rate` × 10), the rate at full stick (`srate` × 10), both °/s, and
    /// the expo (`expo` / 100).
    pub center_rate_dps: Option<f64>,
    pub max_rate_dps: Option<f64>,
    pub rate_expo: Option<f64>,
    /// Angle and acro modes: the firmware's idle motor output (0..1) and `min_check` (µs),
    /// for the thrust-to-throttle map.
    pub motor_idle: Option<f64>,
    pub min_check: Option<u16>,
    /// How the firmware is armed: "switch" (the default) or "fc-status".
    pub arming: Option<String>,
    /// MAVLink: our system and component id (ArduPilot takes RC overrides only from its
    /// `SYSID_MYGCS`, 255 by default), the autopilot's (target-system 0: whichever
    /// autopilot's heartbeat comes first), and the normalised thrust that hovers.
    pub system_id: Option<u8>,
    pub component_id: Option<u8>,
    pub target_system: Option<u8>,
    pub target_component: Option<u8>,
    pub hover_thrust: Option<f64>,
}

fn default_rate() -> f64 {
    30.0
}
fn default_map() -> String {
    "AETR1234".into()
}
fn default_timeout() -> u64 {
    20
}

/// A serial output, checked.
#[derive(Debug, Clone)]
pub struct SerialOutput {
    pub port: String,
    pub protocol: Protocol,
    pub baud: u32,
    pub rate_hz: f64,
    pub map: ChannelMap,
    pub write_timeout_ms: u64,
    pub arming: Arming,
    /// MAVLink outputs: ids and thrust scale.
    pub mav: Option<crate::mav::MavConfig>,
}

/// The configuration, checked.
#[derive(Debug, Clone)]
pub struct Config {
    pub arbiter: ArbiterConfig,
    pub active_generation: u32,
    pub armed: bool,
    pub sim_link: bool,
    pub serial: Vec<SerialOutput>,
}

impl Default for Config {
    fn default() -> Self {
        ConfigFile::default()
            .check()
            .expect("the default configuration is valid")
    }
}

/// Reads and checks `path`. The error names the file, the line and the key.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let (file, text): (ConfigFile, String) = dualcam_model::config::load(path)?;
    file.check()
        .map_err(|e| e.located(&path.display().to_string(), &text))
}

/// Parses and checks a configuration text (named "the text" in its errors).
pub fn parse(text: &str) -> Result<Config, ConfigError> {
    let file: ConfigFile = dualcam_model::config::parse(text, "the text")?;
    file.check().map_err(|e| e.located("the text", text))
}

/// A value the check refused: the key of its line and the message, which names the key as
/// written (`serial[0] (/dev/x).baud = 7: …`) and what to write instead.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct Refused {
    /// The key as a dotted path of the file, an array of tables indexed (`serial[1].baud`,
    /// `arbiter.rate-limit`).
    pub key: String,
    pub message: String,
}

impl Refused {
    fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }

    /// The refusal placed at its key's line of `text`, read from `file`.
    pub fn located(self, file: &str, text: &str) -> ConfigError {
        let mut e = ConfigError::at(file, text, &self.key, self.message);
        // the message names the key as written already
        e.key = String::new();
        e
    }
}

/// The dotted key of `name` in the `i`-th `[[serial]]` table.
fn serial_key(i: usize, name: &str) -> String {
    format!("serial[{i}].{name}")
}

fn positive(key: &str, field: &str, v: f64) -> Result<f64, Refused> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(Refused::new(
            key,
            format!("{field} = {v}: must be a positive number"),
        ))
    }
}

/// The firmware's sticks of an angle or acro output, checked; each bad value named.
fn fc_sticks(at: &str, i: usize, s: &SerialSection) -> Result<FcSticks, Refused> {
    // an absent key is Betaflight's default
    let d = FcSticks::betaflight();
    let rad = |v: Option<f64>, default: f64| v.map_or(default, f64::to_radians);
    let m = FcSticks {
        angle_limit: rad(s.angle_limit_deg, d.angle_limit),
        rates: Rates {
            center: rad(s.center_rate_dps, d.rates.center),
            max: rad(s.max_rate_dps, d.rates.max),
            expo: s.rate_expo.unwrap_or(d.rates.expo),
        },
        motor_idle: s.motor_idle.unwrap_or(d.motor_idle),
        min_check: s.min_check.unwrap_or(d.min_check),
    };
    let r = m.rates;
    let checks = [
        (
            m.angle_limit > 0.0 && m.angle_limit < 1.5,
            "angle-limit-deg",
            "angle-limit-deg: must be in (0, 86)",
        ),
        (
            r.center > 0.0 && r.center < 35.0,
            "center-rate-dps",
            "center-rate-dps: must be in (0, 2000)",
        ),
        (
            r.max >= r.center && r.max < 35.0,
            "max-rate-dps",
            "max-rate-dps: must be at least center-rate-dps and below 2000",
        ),
        (
            (0.0..=1.0).contains(&r.expo),
            "rate-expo",
            "rate-expo: must be in 0..=1",
        ),
        (
            (0.0..0.5).contains(&m.motor_idle),
            "motor-idle",
            "motor-idle: must be in 0..0.5",
        ),
        (
            (1000..1500).contains(&m.min_check),
            "min-check",
            "min-check: must be in 1000..1500 µs",
        ),
    ];
    match checks.iter().find(|(ok, ..)| !ok) {
        Some((_, key, what)) => Err(Refused::new(serial_key(i, key), format!("{at}.{what}"))),
        None => Ok(m),
    }
}

/// A MAVLink output's ids and thrust scale, checked; the MAVLink keys elsewhere are errors.
fn mav_config(
    at: &str,
    i: usize,
    protocol: Protocol,
    s: &SerialSection,
) -> Result<Option<crate::mav::MavConfig>, Refused> {
    let given = [
        ("system-id", s.system_id.is_some()),
        ("component-id", s.component_id.is_some()),
        ("target-system", s.target_system.is_some()),
        ("target-component", s.target_component.is_some()),
        ("hover-thrust", s.hover_thrust.is_some()),
    ];
    if protocol.mavlink().is_none() {
        if let Some((key, _)) = given.iter().find(|(_, g)| *g) {
            return Err(Refused::new(
                serial_key(i, key),
                format!(
                    "{at}.{key}: a MAVLink key, for protocol \"mavlink-rc\" or \"mavlink-attitude\" only"
                ),
            ));
        }
        return Ok(None);
    }
    let d = crate::mav::MavConfig::default();
    let c = crate::mav::MavConfig {
        system_id: s.system_id.unwrap_or(d.system_id),
        component_id: s.component_id.unwrap_or(d.component_id),
        target_system: s.target_system.unwrap_or(d.target_system),
        target_component: s.target_component.unwrap_or(d.target_component),
        hover_thrust: s.hover_thrust.unwrap_or(d.hover_thrust),
    };
    if c.system_id == 0 {
        return Err(Refused::new(
            serial_key(i, "system-id"),
            format!(
                "{at}.system-id = 0: MAVLink system ids are 1..=255 (ArduPilot's ground station is 255)"
            ),
        ));
    }
    if !(c.hover_thrust > 0.0 && c.hover_thrust < 1.0) {
        return Err(Refused::new(
            serial_key(i, "hover-thrust"),
            format!(
                "{at}.hover-thrust = {}: the normalised thrust that hovers, between 0 and 1 \
                 (PX4's MPC_THR_HOVER)",
                c.hover_thrust
            ),
        ));
    }
    Ok(Some(c))
}

impl ConfigFile {
    /// Checks every value; the error names the key.
    pub fn check(self) -> Result<Config, Refused> {
        let a = &self.arbiter;
        let p = |key: &'static str, v: f64| positive(key, key, v);
        let watchdog_ms = p("arbiter.watchdog-ms", a.watchdog_ms)?;
        if watchdog_ms > 10_000.0 {
            return Err(Refused::new(
                "arbiter.watchdog-ms",
                format!(
                    "arbiter.watchdog-ms = {watchdog_ms}: at most 10000 ms (a longer watchdog does not protect the vehicle)"
                ),
            ));
        }
        let mut rate_limit = [0.0; 4];
        for (i, v) in a.rate_limit.iter().enumerate() {
            rate_limit[i] = positive(
                "arbiter.rate-limit",
                &format!("arbiter.rate-limit[{i}]"),
                *v,
            )?;
        }
        if !(a.ground_z.is_finite()) {
            return Err(Refused::new(
                "arbiter.ground-z",
                format!("arbiter.ground-z = {}: must be a number", a.ground_z),
            ));
        }
        let arbiter = ArbiterConfig {
            watchdog_s: watchdog_ms / 1e3,
            hold_s: p("arbiter.hold-s", a.hold_s)?,
            descend_rate: p("arbiter.descend-rate", a.descend_rate)?,
            max_descend_s: p("arbiter.max-descend-s", a.max_descend_s)?,
            ground_z: a.ground_z,
            rate_limit,
            max_capture_age_s: p("arbiter.max-capture-age-ms", a.max_capture_age_ms)? / 1e3,
        };
        let mut serial = Vec::new();
        for (i, s) in self.serial.into_iter().enumerate() {
            let at = format!("serial[{i}] ({})", s.port);
            let protocol: Protocol = s.protocol.parse().map_err(|e| {
                Refused::new(serial_key(i, "protocol"), format!("{at}.protocol: {e}"))
            })?;
            let baud = s.baud.unwrap_or(match protocol {
                Protocol::Crsf => 420_000,
                _ => 115_200,
            });
            if !BAUD_RATES.contains(&baud) {
                return Err(Refused::new(
                    serial_key(i, "baud"),
                    format!(
                        "{at}.baud = {baud}: not a rate serial ports accept; use one of {BAUD_RATES:?}"
                    ),
                ));
            }
            if !(s.rate_hz.is_finite() && (5.0..=500.0).contains(&s.rate_hz)) {
                return Err(Refused::new(
                    serial_key(i, "rate-hz"),
                    format!(
                        "{at}.rate-hz = {}: must be between 5 and 500 frames per second",
                        s.rate_hz
                    ),
                ));
            }
            if s.write_timeout_ms == 0 || s.write_timeout_ms > 1000 {
                return Err(Refused::new(
                    serial_key(i, "write-timeout-ms"),
                    format!(
                        "{at}.write-timeout-ms = {}: must be 1..=1000",
                        s.write_timeout_ms
                    ),
                ));
            }
            let mut map = ChannelMap::parse(&s.map)
                .map_err(|e| Refused::new(serial_key(i, "map"), format!("{at}.map: {e}")))?;
            map.setpoints = match s.setpoints.as_deref() {
                None | Some("rotor") => {
                    let stick_keys = [
                        ("angle-limit-deg", s.angle_limit_deg.is_some()),
                        ("center-rate-dps", s.center_rate_dps.is_some()),
                        ("max-rate-dps", s.max_rate_dps.is_some()),
                        ("rate-expo", s.rate_expo.is_some()),
                        ("motor-idle", s.motor_idle.is_some()),
                        ("min-check", s.min_check.is_some()),
                    ];
                    if let Some((key, _)) = stick_keys.iter().find(|(_, set)| *set) {
                        return Err(Refused::new(
                            serial_key(i, key),
                            format!(
                                "{at}.{key}: describes a flight controller's sticks, for setpoints \
                                 = \"angle\" or \"acro\" only (this output sends the rotor inputs)"
                            ),
                        ));
                    }
                    Setpoints::Rotor
                }
                Some(mode @ ("angle" | "acro")) => {
                    let m = fc_sticks(&at, i, &s)?;
                    if mode == "angle" {
                        Setpoints::Angle(m)
                    } else {
                        Setpoints::Acro(m)
                    }
                }
                Some(other) => {
                    return Err(Refused::new(
                        serial_key(i, "setpoints"),
                        format!(
                            "{at}.setpoints = {other:?}: use \"rotor\" (the paper's inputs) or \
                             \"angle\" or \"acro\" (a flight controller's angle or rate mode)"
                        ),
                    ));
                }
            };
            let mav = mav_config(&at, i, protocol, &s)?;
            if let Some(cal) = s.calibration {
                map = map.with_calibration(cal).map_err(|e| {
                    Refused::new(
                        serial_key(i, "calibration"),
                        format!("{at}.calibration: {e}"),
                    )
                })?;
            }
            if protocol != Protocol::Crsf && map.roles.len() > 16 {
                return Err(Refused::new(
                    serial_key(i, "map"),
                    format!("{at}.map: MSP carries at most 16 channels"),
                ));
            }
            let arming = match s.arming.as_deref() {
                None | Some("switch") => Arming::Switch,
                Some("fc-status") => Arming::FcStatus,
                Some(other) => {
                    return Err(Refused::new(
                        serial_key(i, "arming"),
                        format!(
                            "{at}.arming = {other:?}: use \"switch\" (AUX1 follows the armed state) \
                             or \"fc-status\" (the arm sequence, paced by dualcam-fc's fc/status)"
                        ),
                    ));
                }
            };
            serial.push(SerialOutput {
                mav,
                arming,
                port: s.port,
                protocol,
                baud,
                rate_hz: s.rate_hz,
                map,
                write_timeout_ms: s.write_timeout_ms,
            });
        }
        if a.active_generation == 0 {
            return Err(Refused::new(
                "arbiter.active-generation",
                "arbiter.active-generation = 0: generations start at 1 (controllers send 1 and up)",
            ));
        }
        // the second listing is the one refused
        for (j, out) in serial.iter().enumerate() {
            if let Some(k) = serial[..j].iter().position(|o| o.port == out.port) {
                return Err(Refused::new(
                    serial_key(j, "port"),
                    format!(
                        "serial port {} is listed twice (serial[{k}] and serial[{j}])",
                        out.port
                    ),
                ));
            }
        }
        Ok(Config {
            arbiter,
            active_generation: a.active_generation,
            armed: a.armed,
            sim_link: self.sim_link.enabled,
            serial,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_the_default() {
        let c = parse("").unwrap();
        assert!(c.sim_link && !c.armed && c.serial.is_empty());
        assert_eq!(c.active_generation, 1);
        assert!((c.arbiter.watchdog_s - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_full_file_parses() {
        let c = parse(
            r#"
            [arbiter]
            watchdog-ms = 150
            armed = true
            [sim-link]
            enabled = false
            [[serial]]
            port = "/dev/ttyACM0"
            protocol = "msp-v2"
            map = "AETR12"
            calibration = [{ min = 1100 }, {}, {}, {}, {}, { reversed = true }]
            [[serial]]
            port = "/dev/ttyUSB0"
            protocol = "crsf"
            rate-hz = 150
            "#,
        )
        .unwrap();
        assert!(c.armed && !c.sim_link);
        assert_eq!(c.serial.len(), 2);
        assert_eq!(c.serial[0].baud, 115_200);
        assert_eq!(c.serial[0].map.calibration[0].min, 1100);
        assert!(c.serial[0].map.calibration[5].reversed);
        assert_eq!(c.serial[1].baud, 420_000);
        assert_eq!(c.serial[1].protocol, Protocol::Crsf);
    }

    #[test]
    fn bad_values_name_the_key() {
        let cases = [
            ("[arbiter]\nwatchdog-ms = -1", "arbiter.watchdog-ms"),
            (
                "[arbiter]\nrate-limit = [1, 1, nan, 1]",
                "arbiter.rate-limit[2]",
            ),
            ("[arbiter]\nwatchdgo-ms = 5", "unknown field `watchdgo-ms`"),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"rs485\"",
                "serial[0] (/dev/x).protocol: unknown protocol",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"msp-v1\"\nbaud = 12345",
                "serial[0] (/dev/x).baud = 12345",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\nhover-thrust = 0.5",
                "serial[0] (/dev/x).hover-thrust: a MAVLink key",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"mavlink-attitude\"\nhover-thrust = 1.5",
                "serial[0] (/dev/x).hover-thrust = 1.5",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"mavlink-rc\"\nsystem-id = 0",
                "serial[0] (/dev/x).system-id = 0",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"mavlink-rc\"\nsystem-id = 300",
                "the text:4: invalid value: integer `300`, expected u8",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"msp-v1\"\nmap = \"AETRA\"",
                "appears twice",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"msp-v1\"\nrate-hz = 2",
                "between 5 and 500",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\n[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"",
                "listed twice",
            ),
            ("[arbiter]\nhold-s = \"long\"", "text:2: "),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\narming = \"auto\"",
                "serial[0] (/dev/x).arming = \"auto\": use \"switch\"",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\nmax-rate-dps = 500",
                "serial[0] (/dev/x).max-rate-dps: describes a flight controller's sticks",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\nsetpoints = \"acro\"\ncenter-rate-dps = 200\nmax-rate-dps = 100",
                "serial[0] (/dev/x).max-rate-dps: must be at least center-rate-dps",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\nsetpoints = \"angle\"\nrate-expo = 1.5",
                "serial[0] (/dev/x).rate-expo: must be in 0..=1",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\nsetpoints = \"rate\"",
                "serial[0] (/dev/x).setpoints = \"rate\": use \"rotor\"",
            ),
            (
                "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\nyaw-rate-dps = 70",
                "unknown field `yaw-rate-dps`",
            ),
        ];
        for (text, want) in cases {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn a_refusal_carries_the_key_of_its_line() {
        let serial = "[[serial]]\nport = \"/dev/x\"\nprotocol = \"crsf\"\n";
        // a second output, its own keys after the first's
        let second = "[[serial]]\nport = \"/dev/y\"\nprotocol = \"crsf\"\nrate-hz = 100\n";
        let cases = [
            (
                "[arbiter]\nhold-s = 1.0\nwatchdog-ms = -1".to_string(),
                "arbiter.watchdog-ms",
                3,
            ),
            (
                "[arbiter]\n\nactive-generation = 0".into(),
                "arbiter.active-generation",
                3,
            ),
            (
                format!("{serial}setpoints = \"angle\"\nrate-expo = 1.5"),
                "serial[0].rate-expo",
                5,
            ),
            (format!("{serial}arming = \"auto\""), "serial[0].arming", 4),
            (format!("{serial}rate-hz = 900"), "serial[0].rate-hz", 4),
            (
                format!("{serial}write-timeout-ms = 0"),
                "serial[0].write-timeout-ms",
                4,
            ),
            (
                format!("{serial}hover-thrust = 0.5"),
                "serial[0].hover-thrust",
                4,
            ),
            // the second table's value, at its own line, not the first table's
            (
                format!("{second}{serial}rate-hz = 900"),
                "serial[1].rate-hz",
                8,
            ),
            (
                format!("{second}[[serial]]\nport = \"/dev/y\"\nprotocol = \"crsf\""),
                "serial[1].port",
                6,
            ),
        ];
        for (text, key, line) in cases {
            let file: ConfigFile = dualcam_model::config::parse(&text, "t").unwrap();
            let r = file.check().unwrap_err();
            assert_eq!(r.key, key, "{text:?}: {r}");
            assert_eq!(parse(&text).unwrap_err().line, line, "{text:?}: {r}");
        }
    }

    #[test]
    fn the_shipped_configs_are_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/transmitter");
        let sim = load(&dir.join("sim.toml")).unwrap();
        assert!(sim.sim_link && sim.armed && sim.serial.is_empty());
        let hw = load(&dir.join("hardware.toml")).unwrap();
        assert!(!hw.sim_link && !hw.armed);
        assert_eq!(hw.serial.len(), 2);
        assert!(hw.serial.iter().all(|s| s.arming == Arming::Switch));
        let bf = load(&dir.join("betaflight.toml")).unwrap();
        assert!(!bf.sim_link && bf.armed);
        assert_eq!(bf.serial[0].protocol, Protocol::SitlRc);
        assert_eq!(bf.serial[0].arming, Arming::FcStatus);
        let stock = crate::channels::FcSticks {
            angle_limit: 60f64.to_radians(),
            rates: Rates::betaflight(),
            motor_idle: 0.055,
            min_check: 1050,
        };
        assert_eq!(bf.serial[0].map.setpoints, Setpoints::Angle(stock));
        let acro = load(&dir.join("betaflight-acro.toml")).unwrap();
        assert_eq!(acro.serial[0].map.setpoints, Setpoints::Acro(stock));
        assert_eq!(acro.serial[0].port, bf.serial[0].port);
        let msp = load(&dir.join("betaflight-msp.toml")).unwrap();
        assert_eq!(msp.serial[0].map.setpoints, Setpoints::Angle(stock));
        // ArduPilot's pilot rates are linear: the curve's centre equals its end
        let ap = load(&dir.join("ardupilot.toml")).unwrap();
        let Setpoints::Angle(m) = ap.serial[0].map.setpoints else {
            panic!("{:?}", ap.serial[0].map.setpoints)
        };
        assert_eq!(m.rates.center, m.rates.max);
        load(&dir.join("px4.toml")).unwrap();
    }

    #[test]
    fn a_missing_file_is_named() {
        let e = load(Path::new("/no/such/tx.toml")).unwrap_err();
        assert!(e.to_string().contains("/no/such/tx.toml"), "{e}");
    }

    #[test]
    fn a_checked_value_is_placed_at_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tx.toml");
        std::fs::write(
            &path,
            "[arbiter]\nhold-s = 1.0\n\n[[serial]]\nport = \"/dev/x\"\nprotocol = \"msp-v1\"\nbaud = 12345\n",
        )
        .unwrap();
        let e = load(&path).unwrap_err();
        assert_eq!(e.line, 7, "{e}");
        assert!(
            e.to_string()
                .contains("tx.toml:7: serial[0] (/dev/x).baud = 12345"),
            "{e}"
        );
        std::fs::write(&path, "[arbiter]\nwatchdog_ms = 100\n").unwrap();
        let e = load(&path).unwrap_err();
        assert!(
            e.to_string()
                .contains(":2: arbiter.watchdog_ms: keys are kebab-case now: write `watchdog-ms`"),
            "{e}"
        );
    }
}
