//! The firmware's configuration, made by our code over its CLI, never by hand, and read
//! back before it is trusted.
//!
//! What each line is for:
//! - `aux 0 0 0 1700 2100 0 0`: ARM (box 0) while AUX1 is high: the transmitter's arm
//!   channel;
//! - `aux 1 1 1 900 1300 0 0`: ANGLE (box 1) while AUX2 is low: the firmware levels itself
//!   and the sticks are angles (the camera loop's attitude set-points). AUX2 high is acro,
//!   Betaflight's mode when no flight mode is on: the sticks are body rates (the
//!   transmitter's `setpoints = "acro"`, which drops AUX2 to level the vehicle when it has
//!   no set-point);
//! - `set rates_type = ACTUAL` with `rc_rate` 7, `srate` 67 and `expo` 0 on each axis, and
//!   `set angle_limit = 60`: Betaflight 4.6's defaults, set and read back because the
//!   transmitter's stick maps assume them (`center-rate-dps`, `max-rate-dps`, `rate-expo`,
//!   `angle-limit-deg` in `deploy/transmitter/betaflight*.toml`; a test holds the two
//!   together). In angle mode the firmware's angle target is the stick's rate over the rate
//!   at full stick, times `angle_limit`;
//! - `set yaw_motors_reversed = ON`: props out, the spin of our rotors ([`crate::motor`]);
//! - `set failsafe_delay = 5`: the receiver failsafe's guard time, 0.5 s (Betaflight's
//!   default 1.5 s lets a vehicle fly on for longer than our own watchdog);
//! - `set failsafe_procedure = DROP`: stage 2 disarms (the sim set's vehicle lands on the
//!   stand; a real vehicle wants AUTO-LAND and a tuned `failsafe_throttle`);
//! - `aux 2 27 2 1700 2100 0 0` and `set failsafe_switch_mode = STAGE2`: FAILSAFE (box 27)
//!   while AUX3 is high, acting at once. The SITL's RC input never reports a lost link, so
//!   the bridge's gate, as a receiver set to failsafe positions would, raises AUX3 when the
//!   transmitter falls silent ([`crate::rc`]). On a real board whose receiver holds its last
//!   values, set the receiver's failsafe to the same switch;
//! - `p_yaw`, `i_yaw`, `d_yaw`, `f_yaw`: yaw gains for the vehicle ([`yaw_gains`]): the
//!   paper's vehicle has a dozen times the yaw authority Betaflight's defaults are tuned for;
//! - `serial UART2 1 115200 57600 0 115200`: MSP on UART2 (the SITL serves it on TCP 5762),
//!   the transmitter's MSP link (`tcp:127.0.0.1:5762`, MSP_SET_RAW_RC). The firmware's
//!   receiver stays MSP, the SITL's default, as long as no packet comes to its UDP RC input:
//!   a set flies one link or the other, never both. A receiver of MSP frames fails safe by
//!   itself when they stop (`failsafe_delay` after the last frame). UART1 stays this bridge's;
//! - `set serial_update_rate_hz = 1000`: the firmware's serial task serves one MSP command per
//!   port per run, at 100 Hz by default, and in the SITL it ran slower than the transmitter's
//!   50 Hz: its frames queued, and the firmware read them 0.2–1.3 s late (median 0.6 s,
//!   measured from `fc/status` against `transmitted`), too late to hover, and it went on
//!   flying the queue for a second after the transmitter died.

/// Betaflight 4.6's default yaw gains P, I, F (`PID_YAW_DEFAULT` in its `flight/pid.h`; D is
/// 0), the same as its roll gains' P, I, F.
pub const DEFAULT_YAW_GAINS: [f64; 3] = [45.0, 80.0, 120.0];

/// The firmware's yaw gains for vehicle `p`: the defaults scaled so that its yaw rate loop
/// has the loop gain its roll rate loop has. A motor output step δ gives a yaw acceleration
/// 4·C·dF/ds·δ / Iz and a roll acceleration 4·l·dF/ds·δ / Ix (eq. 13, the same four motors,
/// the same dF/ds), so the gains scale by (l/Ix) / (C/Iz). For the paper's vehicle (C = 1.3
/// m, Iz = 0.0071 kg m², l = 0.21 m, Ix = 0.0142 kg m²) yaw has 12.4 times roll's authority:
/// with the default yaw gains the firmware's yaw loop oscillates and diverges at the first
/// yaw command (seen: ±1200 °/s within 0.5 s, the motors saturated, airmode climbing), where
/// a typical propeller's C of about 0.015 m leaves yaw far weaker than roll. Each gain is at
/// least 1 (the firmware's are integers).
pub fn yaw_gains(p: &dualcam_model::QuadParams) -> [u32; 3] {
    let scale = (p.arm / p.ix) / (p.c / p.iz);
    let scale = if scale.is_finite() && scale > 0.0 {
        scale.min(1.0)
    } else {
        1.0
    };
    DEFAULT_YAW_GAINS.map(|g| ((g * scale).round() as u32).max(1))
}

/// Every CLI line of the set-up for vehicle `p`: [`LINES`], then its yaw gains.
pub fn lines(p: &dualcam_model::QuadParams) -> Vec<String> {
    let [kp, ki, kf] = yaw_gains(p);
    LINES
        .iter()
        .map(|l| l.to_string())
        .chain([
            format!("set p_yaw = {kp}"),
            format!("set i_yaw = {ki}"),
            "set d_yaw = 0".to_string(),
            format!("set f_yaw = {kf}"),
        ])
        .collect()
}

/// `failsafe_delay`, tenths of a second (the gate's loss time follows it).
pub const FAILSAFE_DELAY_DS: u32 = 5;

/// The CLI lines applied at every start.
pub const LINES: &[&str] = &[
    "aux 0 0 0 1700 2100 0 0",
    "aux 1 1 1 900 1300 0 0",
    "set rates_type = ACTUAL",
    "set roll_rc_rate = 7",
    "set pitch_rc_rate = 7",
    "set yaw_rc_rate = 7",
    "set roll_srate = 67",
    "set pitch_srate = 67",
    "set yaw_srate = 67",
    "set roll_expo = 0",
    "set pitch_expo = 0",
    "set yaw_expo = 0",
    "set angle_limit = 60",
    "set yaw_motors_reversed = ON",
    "set failsafe_delay = 5",
    "set failsafe_procedure = DROP",
    "aux 2 27 2 1700 2100 0 0",
    "set failsafe_switch_mode = STAGE2",
    "serial UART2 1 115200 57600 0 115200",
    "set serial_update_rate_hz = 1000",
];

/// A line the firmware did not take.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "the firmware did not take the set-up line {line:?} (read back: {got:?}); check the \
     SITL's version (Betaflight 4.6 is built by deploy/betaflight.sh)"
)]
pub struct NotApplied {
    /// The line sent.
    pub line: String,
    /// What the read-back showed for it.
    pub got: String,
}

/// The CLI command whose output shows whether `line` holds.
pub fn readback_command(line: &str) -> String {
    let mut words = line.split_whitespace();
    match (words.next(), words.next()) {
        (Some("set"), Some(name)) => format!("get {name}"),
        (Some(cmd), _) => cmd.to_string(),
        _ => String::new(),
    }
}

/// Checks the read-back `output` of [`readback_command`] for `line`.
pub fn verify(line: &str, output: &str) -> Result<(), NotApplied> {
    let norm = |s: &str| s.split_whitespace().collect::<Vec<_>>().join(" ");
    let want = norm(line);
    let ok = if let Some(rest) = want.strip_prefix("set ") {
        // `get name` prints `name = value`
        output.lines().any(|l| norm(l) == rest)
    } else {
        output.lines().any(|l| norm(l) == want)
    };
    if ok {
        Ok(())
    } else {
        let key: String = want.split(' ').take(2).collect::<Vec<_>>().join(" ");
        let key = key.strip_prefix("set ").unwrap_or(&key).to_string();
        let got = output
            .lines()
            .map(norm)
            .find(|l| l.starts_with(&key))
            .unwrap_or_else(|| "nothing".into());
        Err(NotApplied {
            line: line.into(),
            got,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_failsafe_delay_line_is_the_one_the_gate_follows() {
        let line = format!("set failsafe_delay = {FAILSAFE_DELAY_DS}");
        assert!(LINES.contains(&line.as_str()), "{LINES:?}");
    }

    /// The value a `set NAME = VALUE` line of [`LINES`] gives.
    fn set_value(name: &str) -> f64 {
        let prefix = format!("set {name} = ");
        let line = LINES
            .iter()
            .find_map(|l| l.strip_prefix(&prefix))
            .unwrap_or_else(|| panic!("no {prefix:?} in {LINES:?}"));
        line.parse().unwrap()
    }

    #[test]
    fn the_rates_set_are_those_the_shipped_transmitter_configs_assume() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/transmitter");
        let center = set_value("roll_rc_rate") * 10.0;
        let max = set_value("roll_srate") * 10.0;
        for axis in ["pitch", "yaw"] {
            assert_eq!(set_value(&format!("{axis}_rc_rate")) * 10.0, center);
            assert_eq!(set_value(&format!("{axis}_srate")) * 10.0, max);
        }
        let expo = set_value("roll_expo") / 100.0;
        let limit = set_value("angle_limit");
        for file in [
            "betaflight.toml",
            "betaflight-msp.toml",
            "betaflight-acro.toml",
        ] {
            let text = std::fs::read_to_string(dir.join(file)).unwrap();
            let serial = &text.parse::<toml::Table>().unwrap()["serial"][0];
            let key = |k: &str, default: f64| {
                serial.get(k).map_or(default, |v| {
                    v.as_float().unwrap_or_else(|| panic!("{file}: {k}"))
                })
            };
            // the transmitter's defaults are Betaflight's
            assert_eq!(key("center-rate-dps", 70.0), center, "{file}");
            assert_eq!(key("max-rate-dps", 670.0), max, "{file}");
            assert_eq!(key("rate-expo", 0.0), expo, "{file}");
            assert_eq!(key("angle-limit-deg", 60.0), limit, "{file}");
        }
        assert!(LINES.contains(&"set rates_type = ACTUAL"));
    }

    #[test]
    fn the_yaw_gains_give_yaw_the_loop_gain_of_roll() {
        let p = dualcam_model::QuadParams::PAPER;
        // (0.21 / 0.0142) / (1.3 / 0.0071) = 0.0808: 45, 80, 120 → 4, 6, 10
        assert_eq!(yaw_gains(&p), [4, 6, 10]);
        // a vehicle whose yaw is weaker than its roll keeps the defaults
        let weak = dualcam_model::QuadParams { c: 0.015, ..p };
        assert_eq!(yaw_gains(&weak), [45, 80, 120]);
        // nonsense never reaches the firmware as zero or NaN
        let bad = dualcam_model::QuadParams { c: f64::NAN, ..p };
        assert_eq!(yaw_gains(&bad), [45, 80, 120]);
        let all = lines(&p);
        assert_eq!(all.len(), LINES.len() + 4);
        assert!(all.contains(&"set p_yaw = 4".to_string()), "{all:?}");
        assert_eq!(readback_command("set f_yaw = 10"), "get f_yaw");
    }

    #[test]
    fn read_backs_are_checked_line_by_line() {
        assert_eq!(
            readback_command("set failsafe_delay = 5"),
            "get failsafe_delay"
        );
        assert_eq!(readback_command("aux 0 0 0 1700 2100 0 0"), "aux");
        // the serial dump prints the port by name, as the line does
        let serial =
            "serial UART1 1 115200 57600 0 115200\r\nserial UART2 0 115200 57600 0 115200\r\n";
        let e = verify("serial UART2 1 115200 57600 0 115200", serial).unwrap_err();
        assert_eq!(e.got, "serial UART2 0 115200 57600 0 115200");
        let get = "failsafe_delay = 5\r\nAllowed range: 1 - 200\r\n";
        assert!(verify("set failsafe_delay = 5", get).is_ok());
        let e = verify("set failsafe_delay = 5", "failsafe_delay = 15\r\n").unwrap_err();
        assert_eq!(e.got, "failsafe_delay = 15");
        let aux = "aux 0 0 0 900 900 0 0\r\naux 1 1 1 900 2100 0 0\r\n";
        assert!(verify("aux 1 1 1 900 2100 0 0", aux).is_ok());
        let e = verify("aux 0 0 0 1700 2100 0 0", aux).unwrap_err();
        assert_eq!(e.got, "aux 0 0 0 900 900 0 0");
    }
}
