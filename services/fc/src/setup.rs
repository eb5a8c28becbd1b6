//! The firmware's configuration, made by our code over its CLI, never by hand, and read
//! back before it is trusted.
//!
//! What each line is for:
//! - `aux 0 0 0 1700 2100 0 0`: ARM (box 0) while AUX1 is high: the transmitter's arm
//!   channel;
//! - `aux 1 1 1 900 2100 0 0`: ANGLE (box 1) over AUX2's whole range: the firmware levels
//!   itself and the sticks are angles (the camera loop sends attitude set-points);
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
//! - `serial UART2 1 115200 57600 0 115200`: MSP on UART2 (the SITL serves it on TCP 5762),
//!   the transmitter's MSP link (`tcp:127.0.0.1:5762`, MSP_SET_RAW_RC). The firmware's
//!   receiver stays MSP, the SITL's default, as long as no packet comes to its UDP RC input:
//!   a set flies one link or the other, never both. A receiver of MSP frames fails safe by
//!   itself when they stop (150 ms, then `failsafe_delay`). UART1 stays this bridge's.

/// `failsafe_delay`, tenths of a second (the gate's loss time follows it).
pub const FAILSAFE_DELAY_DS: u32 = 5;

/// The CLI lines applied at every start.
pub const LINES: &[&str] = &[
    "aux 0 0 0 1700 2100 0 0",
    "aux 1 1 1 900 2100 0 0",
    "set yaw_motors_reversed = ON",
    "set failsafe_delay = 5",
    "set failsafe_procedure = DROP",
    "aux 2 27 2 1700 2100 0 0",
    "set failsafe_switch_mode = STAGE2",
    "serial UART2 1 115200 57600 0 115200",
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
