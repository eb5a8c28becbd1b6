//! The vision loop of `dualcam sim` in lock-step (`vision = true`): at each trigger both
//! simulated cameras render the truth (moving through the exposure, through the sensor's
//! light path and timing of the rig's `[sim.camera]`), the live tracker's code turns the
//! frames into blob lists, and the live estimator's code pairs them and estimates the pose,
//! delivered when the camera's delivery delay says. The services' own computing time is not
//! simulated here (the live set measures it); everything they compute is the same code.

use std::collections::VecDeque;

use dualcam_camera::model::{CameraId, body_pose};
use dualcam_camera::render::{Exposure, Motion, RenderConfig, Renderer};
use dualcam_camera::sensor::{FrameTiming, Sensor};
use dualcam_estimator::Method;
use dualcam_estimator::service::{Estimator, Pairing};
use dualcam_ipc::{BlobList, HeadAngles, MAX_BLOBS, PoseEstimate, Trace};
use dualcam_model::rig::RigFile;
use dualcam_plant::State;
use dualcam_tracker::cmvision::TrackerConfig;
use dualcam_tracker::service::Lister;
use dualcam_tracker::table::ColorTable;

/// The shipped colour table of the simulated cameras.
pub const SIM_TABLE: &str = include_str!("../../../deploy/colors/sim.txt");

/// Counts of a vision run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VisionCounts {
    /// Triggers (each camera's frames).
    pub triggers: u64,
    /// Frames lost, per camera (ground, on-board).
    pub dropped: [u64; 2],
    /// Poses out of the estimator, and of those valid, and fallbacks to the ground camera.
    pub poses: u64,
    pub valid: u64,
    pub fallback: u64,
    /// Sum and largest of the valid poses' position error against the truth at capture, m.
    pub error_sum: f64,
    pub error_max: f64,
    /// Sum of the yaw error, rad.
    pub yaw_error_sum: f64,
}

struct Cam {
    id: CameraId,
    renderer: Renderer,
    sensor: Option<Sensor>,
    timing: FrameTiming,
    lister: Lister,
    buf: Vec<u8>,
    width: u32,
    height: u32,
}

/// Which camera a fault hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultCamera {
    Ground,
    Onboard,
    Both,
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// The camera's process is frozen (SIGSTOP): its frames of the while are delivered when it
    /// resumes, a backlog of old captures.
    Freeze,
    /// One blob is hidden from the camera (an arm in the way): `blob` names it (1 to 6).
    Occlude,
}

/// A fault a camera meets in a lock-step run (`[[faults]]` of a scenario).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Fault {
    pub camera: FaultCamera,
    pub kind: FaultKind,
    /// From this simulated instant, s …
    pub at_s: f64,
    /// … for this long, s.
    pub for_s: f64,
    /// The blob an occlusion hides (its number, 1 to 6).
    #[serde(default)]
    pub blob: Option<u8>,
}

impl Fault {
    fn hits(&self, cam: usize, t: f64) -> bool {
        let which = match self.camera {
            FaultCamera::Ground => cam == 0,
            FaultCamera::Onboard => cam == 1,
            FaultCamera::Both => true,
        };
        which && t >= self.at_s && t < self.at_s + self.for_s
    }
}

/// Both cameras, the trackers and the estimator.
pub struct VisionLoop {
    /// The faults the cameras meet.
    pub faults: Vec<Fault>,
    cams: Vec<Cam>,
    estimator: Estimator,
    seq: u64,
    /// Blob lists on their way: (delivered at, ns; the list).
    inflight: Vec<(u64, BlobList)>,
    /// Truth at each capture: (seq, position, yaw).
    truth: VecDeque<(u64, [f64; 3], f64)>,
    exposure: (f64, f64),
    pub counts: VisionCounts,
}

/// Simulated nanoseconds at t = 0 (the estimator takes 0 for "never").
const EPOCH_NS: u64 = 1_000_000_000;

/// Simulated seconds as the loop's nanosecond stamps.
pub fn ns(t: f64) -> u64 {
    EPOCH_NS + (t.max(0.0) * 1e9).round() as u64
}

impl VisionLoop {
    /// The loop for `rig` with the colour `table` (named `table_name`), pose `method`, and
    /// the old code-value sensor noise `noise` (used when the rig's sensor has no full well).
    pub fn new(
        rig: &RigFile,
        table: &ColorTable,
        table_name: &str,
        method: Method,
        noise: f64,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let real = &rig.sim.camera;
        // the cameras as they are; the trackers and the estimator know only the rig file
        let truth = real.calibration_error.map_or_else(
            || rig.rig.clone(),
            |e| e.true_rig(&rig.rig, real.seed ^ seed),
        );
        let mut cams = Vec::new();
        for (i, id) in [CameraId::Ground, CameraId::Onboard]
            .into_iter()
            .enumerate()
        {
            let photometric = real.photometric();
            let cfg = RenderConfig {
                // the light path makes its own noise in electrons
                noise_std: if real.full_well_e > 0.0 { 0.0 } else { noise },
                seed: seed.wrapping_add(i as u64 * 7919),
                ..RenderConfig::default()
            };
            let renderer = Renderer::new(id, truth.clone(), cfg);
            let k = *rig.rig.intrinsics(id);
            let mut real_seeded = real.clone();
            real_seeded.seed ^= seed.wrapping_mul(0x2545_F491_4F6C_DD1D);
            cams.push(Cam {
                id,
                sensor: photometric.then(|| {
                    Sensor::new(&real_seeded, k.width as usize, k.height as usize, i as u64)
                }),
                timing: FrameTiming::new(&real_seeded, i as u64),
                lister: Lister::new(id, table.clone(), table_name, rig, TrackerConfig::default())?,
                buf: vec![0u8; renderer.frame_len()],
                renderer,
                width: k.width,
                height: k.height,
            });
        }
        let estimator = Estimator::new(
            dualcam_estimator::Setup::of_rig(rig.rig.clone()),
            method,
            Pairing::Seq,
            std::time::Duration::from_millis(8),
            std::time::Duration::from_millis(15),
            std::time::Duration::from_millis(100),
        );
        Ok(Self {
            faults: Vec::new(),
            cams,
            estimator,
            seq: 0,
            inflight: Vec::new(),
            truth: VecDeque::new(),
            exposure: (real.exposure_ms * 1e-3, real.readout_ms * 1e-3),
            counts: VisionCounts::default(),
        })
    }

    /// Both cameras capture the truth `s` at `t` s.
    pub fn capture(&mut self, t: f64, s: &State) {
        self.seq += 1;
        self.counts.triggers += 1;
        let body = body_pose(
            [s.position.x, s.position.y, s.position.z],
            [s.yaw(), s.pitch(), s.roll()],
        );
        let motion = Motion {
            velocity: s.world_velocity(),
            body_rates: s.body_rates,
        };
        self.truth.push_back((
            self.seq,
            [s.position.x, s.position.y, s.position.z],
            s.yaw(),
        ));
        while self.truth.len() > 64 {
            self.truth.pop_front();
        }
        let (exposure_s, readout_s) = self.exposure;
        for (i, cam) in self.cams.iter_mut().enumerate() {
            let fate = cam.timing.fate(t);
            if fate.dropped {
                self.counts.dropped[i] += 1;
                continue;
            }
            let ex = Exposure {
                start_s: fate.start_s,
                exposure_s,
                readout_s,
            };
            if ex == Exposure::default() {
                cam.renderer.render(&body, &mut cam.buf);
            } else {
                cam.renderer
                    .render_moving(&body, &motion, &ex, &mut cam.buf);
            }
            if let Some(sensor) = cam.sensor.as_mut() {
                sensor.expose(&mut cam.buf, t + fate.start_s, 1.0);
            }
            let mut list = BlobList {
                camera: cam.id as u8,
                count: 0,
                trace: Trace::new(self.seq, ns(t)),
                sim_time_ns: ns(t) - EPOCH_NS,
                head: HeadAngles::default(),
                blobs: [Default::default(); MAX_BLOBS],
            };
            // a frame that cannot be tracked gives an empty list, as in the live tracker
            let _ =
                cam.lister
                    .fill_bytes(&cam.buf, cam.width, cam.height, cam.width * 2, &mut list);
            let mut delivered = t + fate.delivery_s;
            for f in self.faults.iter().filter(|f| f.hits(i, t)) {
                match f.kind {
                    FaultKind::Freeze => delivered = delivered.max(f.at_s + f.for_s),
                    FaultKind::Occlude => {
                        let hidden = f.blob.unwrap_or(3).saturating_sub(1);
                        let kept: Vec<_> = list
                            .blobs()
                            .iter()
                            .copied()
                            .filter(|b| b.class != hidden)
                            .collect();
                        list.blobs[..kept.len()].copy_from_slice(&kept);
                        list.count = kept.len() as u8;
                    }
                }
            }
            self.inflight.push((ns(delivered), list));
        }
    }

    /// The poses the estimator gives by `t` s (lists delivered by then, in delivery order).
    pub fn poll(&mut self, t: f64) -> Vec<PoseEstimate> {
        let now = ns(t);
        let mut due: Vec<(u64, BlobList)> = Vec::new();
        self.inflight.retain(|(at, l)| {
            if *at <= now {
                due.push((*at, *l));
                false
            } else {
                true
            }
        });
        due.sort_by_key(|(at, l)| (*at, l.camera));
        let mut out = Vec::new();
        for (at, l) in &due {
            out.extend(self.estimator.on_tick(*at));
            if l.camera == CameraId::Ground as u8 {
                out.extend(self.estimator.on_ground(l, *at));
            } else {
                out.extend(self.estimator.on_onboard(l, *at));
            }
        }
        out.extend(self.estimator.on_tick(now));
        for p in &out {
            self.counts.poses += 1;
            self.counts.fallback += u64::from(p.fallback);
            if p.valid == 1 {
                self.counts.valid += 1;
                if let Some((_, pos, yaw)) = self.truth.iter().find(|x| x.0 == p.trace.seq) {
                    let e = ((p.position[0] - pos[0]).powi(2)
                        + (p.position[1] - pos[1]).powi(2)
                        + (p.position[2] - pos[2]).powi(2))
                    .sqrt();
                    self.counts.error_sum += e;
                    self.counts.error_max = self.counts.error_max.max(e);
                    self.counts.yaw_error_sum +=
                        dualcam_model::frames::wrap_angle(p.yaw_pitch_roll[0] - yaw).abs();
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use dualcam_camera::model::{CameraId, Rig};
    use dualcam_camera::render::{Disc, RenderConfig, Renderer};
    use nalgebra::Vector3;

    #[test]
    fn the_area_model_follows_the_lens_as_the_rendered_discs_do() {
        // the on-board camera's strong barrel lens (k1 −0.12): discs far off its axis are
        // drawn smaller than a pinhole would draw them
        let rig = Rig::default();
        let k = rig.onboard;
        let mut r = Renderer::new(
            CameraId::Onboard,
            rig,
            RenderConfig {
                noise_std: 0.0,
                ..RenderConfig::default()
            },
        );
        let mut out = vec![0u8; r.frame_len()];
        let n = Vector3::new(0.0, 0.0, -1.0);
        let mut worst_pinhole: f64 = 0.0;
        for (x, y, z) in [
            (0.0, 0.0, 1.0),
            (0.35, 0.0, 1.0),
            (0.3, 0.22, 1.0),
            (-0.25, -0.2, 0.8),
        ] {
            let c = Vector3::new(x, y, z);
            let d = Disc {
                number: 2,
                class: 1,
                yuv: (100, 200, 200),
                centre: c,
                normal: n,
                radius: 0.025,
            };
            let t = r.render_discs(&[d], &mut out)[0];
            let model = dualcam_estimator::predicted_area(&k, 0.025, &c, &n);
            let pinhole = dualcam_estimator::predicted_area(&k.undistorted(), 0.025, &c, &n);
            assert!(
                (model / t.area - 1.0).abs() < 0.01,
                "at {c:?}: the model {model:.1} px² vs the rendered {:.1}",
                t.area
            );
            worst_pinhole = worst_pinhole.max((pinhole / t.area - 1.0).abs());
        }
        // the check can tell: the pinhole model is off by several per cent out there
        assert!(worst_pinhole > 0.05, "{worst_pinhole}");
    }

    #[test]
    fn through_the_rendered_lenses_and_the_tracker_the_joint_method_is_exact_without_noise() {
        // the tracker's areas come from discs drawn through the lenses and counted in
        // pixels of each blob's colour class; a class's edge pixels bias its areas by a few
        // per cent (blobs 4 and 6, seen symmetrically, count 706 and 744 px²), so the
        // service weighs areas at 5 % and the pose rests on the centroids: with the paper's
        // ±2 px² weights the same images give 0.9–2.6°, the lens term in the model or not
        use dualcam_estimator::{Observations, Setup, service::observations_of};
        use dualcam_ipc::{BlobList, HeadAngles, MAX_BLOBS, Trace};
        let rig_file = dualcam_model::rig::RigFile::default();
        let table = super::ColorTable::parse(super::SIM_TABLE, "sim").unwrap();
        let setup = Setup::of_rig(rig_file.rig.clone());
        let mut worst: f64 = 0.0;
        for (p, ypr) in [
            ([0.0, 0.0, 1.2], [0.0, 0.0, 0.0]),
            ([0.2, -0.15, 1.4], [0.5, 0.1, -0.08]),
            ([-0.25, 0.2, 1.0], [-1.0, -0.12, 0.1]),
            ([0.3, 0.25, 1.7], [2.0, 0.15, 0.12]),
        ] {
            let body = dualcam_camera::model::body_pose(p, ypr);
            let mut seen = Vec::new();
            for id in [CameraId::Ground, CameraId::Onboard] {
                let mut r = Renderer::new(
                    id,
                    rig_file.rig.clone(),
                    RenderConfig {
                        noise_std: 0.0,
                        ..RenderConfig::default()
                    },
                );
                let mut frame = vec![0u8; r.frame_len()];
                r.render(&body, &mut frame);
                let k = *rig_file.rig.intrinsics(id);
                let mut lister = super::Lister::new(
                    id,
                    table.clone(),
                    "sim",
                    &rig_file,
                    super::TrackerConfig::default(),
                )
                .unwrap();
                let mut list = BlobList {
                    camera: id as u8,
                    count: 0,
                    trace: Trace::new(1, 1),
                    sim_time_ns: 0,
                    head: HeadAngles::default(),
                    blobs: [Default::default(); MAX_BLOBS],
                };
                lister
                    .fill_bytes(&frame, k.width, k.height, k.width * 2, &mut list)
                    .unwrap();
                seen.push(observations_of(&list));
            }
            let obs = Observations {
                ground: seen[0].clone(),
                onboard: seen[1].clone(),
                stereo: Vec::new(),
            };
            // as the estimator service weighs them: centroids to 0.3 px, areas to 5 %
            let est = dualcam_estimator::joint::estimate_with(
                &obs,
                &setup.rig,
                &dualcam_estimator::joint::Weights::TRACKER,
            )
            .unwrap();
            let truth = dualcam_estimator::Pose {
                rotation: body.rotation,
                position: body.translation,
            };
            let (angle, dist) = est.errors(&truth);
            eprintln!(
                "joint through the lenses at {p:?}: {:.3}°, {:.2} mm",
                angle.to_degrees(),
                dist * 1e3
            );
            worst = worst.max(angle.to_degrees());
        }
        assert!(worst < 0.4, "{worst}°");
    }
}
