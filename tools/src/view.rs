//! `dualcam view probe [ADDR]`: connects to a live view (`dualcam up --view`) as a Foxglove
//! WebSocket client would ([`dualcam_client::view`]), subscribes to every channel it
//! advertises, and reports each channel's schema, message count, rate and size, and whether
//! its messages decode.

use std::time::Duration;

use clap::{Args, Subcommand};
use dualcam_client::run::RunArg;
use dualcam_client::view::{Client, run_address};

/// Arguments of `dualcam view`.
#[derive(Debug, Args)]
pub struct ViewArgs {
    #[command(subcommand)]
    pub cmd: ViewCmd,
}

/// What to do with a live view.
#[derive(Debug, Subcommand)]
pub enum ViewCmd {
    /// Connect, subscribe to every channel and report schemas, rates and sizes.
    Probe(ProbeArgs),
}

/// `dualcam view probe`.
#[derive(Debug, Args)]
pub struct ProbeArgs {
    /// host:port of the view (default: the one the run's `viewer.json` names).
    pub addr: Option<String>,
    /// How long to count messages, s.
    #[arg(long, default_value_t = 3.0, value_parser = dualcam_runtime::args::finite_in(0.2, 3600.0))]
    pub seconds: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub run: RunArg,
}

/// Runs `dualcam view`.
pub fn run(a: ViewArgs) -> anyhow::Result<()> {
    match a.cmd {
        ViewCmd::Probe(p) => probe(p),
    }
}

fn probe(a: ProbeArgs) -> anyhow::Result<()> {
    let addr = match a.addr {
        Some(s) => s,
        None => run_address(&a.run)?,
    };
    let mut c = Client::connect(&addr, Duration::from_secs(5))?;
    c.subscribe_all()?;
    c.count_for(Duration::from_secs_f64(a.seconds))?;
    let r = c.report().clone();
    c.close();
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!(
        "{} ({}, {}): {} channels over {:.1} s",
        r.address,
        r.server,
        r.subprotocol,
        r.channels.len(),
        r.seconds
    );
    println!(
        "{:<28} {:<9} {:<34} {:>7} {:>8} {:>10} {:>5}  image",
        "topic", "encoding", "schema", "msgs", "Hz", "kB/s", "bad"
    );
    for ch in r.channels.values() {
        println!(
            "{:<28} {:<9} {:<34} {:>7} {:>8.1} {:>10.1} {:>5}  {}",
            ch.topic,
            ch.encoding,
            ch.schema_name,
            ch.messages,
            ch.hz,
            ch.bytes as f64 / 1e3 / r.seconds.max(1e-9),
            ch.undecodable,
            ch.image.as_deref().unwrap_or("")
        );
    }
    Ok(())
}
