//! What happened to the vehicle, said in `events.log` and the summary: it is down (and why),
//! or its flight controller's firmware rebooted in flight. No I/O: the driver feeds it the
//! transmitter's status, the truth (a simulated plant's) and the firmware's read-back.
//!
//! - **Flying** once the transmitter forwards commands while armed.
//! - **Down**, from flying, when the transmitter's failsafe cuts the motors, or it is
//!   disarmed, or the firmware reads disarmed while the transmitter is still armed, or the
//!   truth puts the vehicle back at the height it started from (its stand, the ground) and
//!   still. The first cause is the one said; the vehicle may fly again (armed anew).
//! - **Firmware rebooted**: its read-back went away and came back disarmed while the
//!   transmitter still flew (a firmware that reboots must not re-arm by itself in the air).

use dualcam_ipc::{FcStatus, PlantState, TransmitterPhase, TransmitterStatus};

/// Within this of the starting height (m), and slower than [`STILL`] (m/s), the truth is at
/// the ground.
const AT_GROUND: f64 = 0.03;
const STILL: f64 = 0.05;
/// Above the starting height by this much (m), the truth is airborne.
const AIRBORNE: f64 = 0.15;

/// Something the vehicle did.
#[derive(Debug, Clone, PartialEq)]
pub enum Happened {
    /// It was flying and is down now.
    Down { cause: String },
    /// Its firmware rebooted while it flew.
    FirmwareRebooted { detail: String },
}

/// The watch.
#[derive(Debug, Clone, Default)]
pub struct VehicleWatch {
    flying: bool,
    airborne: bool,
    start_z: Option<f64>,
    fc_armed: Option<bool>,
    fc_lost: bool,
    /// The flying controller is landing (its mission's last step): down is landed.
    landing: bool,
    /// The last time it went down, and why.
    pub down: Option<String>,
    /// Firmware reboots seen in flight.
    pub reboots: u32,
}

impl VehicleWatch {
    fn went_down(&mut self, cause: String) -> Option<Happened> {
        if !self.flying {
            return None;
        }
        let cause = if self.landing {
            format!("landed (the mission's landing): {cause}")
        } else {
            cause
        };
        self.flying = false;
        self.airborne = false;
        self.down = Some(cause.clone());
        Some(Happened::Down { cause })
    }

    /// A state of the flying controller: whether it is landing.
    pub fn on_controller(&mut self, mode: u8) {
        self.landing = mode == dualcam_ipc::FlightMode::Land as u8
            || mode == dualcam_ipc::FlightMode::LandOn as u8
            || (self.landing && mode == dualcam_ipc::FlightMode::Idle as u8);
    }

    /// The transmitter's status.
    pub fn on_transmitter(&mut self, st: &TransmitterStatus) -> Option<Happened> {
        let phase = TransmitterPhase::from_u8(st.phase);
        if st.armed == 1 && phase == Some(TransmitterPhase::Forwarding) {
            self.flying = true;
            return None;
        }
        if phase == Some(TransmitterPhase::FailsafeCut) {
            return self.went_down(
                "the transmitter's failsafe cut the motors (no valid command through its hold and descent)"
                    .into(),
            );
        }
        if st.armed == 0 {
            return self.went_down("the transmitter was disarmed in flight".into());
        }
        None
    }

    /// A state of the simulated plant (the truth).
    pub fn on_truth(&mut self, s: &PlantState) -> Option<Happened> {
        let z = s.position[2];
        let z0 = *self.start_z.get_or_insert(z);
        if z > z0 + AIRBORNE {
            self.airborne = true;
        }
        let still = s.velocity.iter().all(|v| v.abs() < STILL);
        if self.airborne && z < z0 + AT_GROUND && still {
            return self.went_down(format!(
                "the vehicle is back at its starting height ({z:.2} m) and still"
            ));
        }
        None
    }

    /// The firmware's read-back.
    pub fn on_fc(&mut self, st: &FcStatus) -> Option<Happened> {
        let armed = st.armed == 1;
        if st.link_up == 0 {
            if self.fc_armed == Some(true) {
                self.fc_lost = true;
            }
            return None;
        }
        let was = self.fc_armed.replace(armed);
        if self.fc_lost && !armed && self.flying {
            self.fc_lost = false;
            self.reboots += 1;
            let detail = "the flight controller's firmware went silent and came back disarmed while the vehicle flew (rebooted in flight; it is not re-armed in the air)".to_string();
            let down = self.went_down(detail.clone());
            return down.map(|_| Happened::FirmwareRebooted { detail });
        }
        self.fc_lost = false;
        if was == Some(true) && !armed {
            return self.went_down("the flight controller's firmware disarmed in flight".into());
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tx(armed: bool, phase: TransmitterPhase) -> TransmitterStatus {
        TransmitterStatus {
            armed: u8::from(armed),
            phase: phase as u8,
            ..Default::default()
        }
    }

    fn truth(z: f64, vz: f64) -> PlantState {
        PlantState {
            position: [0.0, 0.0, z],
            velocity: [0.0, 0.0, vz],
            ..Default::default()
        }
    }

    #[test]
    fn a_failsafe_cut_after_flying_is_the_vehicle_down_said_once() {
        let mut w = VehicleWatch::default();
        // armed on the ground, nothing flown: a disarm is no fall
        assert_eq!(w.on_transmitter(&tx(true, TransmitterPhase::Waiting)), None);
        assert_eq!(
            w.on_transmitter(&tx(false, TransmitterPhase::Waiting)),
            None
        );
        assert_eq!(
            w.on_transmitter(&tx(true, TransmitterPhase::Forwarding)),
            None
        );
        assert_eq!(
            w.on_transmitter(&tx(true, TransmitterPhase::FailsafeHold)),
            None
        );
        let h = w.on_transmitter(&tx(true, TransmitterPhase::FailsafeCut));
        assert!(matches!(h, Some(Happened::Down { cause }) if cause.contains("cut the motors")));
        assert_eq!(
            w.on_transmitter(&tx(false, TransmitterPhase::FailsafeCut)),
            None
        );
        assert!(w.down.is_some());
    }

    #[test]
    fn the_truth_back_at_its_stand_and_still_is_down_but_a_climb_is_not() {
        let mut w = VehicleWatch::default();
        w.on_transmitter(&tx(true, TransmitterPhase::Forwarding));
        assert_eq!(
            w.on_truth(&truth(0.8, 0.0)),
            None,
            "on its stand before the climb"
        );
        assert_eq!(w.on_truth(&truth(0.81, 0.3)), None);
        assert_eq!(w.on_truth(&truth(1.2, 0.0)), None);
        // falling through the start height, not yet still
        assert_eq!(w.on_truth(&truth(0.82, -1.0)), None);
        let h = w.on_truth(&truth(0.8, 0.0));
        assert!(matches!(h, Some(Happened::Down { cause }) if cause.contains("starting height")));
        // the mission's landing is said as such
        let mut w = VehicleWatch::default();
        w.on_transmitter(&tx(true, TransmitterPhase::Forwarding));
        w.on_truth(&truth(0.8, 0.0));
        w.on_truth(&truth(1.2, 0.0));
        w.on_controller(dualcam_ipc::FlightMode::Land as u8);
        let h = w.on_truth(&truth(0.8, 0.0));
        assert!(
            matches!(&h, Some(Happened::Down { cause }) if cause.starts_with("landed")),
            "{h:?}"
        );
    }

    #[test]
    fn a_firmware_that_reboots_in_flight_is_said_and_the_vehicle_is_down() {
        let fc = |link: bool, armed: bool| FcStatus {
            link_up: u8::from(link),
            armed: u8::from(armed),
            ..Default::default()
        };
        let mut w = VehicleWatch::default();
        w.on_transmitter(&tx(true, TransmitterPhase::Forwarding));
        assert_eq!(w.on_fc(&fc(true, true)), None);
        assert_eq!(w.on_fc(&fc(false, false)), None, "silent: rebooting");
        let h = w.on_fc(&fc(true, false));
        assert!(
            matches!(h, Some(Happened::FirmwareRebooted { .. })),
            "{h:?}"
        );
        assert_eq!(w.reboots, 1);
        assert!(w.down.as_deref().unwrap().contains("rebooted in flight"));
        // a firmware that disarms by itself (its own failsafe), link up all along
        let mut w = VehicleWatch::default();
        w.on_transmitter(&tx(true, TransmitterPhase::Forwarding));
        w.on_fc(&fc(true, true));
        let h = w.on_fc(&fc(true, false));
        assert!(
            matches!(h, Some(Happened::Down { cause }) if cause.contains("disarmed in flight"))
        );
    }
}
