//! `dualcam record save`: asks a running set's flight-recorder ring (`dualcam up --ring S`)
//! to write the seconds around now, and waits for the file.

use std::time::{Duration, Instant};

use anyhow::bail;
use clap::{Args, Subcommand};
use dualcam_supervisor::events::{Event, read_run};

use dualcam_client::run::{RunArg, run_info};

/// Arguments of `dualcam record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub run: RunArg,
    #[command(subcommand)]
    pub op: RecordOp,
}

/// What to ask the recorder.
#[derive(Debug, Subcommand)]
pub enum RecordOp {
    /// Write the ring now: the seconds before, and as many after (the file's name carries
    /// `--reason`).
    Save {
        /// Why (the file's trigger name).
        #[arg(long, default_value = "save")]
        reason: String,
        /// How long to wait for the file, s (the ring writes it its after-time later).
        #[arg(long, default_value_t = 120.0, value_parser = dualcam_runtime::args::finite_in(0.0, 3600.0))]
        wait: f64,
    },
}

/// Runs `dualcam record`.
pub fn run(a: RecordArgs) -> anyhow::Result<()> {
    let info = run_info(&a.run)?;
    info.require_running()?;
    let RecordOp::Save { reason, wait } = a.op;
    if !ring_running(&info.dir) {
        bail!(
            "the run {} has no flight-recorder ring: start the set with dualcam up --ring SECONDS",
            info.dir.display()
        );
    }
    let before = saves(&info.dir);
    let safe = dualcam_record::ring::safe_name(&reason);
    std::fs::write(
        info.dir.join(dualcam_record::service::SAVE_REQUEST),
        safe.as_bytes(),
    )?;
    println!("asked the ring of {} to save ({safe})", info.dir.display());
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs_f64(wait) {
        if let Some((file, trigger, messages)) = saves(&info.dir).into_iter().nth(before.len()) {
            if trigger == safe {
                println!("{file}: {messages} messages");
            } else {
                println!(
                    "{file}: {messages} messages (the save of {trigger}, pending when asked, took the request in)"
                );
            }
            return Ok(());
        }
        if !info.running() {
            bail!("the set stopped before the ring wrote its file");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if wait > 0.0 {
        bail!("no ring file within {wait:.0} s (the ring writes its after-time past the request)");
    }
    Ok(())
}

/// Whether the run's recorder runs with a ring (its command line says `--ring`).
fn ring_running(dir: &std::path::Path) -> bool {
    dualcam_supervisor::events::newest_pid(&read_run(dir), "recorder").is_some_and(|pid| {
        std::fs::read(format!("/proc/{pid}/cmdline"))
            .is_ok_and(|c| c.split(|b| *b == 0).any(|a| a == b"--ring"))
    })
}

/// The ring's files listed in the run's events, oldest first.
fn saves(dir: &std::path::Path) -> Vec<(String, String, u64)> {
    read_run(dir)
        .into_iter()
        .filter_map(|(_, e)| match e {
            Event::RingSaved {
                file,
                trigger,
                messages,
                ..
            } => Some((file, trigger, messages)),
            _ => None,
        })
        .collect()
}
