//! The head controller's policy, without I/O: from where the vehicle's central blob is in
//! the ground image, the pan and tilt rates that bring it to the centre. A proportional law
//! on the angle off the optical axis (the pixel offset through the camera's intrinsics),
//! with a dead band so that a centred blob leaves the head still, the head's rate limits,
//! and a stop once the blob has been missing for `lost_after_s` (the head holds where it
//! last saw the vehicle rather than wander). Time is passed in.

use dualcam_ipc::HeadCommand;

use crate::visca::evi_d30;

/// The camera's pinhole intrinsics, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// The law's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// °/s of rate per degree off the axis.
    pub per_s: f64,
    /// Below this many degrees off the axis (each axis alone) the axis holds still.
    pub dead_band_deg: f64,
    /// A missing blob stops the head after this long, s.
    pub lost_after_s: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            per_s: 3.0,
            dead_band_deg: 1.0,
            lost_after_s: 0.5,
        }
    }
}

/// The head controller.
#[derive(Debug, Clone)]
pub struct Follow {
    pub gains: Gains,
    pub camera: Pinhole,
    last_seen: Option<f64>,
}

impl Follow {
    /// A controller for a camera with intrinsics `camera`.
    pub fn new(camera: Pinhole, gains: Gains) -> Self {
        Self {
            gains,
            camera,
            last_seen: None,
        }
    }

    /// The degrees off the optical axis of pixel (u, v): pan positive to the right, tilt
    /// positive up (image rows grow downwards).
    pub fn off_axis_deg(&self, u: f64, v: f64) -> (f64, f64) {
        let c = &self.camera;
        (
            ((u - c.cx) / c.fx).atan().to_degrees(),
            (-(v - c.cy) / c.fy).atan().to_degrees(),
        )
    }

    /// The rate command for the blob at `blob` (pixels), or none seen, at `now` (s);
    /// `None` while a blob missing for a moment lets the head keep its rates.
    pub fn update(
        &mut self,
        blob: Option<(f64, f64)>,
        now: f64,
        stamp_ns: u64,
    ) -> Option<HeadCommand> {
        let hold = HeadCommand {
            stamp_ns,
            mode: 1,
            pan: 0.0,
            tilt: 0.0,
        };
        let Some((u, v)) = blob.filter(|(u, v)| u.is_finite() && v.is_finite()) else {
            // keep the last rates for a moment (a blob lost for a frame), then stop
            return match self.last_seen {
                Some(t) if now - t < self.gains.lost_after_s => None,
                _ => Some(hold),
            };
        };
        self.last_seen = Some(now);
        let (ep, et) = self.off_axis_deg(u, v);
        let law = |e: f64, max: f64| {
            if e.abs() < self.gains.dead_band_deg {
                0.0
            } else {
                (self.gains.per_s * e).clamp(-max, max)
            }
        };
        Some(HeadCommand {
            pan: law(ep, evi_d30::PAN_SPEED_MAX_DEG_S),
            tilt: law(et, evi_d30::TILT_SPEED_MAX_DEG_S),
            ..hold
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn follow() -> Follow {
        Follow::new(
            Pinhole {
                fx: 700.0,
                fy: 700.0,
                cx: 320.0,
                cy: 240.0,
            },
            Gains::default(),
        )
    }

    #[test]
    fn a_centred_blob_leaves_the_head_still_and_an_offset_one_turns_it_toward_it() {
        let mut f = follow();
        let c = f.update(Some((322.0, 238.0)), 0.0, 1).unwrap();
        assert_eq!((c.mode, c.pan, c.tilt), (1, 0.0, 0.0));
        // right of and above the centre: pan right, tilt up, in proportion
        let c = f
            .update(Some((320.0 + 700.0 * 0.1, 240.0 - 700.0 * 0.05)), 0.1, 2)
            .unwrap();
        let (ep, et) = (0.1f64.atan().to_degrees(), 0.05f64.atan().to_degrees());
        assert!(
            (c.pan - 3.0 * ep).abs() < 1e-9 && (c.tilt - 3.0 * et).abs() < 1e-9,
            "{c:?}"
        );
        assert!(c.pan > 0.0 && c.tilt > 0.0);
        // far off: the head's fastest, not more
        let c = f.update(Some((-5000.0, 5000.0)), 0.2, 3).unwrap();
        assert_eq!((c.pan, c.tilt), (-80.0, -50.0));
    }

    #[test]
    fn a_lost_blob_keeps_the_rates_a_moment_then_stops_the_head() {
        let mut f = follow();
        f.update(Some((500.0, 240.0)), 1.0, 0);
        // missing for a frame: nothing sent, the head keeps its rates
        assert_eq!(f.update(None, 1.1, 0), None);
        // missing for longer: stop
        let c = f.update(None, 1.6, 0).unwrap();
        assert_eq!((c.mode, c.pan, c.tilt), (1, 0.0, 0.0));
        // a NaN centroid is no blob
        let c = f.update(Some((f64::NAN, 1.0)), 5.0, 0).unwrap();
        assert_eq!((c.mode, c.pan, c.tilt), (1, 0.0, 0.0));
        // never seen: stop
        let mut g = follow();
        assert_eq!(g.update(None, 0.0, 0).map(|c| c.mode), Some(1));
    }

    #[test]
    fn closed_on_the_simulated_head_it_centres_a_still_target_and_follows_a_moving_one() {
        use crate::device::Device;
        use crate::service::command_of;
        // the target's direction from the head's base, degrees; the image sees it at the
        // difference from where the head points
        let mut f = follow();
        let mut d = Device::new();
        let cam = f.camera;
        let image = |target: (f64, f64), head: (f64, f64)| {
            (
                cam.cx + cam.fx * (target.0 - head.0).to_radians().tan(),
                cam.cy - cam.fy * (target.1 - head.1).to_radians().tan(),
            )
        };
        let mut worst_late: f64 = 0.0;
        // 30 Hz frames for 8 s: still at (20°, 8°), in view, for 4 s, then moving at 10°/s in pan
        for k in 0..240 {
            let t = f64::from(k) / 30.0;
            let target = if t < 4.0 {
                (20.0, 8.0)
            } else {
                (20.0 - 10.0 * (t - 4.0), 8.0)
            };
            let head = d.head.angles();
            let (u, v) = image(target, head);
            // what the camera sees is in its field of view (48.8° across): else no blob
            let seen = (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v);
            if let Some(c) = f.update(seen.then_some((u, v)), t, 0)
                && let Some(cmd) = command_of(&c)
            {
                d.receive(&cmd.encode(1), t);
            }
            d.poll(t + 1.0 / 30.0);
            let err = (target.0 - d.head.angles().0)
                .abs()
                .max((target.1 - d.head.angles().1).abs());
            if (2.5..4.0).contains(&t) {
                // settled on the still target: within the dead band and a little
                assert!(err < 2.0, "t {t:.2}: {err:.2}° off");
            }
            if t > 6.0 {
                worst_late = worst_late.max(err);
            }
        }
        // following 10°/s with a proportional law: a steady lag of rate / gain (3.3°)
        assert!(
            worst_late < 5.0,
            "worst {worst_late:.2}° behind the moving target"
        );
    }
}
