//! Stalled stages: a process that is alive but stuck (stopped, spinning, blocked), found from
//! the loop's own messages within [`STALL_FRAMES`] frames instead of its heartbeat deadline
//! (a second). No I/O: the driver feeds it the seqs it sees, in arrival order.
//!
//! Each watched stage has an upstream (what it consumes) and an output (what it makes), both
//! as the newest frame seq seen:
//!
//! | stage | upstream | output |
//! |---|---|---|
//! | tracker of camera C | C's frames | C's blob lists |
//! | estimator | the blob lists of both cameras (the older of the two newest) | poses |
//! | controller | valid poses | the active generation's commands |
//!
//! A stage is stalled when [`STALL_FRAMES`] upstream frames newer than its newest output
//! have come with no output since. Frames that never came are not counted (a stage after a
//! gap upstream answers the first frame after it, not the missing ones). It must have made an
//! output first (a stage starting up is not stalled), and it is reported once until its
//! output moves again (or [`StallDetector::reset`]). Seqs are the newest seen, not the
//! largest: a camera that restarts begins at 0 again, and its stages follow it there.
//!
//! A stall is acted on only where a standby is ready to take over (the policy's rule): a
//! false alarm then costs a promotion, never a flight without the stage.

use dualcam_ipc::CameraId;

/// A stage this far behind its upstream is stalled: two frames in with nothing out (67 ms at
/// 30 Hz), so that its standby flies before the transmitter's watchdog (three frames without
/// a command) engages the failsafe.
pub const STALL_FRAMES: u64 = 2;

/// Which stage of the loop a service is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Tracker(CameraId),
    Estimator,
    Controller,
}

#[derive(Debug, Clone)]
struct Watch {
    service: usize,
    stage: Stage,
    output: Option<u64>,
    /// The newest upstream frame counted, and the upstream frames come since the output.
    upstream: Option<u64>,
    pending: u64,
    reported: bool,
}

/// The watch over every stage of the set that has a standby.
#[derive(Debug, Clone, Default)]
pub struct StallDetector {
    watches: Vec<Watch>,
    frames: [Option<u64>; 2],
    blobs: [Option<u64>; 2],
    pose: Option<u64>,
}

impl StallDetector {
    /// Watches each `(service, stage)`.
    pub fn new(stages: impl IntoIterator<Item = (usize, Stage)>) -> Self {
        Self {
            watches: stages
                .into_iter()
                .map(|(service, stage)| Watch {
                    service,
                    stage,
                    output: None,
                    upstream: None,
                    pending: 0,
                    reported: false,
                })
                .collect(),
            ..Default::default()
        }
    }

    /// Whether anything is watched.
    pub fn is_empty(&self) -> bool {
        self.watches.is_empty()
    }

    fn output(&mut self, stage: Stage, seq: u64) {
        for w in self.watches.iter_mut().filter(|w| w.stage == stage) {
            if w.output != Some(seq) {
                w.reported = false;
            }
            w.output = Some(seq);
            // an upstream frame already past this output is still to answer
            w.pending = u64::from(w.upstream.is_some_and(|u| u > seq));
        }
    }

    /// The upstream of the stages has (maybe) moved: a new frame past a stage's output is
    /// one more to answer.
    fn moved(&mut self) {
        for k in 0..self.watches.len() {
            let Some(u) = self.upstream(self.watches[k].stage) else {
                continue;
            };
            let w = &mut self.watches[k];
            if w.upstream == Some(u) {
                continue;
            }
            w.upstream = Some(u);
            if w.output.is_some_and(|o| u > o) {
                w.pending += 1;
            }
        }
    }

    /// A frame of `camera`.
    pub fn on_frame(&mut self, camera: CameraId, seq: u64) {
        self.frames[camera as usize] = Some(seq);
        self.moved();
    }

    /// A blob list of `camera` (a tracker's output, the estimator's upstream).
    pub fn on_blobs(&mut self, camera: CameraId, seq: u64) {
        self.blobs[camera as usize] = Some(seq);
        self.output(Stage::Tracker(camera), seq);
        self.moved();
    }

    /// A pose (the estimator's output; a valid one is the controller's upstream).
    pub fn on_pose(&mut self, seq: u64, valid: bool) {
        if valid {
            self.pose = Some(seq);
        }
        self.output(Stage::Estimator, seq);
        self.moved();
    }

    /// A command of the active generation.
    pub fn on_command(&mut self, seq: u64) {
        self.output(Stage::Controller, seq);
    }

    /// The service's process was replaced: it is watched afresh from its first output.
    pub fn reset(&mut self, service: usize) {
        for w in self.watches.iter_mut().filter(|w| w.service == service) {
            w.output = None;
            w.pending = 0;
            w.reported = false;
        }
    }

    fn upstream(&self, stage: Stage) -> Option<u64> {
        match stage {
            Stage::Tracker(c) => self.frames[c as usize],
            Stage::Estimator => Some(self.blobs[0]?.min(self.blobs[1]?)),
            Stage::Controller => self.pose,
        }
    }

    /// The services newly stalled, each with how many frames it is behind.
    pub fn stalled(&mut self) -> Vec<(usize, u64)> {
        let mut out = Vec::new();
        for k in 0..self.watches.len() {
            let w = &mut self.watches[k];
            if w.output.is_some() && !w.reported && w.pending >= STALL_FRAMES {
                out.push((w.service, w.pending));
                w.reported = true;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set() -> StallDetector {
        StallDetector::new([
            (3, Stage::Tracker(CameraId::Ground)),
            (4, Stage::Tracker(CameraId::Onboard)),
            (2, Stage::Estimator),
            (1, Stage::Controller),
        ])
    }

    /// Frame `seq` through the whole loop, the stages in `stuck` making nothing.
    fn frame(d: &mut StallDetector, seq: u64, stuck: &[usize]) {
        for c in [CameraId::Ground, CameraId::Onboard] {
            d.on_frame(c, seq);
            let tracker = if c == CameraId::Ground { 3 } else { 4 };
            if !stuck.contains(&tracker) {
                d.on_blobs(c, seq);
            }
        }
        if !stuck.contains(&2) && !stuck.contains(&3) && !stuck.contains(&4) {
            d.on_pose(seq, true);
            if !stuck.contains(&1) {
                d.on_command(seq);
            }
        }
    }

    #[test]
    fn a_flowing_loop_is_never_stalled_and_a_stuck_stage_is_found_within_three_frames() {
        for stuck in [1, 2, 3, 4] {
            let mut d = set();
            for seq in 0..100 {
                frame(&mut d, seq, &[]);
                assert!(d.stalled().is_empty(), "seq {seq}");
            }
            // the stage stops at frame 100: found when frame 101 is in (its output is 99)
            let mut found = None;
            for seq in 100..110 {
                frame(&mut d, seq, &[stuck]);
                let s = d.stalled();
                if !s.is_empty() {
                    found = Some((seq, s));
                    break;
                }
            }
            assert_eq!(found, Some((101, vec![(stuck, 2)])), "stage {stuck}");
            // reported once
            frame(&mut d, 110, &[stuck]);
            assert!(d.stalled().is_empty());
        }
    }

    #[test]
    fn downstream_of_a_stuck_stage_is_not_blamed_and_a_start_is_not_a_stall() {
        let mut d = set();
        // the controller has made nothing yet (starting): never stalled
        for seq in 0..10 {
            for c in [CameraId::Ground, CameraId::Onboard] {
                d.on_frame(c, seq);
                d.on_blobs(c, seq);
            }
            d.on_pose(seq, true);
        }
        assert!(d.stalled().is_empty());
        // the ground tracker sticks: it alone is stalled, not the estimator (its upstream,
        // the older blobs, does not move) nor the controller (no new valid pose)
        for seq in 10..12 {
            frame(&mut d, seq, &[]);
        }
        let mut all = Vec::new();
        for seq in 12..20 {
            frame(&mut d, seq, &[3]);
            all.extend(d.stalled());
        }
        assert_eq!(all, [(3, 2)]);
    }

    #[test]
    fn frames_that_never_came_are_not_counted_against_a_stage() {
        let mut d = set();
        for seq in 0..10 {
            frame(&mut d, seq, &[]);
        }
        // the estimator is replaced: poses 10 and 11 never come, then 12 does; the
        // controller has answered 9 and has one frame (12) to answer, not three
        for seq in 10..12 {
            frame(&mut d, seq, &[2]);
        }
        for c in [CameraId::Ground, CameraId::Onboard] {
            d.on_frame(c, 12);
            d.on_blobs(c, 12);
        }
        d.on_pose(12, true);
        assert!(
            d.stalled().iter().all(|(s, _)| *s != 1),
            "the controller is not stalled"
        );
        d.on_command(12);
        frame(&mut d, 13, &[]);
        assert!(d.stalled().is_empty());
    }

    #[test]
    fn a_reset_stage_waits_for_its_first_output_and_a_restarted_camera_is_followed() {
        let mut d = set();
        for seq in 0..10 {
            frame(&mut d, seq, &[]);
        }
        d.reset(1);
        for seq in 10..20 {
            frame(&mut d, seq, &[1]);
        }
        assert!(
            d.stalled().is_empty(),
            "no output since the reset: not armed"
        );
        // the cameras restart from seq 0: the stages follow, nothing is stalled
        let mut d = set();
        for seq in 0..50 {
            frame(&mut d, seq, &[]);
        }
        for seq in 0..10 {
            frame(&mut d, seq, &[]);
            assert!(d.stalled().is_empty(), "seq {seq} after the restart");
        }
    }
}
