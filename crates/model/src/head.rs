//! The ground camera on a pan/tilt head: where it points for a pan and tilt, and its angles
//! at a frame's capture from the head's stamped position replies.
//!
//! **Geometry.** The rig's `[ground-camera]` pose is the camera at home (pan = tilt = 0). The
//! head turns the camera about its optical centre (the EVI-D30's axes pass within a few
//! centimetres of it; the model takes them through it, so the camera's position and the
//! ground blob around its lens stay where the rig puts them). Pan turns about the home
//! camera's y axis (fixed in the head's base), positive to the right (the optical axis toward
//! the image's +x); tilt then turns about the panned camera's x axis, positive up (toward
//! the image's −y). The camera's frame into W is `home · Ry(pan) · Rx(tilt)`.
//!
//! **Angles at a capture.** [`HeadTrack`] keeps the newest position replies, each stamped on
//! CLOCK_MONOTONIC at the instant the encoders were read. A capture between two replies gets
//! the angles interpolated between them ([`HeadAngles::MEASURED`]); one newer than the newest
//! reply (the usual case live: a reply reports the head some 30 ms late) is carried on at
//! the rate of the newest two replies for at most `max_extrapolate_ns`
//! ([`HeadAngles::EXTRAPOLATED`]); beyond that, or before any reply, the pointing is unknown
//! ([`HeadAngles::UNKNOWN`]) and no pose may be made from the frame.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Vector3};

pub use dualcam_ipc::HeadAngles;

use crate::camera::Rigid;

/// The head under the ground camera (`[ground-camera.head]` of the rig file).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadMount {
    /// Pan travel either side of home, degrees (the EVI-D30: 100).
    pub pan_limit_deg: f64,
    /// Tilt travel either side of home, degrees (the EVI-D30: 25).
    pub tilt_limit_deg: f64,
}

impl HeadMount {
    /// The Sony EVI-D30's travel.
    pub const EVI_D30: Self = Self {
        pan_limit_deg: 100.0,
        tilt_limit_deg: 25.0,
    };
}

/// The head's rotation of the camera frame for `pan_deg`, `tilt_deg`: `Ry(pan) · Rx(tilt)`.
pub fn head_rotation(pan_deg: f64, tilt_deg: f64) -> Matrix3<f64> {
    let (sp, cp) = pan_deg.to_radians().sin_cos();
    let (st, ct) = tilt_deg.to_radians().sin_cos();
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, ct, -st, 0.0, st, ct);
    ry * rx
}

/// The camera's frame into W when the head at `home` has turned by `pan_deg`, `tilt_deg`.
pub fn turned(home: &Rigid, pan_deg: f64, tilt_deg: f64) -> Rigid {
    Rigid {
        rotation: home.rotation * head_rotation(pan_deg, tilt_deg),
        translation: home.translation,
    }
}

/// The pan and tilt (degrees) that point the camera at home `home` toward `target` (in W), or
/// `None` for a target at the camera's centre.
pub fn pointing_at(home: &Rigid, target: &Vector3<f64>) -> Option<(f64, f64)> {
    let d = home.rotation.transpose() * (target - home.translation);
    let n = d.norm();
    if n.is_nan() || n <= 1e-9 {
        return None;
    }
    // Ry(pan)·Rx(tilt)·ẑ = (cos t sin p, −sin t, cos t cos p)
    let d = d / n;
    let tilt = (-d.y).clamp(-1.0, 1.0).asin();
    let pan = d.x.atan2(d.z);
    Some((pan.to_degrees(), tilt.to_degrees()))
}

/// The newest measured positions of a head, and its angles at any capture near them.
#[derive(Debug, Clone)]
pub struct HeadTrack {
    /// (measured_ns, pan, tilt), oldest first, stamps strictly increasing.
    samples: VecDeque<(u64, f64, f64)>,
    /// How far past the newest reply a capture may be carried on, ns.
    pub max_extrapolate_ns: u64,
}

/// Replies a track keeps (at the head's 30 Hz inquiries, two seconds).
const KEEP: usize = 64;

impl HeadTrack {
    /// An empty track carrying captures on for at most `max_extrapolate_ns` past its newest
    /// reply.
    pub fn new(max_extrapolate_ns: u64) -> Self {
        Self {
            samples: VecDeque::with_capacity(KEEP),
            max_extrapolate_ns,
        }
    }

    /// Adds a measured position; false (and nothing kept) for non-finite angles, a zero stamp
    /// or one not newer than the newest (a repeated or reordered reply).
    pub fn push(&mut self, measured_ns: u64, pan_deg: f64, tilt_deg: f64) -> bool {
        if measured_ns == 0 || !(pan_deg.is_finite() && tilt_deg.is_finite()) {
            return false;
        }
        if self.samples.back().is_some_and(|s| s.0 >= measured_ns) {
            return false;
        }
        if self.samples.len() == KEEP {
            self.samples.pop_front();
        }
        self.samples.push_back((measured_ns, pan_deg, tilt_deg));
        true
    }

    /// Forgets every reply (the head was lost: what it said before says nothing now).
    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// The newest reply's stamp.
    pub fn newest_ns(&self) -> Option<u64> {
        self.samples.back().map(|s| s.0)
    }

    /// The head's angles at `t_ns`.
    pub fn at(&self, t_ns: u64) -> HeadAngles {
        let unknown = HeadAngles {
            status: HeadAngles::UNKNOWN,
            ..HeadAngles::default()
        };
        let Some(&(t1, p1, q1)) = self.samples.back() else {
            return unknown;
        };
        let lerp = |(ta, pa, qa): (u64, f64, f64), (tb, pb, qb): (u64, f64, f64), t: u64| {
            let w = (t as f64 - ta as f64) / (tb as f64 - ta as f64);
            (pa + w * (pb - pa), qa + w * (qb - qa))
        };
        if t_ns > t1 {
            if t_ns - t1 > self.max_extrapolate_ns {
                return unknown;
            }
            // one reply only: a head known still at its one position is all there is
            let (pan, tilt) = match self.samples.len() {
                1 => (p1, q1),
                n => lerp(self.samples[n - 2], (t1, p1, q1), t_ns),
            };
            return HeadAngles {
                pan_deg: pan,
                tilt_deg: tilt,
                status: HeadAngles::EXTRAPOLATED,
            };
        }
        // the first reply at or after the capture
        let i = self.samples.partition_point(|s| s.0 < t_ns);
        let s = self.samples[i];
        let (pan, tilt) = if s.0 == t_ns {
            (s.1, s.2)
        } else if i == 0 {
            // older than everything kept
            return unknown;
        } else {
            lerp(self.samples[i - 1], s, t_ns)
        };
        HeadAngles {
            pan_deg: pan,
            tilt_deg: tilt,
            status: HeadAngles::MEASURED,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axis(r: &Rigid) -> Vector3<f64> {
        r.apply_dir(&Vector3::z())
    }

    #[test]
    fn pan_turns_the_axis_right_and_tilt_turns_it_up() {
        let home = Rigid::identity();
        let a = axis(&turned(&home, 30.0, 0.0));
        // camera x is right: a pan to the right moves the axis toward +x
        assert!((a - Vector3::new(0.5, 0.0, 3f64.sqrt() / 2.0)).norm() < 1e-12);
        let a = axis(&turned(&home, 0.0, 20.0));
        // camera y is down: a tilt up moves the axis toward −y
        let (s, c) = 20f64.to_radians().sin_cos();
        assert!((a - Vector3::new(0.0, -s, c)).norm() < 1e-12);
        // the tilt axis turns with the pan: the camera's x axis after a pan, tilt leaves it
        let r = turned(&home, 40.0, 15.0);
        let x_after_pan = turned(&home, 40.0, 0.0).apply_dir(&Vector3::x());
        assert!((r.apply_dir(&Vector3::x()) - x_after_pan).norm() < 1e-12);
        assert!((r.rotation.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn pointing_at_inverts_turned() {
        let home =
            crate::rig::looking_at(Vector3::new(0.1, -0.2, 0.0), Vector3::new(0.3, 0.1, 1.5))
                .unwrap();
        for (pan, tilt) in [(0.0, 0.0), (35.0, -20.0), (-80.0, 24.0), (99.0, -25.0)] {
            let r = turned(&home, pan, tilt);
            let target = r.apply(&Vector3::new(0.0, 0.0, 2.0));
            let (p, t) = pointing_at(&home, &target).unwrap();
            assert!((p - pan).abs() < 1e-9 && (t - tilt).abs() < 1e-9, "{p} {t}");
        }
        assert_eq!(pointing_at(&home, &home.translation), None);
    }

    #[test]
    fn captures_between_replies_are_interpolated_and_later_ones_carried_on() {
        let mut h = HeadTrack::new(100_000_000);
        assert_eq!(h.at(5).status, HeadAngles::UNKNOWN, "no reply yet");
        assert!(h.push(1_000_000_000, 10.0, -2.0));
        let one = h.at(1_050_000_000);
        assert_eq!(
            (one.status, one.pan_deg, one.tilt_deg),
            (HeadAngles::EXTRAPOLATED, 10.0, -2.0)
        );
        assert!(h.push(1_100_000_000, 12.0, -3.0));
        let mid = h.at(1_025_000_000);
        assert_eq!(mid.status, HeadAngles::MEASURED);
        assert!((mid.pan_deg - 10.5).abs() < 1e-9 && (mid.tilt_deg + 2.25).abs() < 1e-9);
        let exact = h.at(1_100_000_000);
        assert_eq!((exact.status, exact.pan_deg), (HeadAngles::MEASURED, 12.0));
        // 50 ms past the newest at 20 °/s pan, −10 °/s tilt
        let ahead = h.at(1_150_000_000);
        assert_eq!(ahead.status, HeadAngles::EXTRAPOLATED);
        assert!((ahead.pan_deg - 13.0).abs() < 1e-9 && (ahead.tilt_deg + 3.5).abs() < 1e-9);
        assert_eq!(
            h.at(1_200_000_001).status,
            HeadAngles::UNKNOWN,
            "too far ahead"
        );
        assert_eq!(
            h.at(999_999_999).status,
            HeadAngles::UNKNOWN,
            "before the first"
        );
    }

    #[test]
    fn bad_and_reordered_replies_are_refused() {
        let mut h = HeadTrack::new(1);
        assert!(h.push(10, 1.0, 1.0));
        assert!(!h.push(10, 2.0, 2.0), "a repeat");
        assert!(!h.push(9, 2.0, 2.0), "older");
        assert!(!h.push(11, f64::NAN, 0.0));
        assert!(!h.push(0, 0.0, 0.0));
        for i in 0..200 {
            assert!(h.push(20 + i, 0.0, 0.0));
        }
        assert_eq!(h.samples.len(), KEEP);
        h.clear();
        assert_eq!(h.at(20).status, HeadAngles::UNKNOWN);
    }
}
