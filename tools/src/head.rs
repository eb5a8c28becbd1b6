//! `dualcam head`: point a running set's pan/tilt head by hand (`head/command`), and show
//! where it is (`head/state`). A command to a following head (`dualcam-head --follow`) holds
//! the follower off for its `--manual-hold-s`.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use dualcam_ipc::{HeadCommand, HeadState, names};
use dualcam_runtime::{Qos, open_publisher, open_subscriber};
use iceoryx2::prelude::*;

use dualcam_client::run::{RunArg, run_info};

/// Arguments of `dualcam head`.
#[derive(Debug, Args)]
pub struct HeadArgs {
    #[command(flatten)]
    pub run: RunArg,
    #[command(subcommand)]
    pub op: HeadOp,
}

/// What to tell the head.
#[derive(Debug, Subcommand)]
pub enum HeadOp {
    /// Print the head's newest measured position as JSON.
    State,
    /// Go to pan and tilt, degrees (at full speed).
    Goto {
        #[arg(long, allow_hyphen_values = true, value_parser = dualcam_runtime::args::finite_in(-180.0, 180.0))]
        pan: f64,
        #[arg(long, allow_hyphen_values = true, value_parser = dualcam_runtime::args::finite_in(-90.0, 90.0))]
        tilt: f64,
    },
    /// Turn at these rates, °/s (signed), until the next command.
    Drive {
        #[arg(long, allow_hyphen_values = true, value_parser = dualcam_runtime::args::finite_in(-1000.0, 1000.0))]
        pan: f64,
        #[arg(long, allow_hyphen_values = true, value_parser = dualcam_runtime::args::finite_in(-1000.0, 1000.0))]
        tilt: f64,
    },
    /// Stop turning.
    Stop,
}

/// Runs `dualcam head`.
pub fn run(a: HeadArgs) -> anyhow::Result<()> {
    let info = run_info(&a.run)?;
    info.require_running()?;
    let r = talk(&a, &info);
    // the node is gone: what it made of a world whose set stopped meanwhile goes too
    info.tidy_after();
    r
}

fn talk(a: &HeadArgs, info: &dualcam_client::run::RunInfo) -> anyhow::Result<()> {
    let node = NodeBuilder::new()
        .config(&info.ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("creating an iceoryx2 node: {e:?}"))?;
    let d = &info.ipc.deployment;
    let state = open_subscriber::<HeadState>(&node, d, names::HEAD_STATE, Qos::STREAM, None)
        .with_context(|| {
            format!(
                "the run {} has no head/state: does its manifest run dualcam-head?",
                info.dir.display()
            )
        })?;
    let command = match a.op {
        HeadOp::State => None,
        HeadOp::Goto { pan, tilt } => Some((0, pan, tilt)),
        HeadOp::Drive { pan, tilt } => Some((1, pan, tilt)),
        HeadOp::Stop => Some((1, 0.0, 0.0)),
    };
    // kept until the head has answered: a sample goes with its publisher
    let mut _publisher = None;
    if let Some((mode, pan, tilt)) = command {
        let p = open_publisher::<HeadCommand>(&node, d, names::HEAD_COMMAND, Qos::LATEST)
            .context("opening head/command")?;
        p.send_copy(HeadCommand {
            stamp_ns: dualcam_runtime::now_ns(),
            mode,
            pan,
            tilt,
        })?;
        _publisher = Some(p);
    }
    // the newest position the head reports within 2 s (after the command, if one was sent)
    let start = Instant::now();
    let mut newest = None;
    while start.elapsed() < Duration::from_secs(2) {
        state.drain(|s| newest = Some(*s));
        if newest.is_some() && command.is_none() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    match newest {
        Some(s) => {
            println!("{}", serde_json::to_string(&s)?);
            Ok(())
        }
        None => bail!(
            "the head of {} reported no position within 2 s (is dualcam-head running and its port answering?)",
            info.dir.display()
        ),
    }
}
