//! `dualcam-head`: the pan/tilt head as a service of the set. It drives the head through
//! its [`Driver`] (a serial port, or with `--sim` the simulated EVI-D30 on a pty, driven by
//! the same driver), follows `head/command`, and publishes every measured position on
//! `head/state`, stamped on CLOCK_MONOTONIC at the instant the encoders were read.
//!
//! With `--follow` it is also the head controller: each ground blob list gives the central
//! blob's place (blob 1, around the on-board lens), and [`Follow`] turns it into pan and tilt
//! rates toward the image centre; a drive is sent only when its speed codes change (the
//! 9600-baud line carries little more than the position inquiries otherwise). A command on
//! `head/command` takes over from the follower for `--manual-hold-s`. The summary gives the
//! tracking error: the central blob's distance from the image centre over the lists seen.
//!
//! The head is a process of its own, not a part of the ground camera: its serial line has
//! 200 ms timeouts and reconnects, which must never stall the camera's capture loop, and a
//! head that hangs or restarts must not cost a frame.

use std::time::Duration;

use dualcam_ipc::{BlobList, CameraId, HeadCommand, HeadState, names};
use dualcam_model::rig::RigArg;
use dualcam_runtime::args::finite_in;
use dualcam_runtime::stats::Spread;
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service};
use serde::Serialize;

use crate::driver::Driver;
use crate::pty::SimPort;
use crate::session::{Config, Note};
use crate::track::{Follow, Gains, Pinhole};
use crate::visca::{Command, Direction, Speed, evi_d30};

/// Arguments of `dualcam-head`.
#[derive(Debug, Clone, clap::Args)]
pub struct HeadArgs {
    /// The head's serial port (e.g. /dev/ttyUSB0); or --sim.
    #[arg(long, required_unless_present = "sim", conflicts_with = "sim")]
    pub port: Option<String>,
    /// Drive a simulated EVI-D30 on a pty instead (the same driver drives it).
    #[arg(long)]
    pub sim: bool,
    /// The camera's address on the VISCA chain.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=7))]
    pub address: u8,
    /// Follow the vehicle: keep its central blob near the ground image's centre.
    #[arg(long)]
    pub follow: bool,
    /// The rig (the ground camera's intrinsics, for --follow).
    #[command(flatten)]
    pub rig: RigArg,
    /// °/s of head rate per degree the blob is off the axis (0.1 to 20).
    #[arg(long, default_value_t = 3.0, value_parser = finite_in(0.1, 20.0))]
    pub gain: f64,
    /// A head/command takes over from --follow for this long, s (0 to 3600).
    #[arg(long, default_value_t = 3.0, value_parser = finite_in(0.0, 3600.0))]
    pub manual_hold_s: f64,
}

dualcam_runtime::ports! {
    /// The head's ports.
    pub struct HeadPorts(a: HeadArgs) {
        inputs HeadInput {
            /// Where to go.
            Command => command: HeadCommand = names::HEAD_COMMAND, Qos::LATEST;
            /// The ground camera's blobs (--follow).
            Blobs => blobs: BlobList = names::blobs(CameraId::Ground), Qos::STREAM,
                when a.follow;
        }
        outputs {
            /// Every measured position.
            state: HeadState = names::HEAD_STATE, Qos::STREAM;
        }
    }
}

/// What the head did, in its summary.
#[derive(Debug, Clone, Default, Serialize)]
pub struct HeadSummary {
    pub port: String,
    pub positions: u64,
    pub commands: u64,
    pub unanswered: u64,
    pub refused: u64,
    pub unexpected: u64,
    pub lost: u64,
    /// The last failure of the port, if it failed.
    pub port_error: Option<String>,
    /// Drives sent by the follower (a change of speed codes each).
    pub follow_drives: u64,
    /// The follower's tracking error (with --follow).
    pub tracking: Option<Tracking>,
}

/// The central blob's distance from the ground image's centre, px, over the lists seen.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Tracking {
    pub lists: u64,
    /// Lists without the central blob.
    pub missing: u64,
    /// Over every list with the blob.
    pub all: Spread,
    /// Over the lists taken with the head inside its travel (not within 0.5° of a limit,
    /// where no law can centre the blob).
    pub within_travel: Spread,
}

impl Tracking {
    /// The figures of `offsets` (px, and whether the head was at a limit) over `lists`.
    pub fn of(offsets: &[(f64, bool)], lists: u64) -> Self {
        Self {
            lists,
            missing: lists.saturating_sub(offsets.len() as u64),
            all: Spread::of(offsets.iter().map(|o| o.0).collect()),
            within_travel: Spread::of(offsets.iter().filter(|o| !o.1).map(|o| o.0).collect()),
        }
    }
}

/// The head process.
pub struct HeadService {
    driver: Driver,
    _sim: Option<SimPort>,
    /// CLOCK_MONOTONIC at the driver's time 0.
    mono0_ns: u64,
    /// The head controller (--follow), and the last drive it sent.
    follow: Option<Follow>,
    last_drive: Option<Command>,
    /// Until when (driver time, s) a manual command holds the follower off.
    manual_until: f64,
    manual_hold_s: f64,
    /// The central blob's offsets from the centre, px, and whether the head was at a limit
    /// (capped), and the lists followed.
    offsets: Vec<(f64, bool)>,
    /// The head's travel (the rig's), and its newest measured angles.
    travel: (f64, f64),
    angles: (f64, f64),
    lists: u64,
    s: HeadSummary,
}

/// Offsets kept for the tracking figures (an hour at 30 Hz).
const MAX_OFFSETS: usize = 108_000;

impl std::fmt::Debug for HeadService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HeadService")
            .field("driver", &self.driver)
            .finish_non_exhaustive()
    }
}

/// The VISCA command of a head command: absolute angles at full speed, or a drive at the
/// speed codes nearest the rates asked (a stop when both are below the slowest).
pub fn command_of(c: &HeadCommand) -> Option<Command> {
    if !(c.pan.is_finite() && c.tilt.is_finite()) {
        return None;
    }
    match c.mode {
        0 => Some(Command::Absolute(
            Speed::MAX,
            evi_d30::pan_units(c.pan),
            evi_d30::tilt_units(c.tilt),
        )),
        1 => {
            let code = |rate: f64, max_deg_s: f64, max_code: u8| -> u8 {
                (rate.abs() / max_deg_s * f64::from(max_code))
                    .round()
                    .clamp(0.0, f64::from(max_code)) as u8
            };
            let pc = code(
                c.pan,
                evi_d30::PAN_SPEED_MAX_DEG_S,
                crate::visca::PAN_SPEED_MAX,
            );
            let tc = code(
                c.tilt,
                evi_d30::TILT_SPEED_MAX_DEG_S,
                crate::visca::TILT_SPEED_MAX,
            );
            let d = match (
                (pc > 0).then_some(c.pan > 0.0),
                (tc > 0).then_some(c.tilt > 0.0),
            ) {
                (None, None) => Direction::Stop,
                (None, Some(true)) => Direction::Up,
                (None, Some(false)) => Direction::Down,
                (Some(false), None) => Direction::Left,
                (Some(true), None) => Direction::Right,
                (Some(false), Some(true)) => Direction::UpLeft,
                (Some(true), Some(true)) => Direction::UpRight,
                (Some(false), Some(false)) => Direction::DownLeft,
                (Some(true), Some(false)) => Direction::DownRight,
            };
            Some(Command::Drive(Speed::new(pc, tc), d))
        }
        _ => None,
    }
}

impl Service for HeadService {
    const BINARY: &'static str = "dualcam-head";
    const ABOUT: &'static str = "The ground camera's pan/tilt head (Sony VISCA, EVI-D30)";
    type Ports = HeadPorts;
    type Summary = HeadSummary;

    fn spec(_: &HeadArgs) -> ActorSpec {
        ActorSpec::new("head", "head")
    }

    fn start(a: &HeadArgs) -> anyhow::Result<Self> {
        let (path, sim) = if a.sim {
            let sim = SimPort::start()?;
            (sim.path().to_string(), Some(sim))
        } else {
            (a.port.clone().unwrap_or_default(), None)
        };
        let cfg = Config {
            address: a.address,
            ..Config::default()
        };
        let driver = Driver::new(&path, cfg);
        let mono0_ns = dualcam_runtime::now_ns().saturating_sub((driver.now() * 1e9) as u64);
        let rig = a.rig.get().rig;
        let mount = rig.head.unwrap_or(dualcam_model::head::HeadMount::EVI_D30);
        let follow = a.follow.then(|| {
            let k = rig.ground;
            Follow::new(
                Pinhole {
                    fx: k.fx,
                    fy: k.fy,
                    cx: k.cx,
                    cy: k.cy,
                },
                Gains {
                    per_s: a.gain,
                    ..Gains::default()
                },
            )
        });
        Ok(Self {
            driver,
            _sim: sim,
            mono0_ns,
            follow,
            last_drive: None,
            manual_until: f64::NEG_INFINITY,
            manual_hold_s: a.manual_hold_s,
            offsets: Vec::new(),
            travel: (mount.pan_limit_deg, mount.tilt_limit_deg),
            angles: (0.0, 0.0),
            lists: 0,
            s: HeadSummary {
                port: path,
                ..HeadSummary::default()
            },
        })
    }

    fn tick(&self) -> Option<Duration> {
        Some(Duration::from_millis(5))
    }

    fn handle(
        &mut self,
        event: Event<HeadInput>,
        p: &HeadPorts,
        ctx: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        match event {
            Event::Input(HeadInput::Command) => {
                if let Some(c) = p.command.latest() {
                    match command_of(&c) {
                        Some(cmd) => {
                            self.s.commands += 1;
                            self.driver.command(cmd);
                            self.last_drive = None;
                            self.manual_until = self.driver.now() + self.manual_hold_s;
                        }
                        None => ctx.dropped += 1,
                    }
                }
            }
            Event::Input(HeadInput::Blobs) => {
                let mut newest = None;
                if let Some(sub) = p.blobs.as_ref() {
                    sub.drain(|l| newest = Some(*l));
                }
                if let Some(l) = newest {
                    self.on_blobs(&l);
                }
            }
            Event::Tick => {
                for n in self.driver.step() {
                    match n {
                        Note::Position { at, pan, tilt } => {
                            self.angles = (pan, tilt);
                            let c = self.driver.session().counts;
                            p.state.send_copy(HeadState {
                                measured_ns: self.mono0_ns + (at.max(0.0) * 1e9) as u64,
                                pan_deg: pan,
                                tilt_deg: tilt,
                                link_up: 1,
                                replies: c.positions,
                                unanswered: c.unanswered,
                            })?;
                            ctx.produced += 1;
                        }
                        Note::Lost(why) => {
                            tracing::warn!("the head is lost: {why}");
                            // what it said before says nothing now
                            let c = self.driver.session().counts;
                            p.state.send_copy(HeadState {
                                measured_ns: dualcam_runtime::now_ns(),
                                link_up: 0,
                                replies: c.positions,
                                unanswered: c.unanswered,
                                ..HeadState::default()
                            })?;
                            self.last_drive = None;
                        }
                        Note::Ready => tracing::info!("the head answers"),
                        Note::Refused { request, error } => {
                            tracing::warn!("the head refused {request:02X?}: {error}")
                        }
                        Note::Unexpected(b) => tracing::debug!("a stray reply {b:02X?}"),
                        Note::Completed(_) => {}
                    }
                }
            }
            Event::Missed(_) => {}
        }
        Ok(Flow::Continue)
    }

    fn finish(mut self, _: Exit, _: &HeadPorts, _: &LoopCtx) -> anyhow::Result<HeadSummary> {
        let c = self.driver.session().counts;
        self.s.positions = c.positions;
        self.s.unanswered = c.unanswered;
        self.s.refused = c.refused;
        self.s.unexpected = c.unexpected;
        self.s.lost = c.lost;
        self.s.port_error = self.driver.port_error.clone();
        if self.follow.is_some() {
            self.s.tracking = Some(Tracking::of(&self.offsets, self.lists));
        }
        Ok(self.s)
    }
}

impl HeadService {
    /// One ground list: the follower's rates for its central blob, sent when they change.
    fn on_blobs(&mut self, l: &BlobList) {
        let Some(f) = self.follow.as_mut() else {
            return;
        };
        // blob 1 (class 0): the ring around the on-board lens, the vehicle's centre
        let blob = l
            .blobs()
            .iter()
            .find(|b| b.class == 0)
            .map(|b| (f64::from(b.u), f64::from(b.v)));
        self.lists += 1;
        if let Some((u, v)) = blob
            && self.offsets.len() < MAX_OFFSETS
        {
            let c = f.camera;
            let at_limit = self.angles.0.abs() > self.travel.0 - 0.5
                || self.angles.1.abs() > self.travel.1 - 0.5;
            self.offsets.push(((u - c.cx).hypot(v - c.cy), at_limit));
        }
        let now = self.driver.now();
        let Some(rates) = f.update(blob, now, dualcam_runtime::now_ns()) else {
            return;
        };
        if now < self.manual_until || !self.driver.ready() {
            return;
        }
        if let Some(cmd) = command_of(&rates)
            && self.last_drive != Some(cmd)
        {
            self.driver.command(cmd);
            self.last_drive = Some(cmd);
            self.s.follow_drives += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hc(mode: u8, pan: f64, tilt: f64) -> HeadCommand {
        HeadCommand {
            stamp_ns: 0,
            mode,
            pan,
            tilt,
        }
    }

    #[test]
    fn head_commands_become_visca() {
        assert_eq!(
            command_of(&hc(0, 45.0, -10.0)),
            Some(Command::Absolute(Speed::MAX, 396, -120))
        );
        assert_eq!(
            command_of(&hc(1, 80.0, 0.0)),
            Some(Command::Drive(Speed::new(0x18, 1), Direction::Right))
        );
        assert_eq!(
            command_of(&hc(1, -10.0, 25.0)),
            Some(Command::Drive(Speed::new(3, 10), Direction::UpLeft))
        );
        assert_eq!(
            command_of(&hc(1, 0.5, -0.5)),
            Some(Command::Drive(Speed::new(1, 1), Direction::Stop))
        );
        assert_eq!(command_of(&hc(0, f64::NAN, 0.0)), None);
        assert_eq!(command_of(&hc(7, 0.0, 0.0)), None);
    }
}
