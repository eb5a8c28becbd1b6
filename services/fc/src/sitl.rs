//! The Betaflight SITL's UDP packets, as its `target.h` lays them out (little-endian,
//! packed), and the conversion of the plant's truth into what the firmware expects.
//!
//! Frames. Our body frame B is x forward, y left, z up (FLU) and W is z up; the firmware's
//! IMU axes are FLU too, but its packet carries FRD rates and the negated specific force
//! (the SITL converts back: gyro = (x, −y, −z), acc = −packet):
//! - gyro: (p, −q, −r) of our body rates, rad/s;
//! - acceleration: −f, f the specific force in B (at rest, level: (0, 0, −9.81));
//! - orientation: the quaternion of B → W in the firmware's FRD/NED, (w, x, −y, −z) of ours
//!   (the rotation conjugated by a half turn about x). Its angle mode reads pitch positive
//!   nose down, as its gyro does; sent as ours (nose down read as pitch −), the angle loop
//!   fed back positively in pitch and flipped the vehicle on the demo mission's first
//!   forward step (a hover never excites it);
//! - velocity and position: for the firmware's virtual GPS, W taken as east-north-up:
//!   (ve, vn, vu) in m/s and (longitude°, latitude°, altitude m) of a fixed origin plus
//!   the position;
//! - pressure: the standard atmosphere at the altitude, Pa.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Bytes of a vehicle-state packet (18 f64).
pub const FDM_LEN: usize = 144;
/// Bytes of a motor packet (4 f32).
pub const MOTOR_LEN: usize = 16;
/// UDP port the SITL writes motor outputs to.
pub const PORT_MOTORS: u16 = 9002;
/// UDP port the SITL reads the vehicle state on.
pub const PORT_STATE: u16 = 9003;
/// UDP port the SITL reads RC on.
pub const PORT_RC: u16 = 9004;
/// Bytes of an RC packet (f64 stamp, 16 u16 channels; the transmitter's `sitl-rc` writes it).
pub const RC_LEN: usize = 40;
/// UDP port the bridge takes the transmitter's RC on, for the firmware ([`crate::rc`]).
pub const PORT_RC_GATE: u16 = 9014;
/// TCP port of the SITL's UART1 (MSP and CLI); UART n is 5760 + n.
pub const PORT_UART1: u16 = 5761;

/// Where the virtual GPS puts W's origin: longitude, latitude (degrees).
pub const GEO_ORIGIN: (f64, f64) = (-0.1276, 51.5072);

/// The vehicle as the firmware is told it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// The packet's stamp, s: see [`stamp`].
    pub time_s: f64,
    /// Position in W, m.
    pub position: Vector3<f64>,
    /// Velocity in W, m/s.
    pub velocity: Vector3<f64>,
    /// B → W.
    pub rotation: Matrix3<f64>,
    /// Body rates p, q, r, rad/s (FLU).
    pub body_rates: Vector3<f64>,
    /// Specific force in B, m/s² (what an accelerometer reads).
    pub specific_force: Vector3<f64>,
}

/// The stamp of the `n`-th state packet.
///
/// The SITL rescales its own clock by the stamps: for two packets less than 20 ms apart in
/// stamp, its clock rate becomes Δstamp over the real time between their arrivals (`sitl.c`,
/// `updateState`). One pair decides it, so two packets that arrive together after a stall
/// of the host (their real gap microseconds, their Δstamp a millisecond) make its clock
/// race a thousandfold until the next one: the firmware then sees its receiver silent for
/// seconds and fails safe in a steady hover. The plant runs in real time, and the firmware
/// should too; so the stamps step by 50 ms, beyond the rescaling's reach, and the SITL's
/// clock keeps its initial rate, 1. Nothing else in the SITL reads the stamp.
pub fn stamp(n: u64) -> f64 {
    n as f64 * 0.05
}

/// Pressure of the standard atmosphere at `altitude` m, Pa.
pub fn pressure_at(altitude: f64) -> f64 {
    101_325.0 * (1.0 - 2.255_77e-5 * altitude).powf(5.255_88)
}

/// The state packet for `s`.
pub fn fdm_packet(s: &VehicleState) -> [u8; FDM_LEN] {
    let q = UnitQuaternion::from_matrix(&s.rotation);
    let (lon0, lat0) = GEO_ORIGIN;
    const M_PER_DEG: f64 = 111_320.0;
    let lat = lat0 + s.position.y / M_PER_DEG;
    let lon = lon0 + s.position.x / (M_PER_DEG * lat0.to_radians().cos());
    let f = -s.specific_force;
    let w = s.body_rates;
    let values: [f64; 18] = [
        s.time_s,
        w.x,
        -w.y,
        -w.z,
        f.x,
        f.y,
        f.z,
        // FLU/ENU to the firmware's FRD/NED: the rotation conjugated by a half turn about x
        q.w,
        q.i,
        -q.j,
        -q.k,
        s.velocity.x,
        s.velocity.y,
        s.velocity.z,
        lon,
        lat,
        s.position.z,
        pressure_at(s.position.z),
    ];
    let mut out = [0u8; FDM_LEN];
    for (chunk, v) in out.chunks_exact_mut(8).zip(values) {
        chunk.copy_from_slice(&v.to_le_bytes());
    }
    out
}

/// The motor outputs of a motor packet, each in [0, 1] (NaN and out-of-range values are
/// clamped, NaN to 0), in the packet's order; None when it is not one.
pub fn motor_outputs(packet: &[u8]) -> Option<[f64; 4]> {
    if packet.len() < MOTOR_LEN {
        return None;
    }
    let mut m = [0.0; 4];
    for (i, v) in m.iter_mut().enumerate() {
        let x = f64::from(f32::from_le_bytes(
            packet[4 * i..4 * i + 4].try_into().ok()?,
        ));
        *v = if x.is_finite() {
            x.clamp(0.0, 1.0)
        } else {
            0.0
        };
    }
    Some(m)
}

/// Differentiates the plant's world velocity into the specific force an accelerometer in B
/// reads: f = Rᵀ(a + g ẑ).
#[derive(Debug, Default, Clone)]
pub struct Accelerometer {
    last: Option<(f64, Vector3<f64>)>,
}

impl Accelerometer {
    /// The specific force at time `t` (s), velocity `v` in W and attitude `r` (B → W).
    pub fn read(&mut self, t: f64, v: Vector3<f64>, r: &Matrix3<f64>, g: f64) -> Vector3<f64> {
        let a = match self.last {
            Some((t0, v0)) if t > t0 => (v - v0) / (t - t0),
            _ => Vector3::zeros(),
        };
        self.last = Some((t, v));
        r.transpose() * (a + Vector3::new(0.0, 0.0, g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_model::frames::rotation;

    fn f64_at(p: &[u8], i: usize) -> f64 {
        f64::from_le_bytes(p[8 * i..8 * i + 8].try_into().unwrap())
    }

    #[test]
    fn a_level_vehicle_at_rest_reads_one_g_up() {
        let r = Matrix3::identity();
        let mut acc = Accelerometer::default();
        let f = acc.read(0.0, Vector3::zeros(), &r, 9.81);
        let s = VehicleState {
            time_s: 2.5,
            position: Vector3::new(0.0, 0.0, 1.0),
            velocity: Vector3::zeros(),
            rotation: r,
            body_rates: Vector3::zeros(),
            specific_force: f,
        };
        let p = fdm_packet(&s);
        assert_eq!(f64_at(&p, 0), 2.5);
        // the SITL negates the packet's acceleration: −(−9.81) = +1 g on the FC's z
        assert_eq!(
            [f64_at(&p, 4), f64_at(&p, 5), f64_at(&p, 6)],
            [0.0, 0.0, -9.81]
        );
        assert_eq!(f64_at(&p, 7), 1.0);
        assert!((f64_at(&p, 16) - 1.0).abs() < 1e-12);
        assert!(
            (f64_at(&p, 17) - 101_313.0).abs() < 1.0,
            "{}",
            f64_at(&p, 17)
        );
    }

    #[test]
    fn rates_go_out_frd_and_the_attitude_as_a_quaternion_of_b_to_w() {
        let r = rotation(0.0, 0.0, 10f64.to_radians()); // roll right 10°
        let s = VehicleState {
            time_s: 0.0,
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            rotation: r,
            body_rates: Vector3::new(0.1, 0.2, 0.3),
            specific_force: Vector3::zeros(),
        };
        let p = fdm_packet(&s);
        assert_eq!(
            [f64_at(&p, 1), f64_at(&p, 2), f64_at(&p, 3)],
            [0.1, -0.2, -0.3]
        );
        // about +x by 10°: (cos 5°, sin 5°, 0, 0) (Betaflight reads it back as roll +10°)
        let half = 5f64.to_radians();
        assert!((f64_at(&p, 7) - half.cos()).abs() < 1e-12);
        assert!((f64_at(&p, 8) - half.sin()).abs() < 1e-12);
        assert!(f64_at(&p, 9).abs() < 1e-12 && f64_at(&p, 10).abs() < 1e-12);
        // nose down 10° (about our +y, left): (cos 5°, 0, −sin 5°, 0) in FRD, which the
        // firmware reads as pitch +10° (nose down, as its pitch stick and gyro count)
        let down = VehicleState {
            rotation: rotation(0.0, 10f64.to_radians(), 0.0),
            ..s
        };
        let p = fdm_packet(&down);
        assert!((f64_at(&p, 7) - half.cos()).abs() < 1e-12);
        assert!(f64_at(&p, 8).abs() < 1e-12 && f64_at(&p, 10).abs() < 1e-12);
        assert!(
            (f64_at(&p, 9) + half.sin()).abs() < 1e-12,
            "{}",
            f64_at(&p, 9)
        );
        // a yaw to the left (about our +z, up) is a yaw to the left in NED: z negated
        let left = VehicleState {
            rotation: rotation(10f64.to_radians(), 0.0, 0.0),
            ..s
        };
        let p = fdm_packet(&left);
        assert!(
            (f64_at(&p, 10) + half.sin()).abs() < 1e-12,
            "{}",
            f64_at(&p, 10)
        );
    }

    #[test]
    fn a_climbing_vehicle_reads_more_than_one_g() {
        let r = Matrix3::identity();
        let mut acc = Accelerometer::default();
        acc.read(0.0, Vector3::zeros(), &r, 9.81);
        let f = acc.read(0.1, Vector3::new(0.0, 0.0, 0.2), &r, 9.81);
        assert!((f.z - 11.81).abs() < 1e-9, "{f}");
    }

    #[test]
    fn stamps_step_beyond_the_sitls_clock_rescaling() {
        // sitl.c rescales its clock only for 0 < Δstamp < 0.02 s
        for n in [0u64, 1, 1000, 10_000_000] {
            let d = stamp(n + 1) - stamp(n);
            assert!(d >= 0.02, "Δstamp {d} at packet {n}");
        }
    }

    #[test]
    fn motor_outputs_are_clamped() {
        let mut m = Vec::new();
        for v in [0.5f32, f32::NAN, 1.5, -0.2] {
            m.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(motor_outputs(&m), Some([0.5, 0.0, 1.0, 0.0]));
        assert!(motor_outputs(&m[..15]).is_none());
    }
}
