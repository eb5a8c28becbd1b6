//! `dualcam status`, `dualcam restart NAME`, `dualcam stop`: the supervisor's control service
//! of a running `dualcam up` ([`dualcam_client::run`]), found through its run directory
//! (`<runs>/latest`, or `--run DIR`).

use anyhow::bail;
use clap::Args;
use dualcam_client::run::{RunArg, ask};
use dualcam_ipc::{SupervisorOp, name_str, text_str};

/// `dualcam restart`.
#[derive(Debug, Args)]
pub struct RestartArgs {
    /// The service (its manifest name).
    pub name: String,
    #[command(flatten)]
    pub run: RunArg,
}

/// `dualcam status`.
pub fn status(run: RunArg) -> anyhow::Result<()> {
    let r = ask(&run, SupervisorOp::Status, "")?;
    println!(
        "{}; end-to-end last second p50 {:.0} µs, p99 {:.0} µs",
        text_str(&r.message),
        r.e2e_p50_us,
        r.e2e_p99_us
    );
    let rows = &r.services[..(r.count as usize).min(r.services.len())];
    // a split set's part names each service's host
    let hosts = rows.iter().any(|s| s.host[0] != 0);
    let host = |s: &dualcam_ipc::ServiceStatus| {
        if hosts {
            format!("{:<9} ", name_str(&s.host))
        } else {
            String::new()
        }
    };
    println!(
        "{}{:<18} {:>7} {:>4} {:<11} {:>8} {:>5} {:>8} {:>8} {:>7} {:>7} {:>8}  standby",
        if hosts { "host      " } else { "" },
        "service",
        "pid",
        "gen",
        "state",
        "restarts",
        "core",
        "priority",
        "loop Hz",
        "misses",
        "dropped",
        "promoted"
    );
    for s in rows {
        println!(
            "{}{:<18} {:>7} {:>4} {:<11} {:>8} {:>5} {:>8} {:>8.1} {:>7} {:>7} {:>8}  {}",
            host(s),
            name_str(&s.name),
            s.pid,
            if s.generation == 0 {
                "-".to_string()
            } else {
                s.generation.to_string()
            },
            s.state_word(),
            s.restarts,
            if s.core_applied < 0 {
                "-".to_string()
            } else {
                s.core_applied.to_string()
            },
            s.priority_applied,
            s.loop_hz,
            s.deadline_misses,
            s.dropped,
            s.promotions,
            s.standby_words()
        );
    }
    Ok(())
}

/// `dualcam restart NAME`.
pub fn restart(a: RestartArgs) -> anyhow::Result<()> {
    let r = ask(&a.run, SupervisorOp::Restart, &a.name)?;
    if r.ok != 1 {
        bail!("{}", text_str(&r.message));
    }
    println!("{}", text_str(&r.message));
    Ok(())
}

/// `dualcam stop`.
pub fn stop(run: RunArg) -> anyhow::Result<()> {
    let r = ask(&run, SupervisorOp::Stop, "")?;
    println!("{}", text_str(&r.message));
    Ok(())
}
