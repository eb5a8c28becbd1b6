//! `dualcam up [MANIFEST]`: starts the service set of a manifest (default `deploy/sim.toml`),
//! prints a status line a second, and at the end (Ctrl-C, SIGTERM, `--duration`, or a
//! service out of restarts) a summary: tracking error against the truth, frames dropped,
//! deadline misses, latency percentiles, and where the run directory is. `--dry-run` checks
//! the manifest and prints the start order without starting anything.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use clap::Args;
use dualcam_runtime::PortDecl;
use dualcam_supervisor::run::{UpOptions, up};
use dualcam_supervisor::{graph, manifest};

/// Arguments of `dualcam up`.
#[derive(Debug, Args)]
pub struct UpArgs {
    /// The manifest.
    #[arg(default_value = "deploy/sim.toml")]
    pub manifest: PathBuf,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long, value_parser = dualcam_runtime::args::parse_seconds)]
    pub duration: Option<f64>,
    /// Check the manifest and print the plan; start nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Parent of the run directories.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
}

/// The process graph of a manifest: every service's ports as its binary declares them for
/// the manifest's arguments (`--ports`, which opens nothing), checked. A service whose
/// arguments its binary refuses is an error here too, before anything starts.
pub fn process_graph(
    m: &manifest::Manifest,
    workdir: &std::path::Path,
) -> anyhow::Result<(graph::Graph, Vec<graph::Node>)> {
    let mut nodes = Vec::new();
    let mut errors = Vec::new();
    for s in &m.services {
        let out = std::process::Command::new(&s.binary)
            .args(&s.spec.args)
            .arg("--ports")
            .current_dir(workdir)
            .stdin(std::process::Stdio::null())
            .output();
        let out = match out {
            Ok(o) => o,
            Err(e) => {
                errors.push(format!(
                    "{}: cannot run {}: {e}",
                    s.spec.name,
                    s.binary.display()
                ));
                continue;
            }
        };
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            errors.push(format!(
                "{}: {} refuses its arguments: {}",
                s.spec.name,
                s.binary.display(),
                err.trim()
            ));
            continue;
        }
        let text = String::from_utf8_lossy(&out.stdout);
        match serde_json::from_str::<Vec<PortDecl>>(text.trim()) {
            Ok(ports) => nodes.push(graph::Node {
                service: s.spec.name.clone(),
                ports,
                observer: false,
            }),
            Err(e) => errors.push(format!(
                "{}: {} does not declare its ports (`--ports` printed {:?}: {e}); is it a dualcam service?",
                s.spec.name,
                s.binary.display(),
                text.trim()
            )),
        }
    }
    if errors.is_empty() {
        match graph::check(&nodes) {
            Ok(g) => return Ok((g, nodes)),
            Err(e) => errors.extend(e),
        }
    }
    bail!(
        "the set of {} is miswired:\n  {}\n(paths in a manifest's args are relative to the directory dualcam up runs in, {})",
        m.path.display(),
        errors.join("\n  "),
        workdir.display()
    )
}

/// Runs `dualcam up`.
pub fn run(a: UpArgs) -> anyhow::Result<()> {
    let bin = manifest::binary_dir()
        .ok_or_else(|| anyhow::anyhow!("cannot locate the dualcam executable"))?;
    let m = manifest::load(&a.manifest, &bin).map_err(anyhow::Error::msg)?;
    if a.dry_run {
        let (graph, _) = process_graph(&m, &std::env::current_dir()?)?;
        println!(
            "manifest {} is valid; deployment {:?}; start order:",
            a.manifest.display(),
            m.deployment.name
        );
        for (i, s) in m.services.iter().enumerate() {
            println!(
                "{:>2}. {:<18} {} {}  (core {}, priority {}, restart {:?} ×{}, heartbeat {} ms)",
                i + 1,
                s.spec.name,
                s.binary.display(),
                s.spec.args.join(" "),
                s.spec.core.map_or("-".into(), |c| c.to_string()),
                s.spec.priority.map_or("-".into(), |p| p.to_string()),
                s.spec.restart,
                s.spec.max_restarts,
                s.deadline_ms
            );
        }
        println!("process graph (topic, message, publishers -> subscribers):");
        print!("{}", graph.describe());
        return Ok(());
    }
    let duration = match a.duration {
        Some(d) if d.is_finite() && d > 0.0 => Some(Duration::from_secs_f64(d)),
        Some(d) => bail!("--duration {d}: a positive number of seconds"),
        None => None,
    };
    let opt = UpOptions {
        duration,
        runs: a.runs.clone(),
        workdir: std::env::current_dir()?,
        status_lines: true,
    };
    let s = up(&m, &opt)?;
    println!("--- summary ---");
    println!("ran {:.1} s, stopped by {}", s.seconds, s.stopped_by);
    if let Some(q) = &s.cpu_dma_latency {
        match &q.error {
            None => println!("cpu wake-up latency held at {} µs", q.requested_us),
            Some(e) => println!("cpu wake-up latency NOT held: {e}"),
        }
    }
    if let Some(ms) = s.set_ready_ms {
        println!("every service up {ms:.0} ms after the start");
    }
    for r in &s.services {
        println!(
            "{:<18} ready {} restarts {} hangs {} core {} priority {} cycles {} produced {} dropped {} misses {}",
            r.name,
            r.ready_ms.map_or("-".into(), |ms| format!("{ms:.0} ms")),
            r.restarts,
            r.hangs,
            r.core_applied,
            r.priority_applied,
            r.cycles,
            r.produced,
            r.dropped,
            r.deadline_misses
        );
    }
    println!(
        "tracking error against the truth: mean {:.2} cm, max {:.2} cm over {} poses",
        s.tracking_error_cm_mean, s.tracking_error_cm_max, s.poses_compared
    );
    println!(
        "frames dropped {}, deadline misses {}",
        s.frames_dropped, s.deadline_misses
    );
    for (stage, p) in &s.latency_us {
        println!(
            "latency {stage:<24} p50 {:>8.1} µs  p99 {:>8.1} µs  max {:>8.1} µs  ({} samples)",
            p.p50, p.p99, p.max, p.count
        );
    }
    println!("run directory: {}", s.run_dir.display());
    if let Some(f) = s.failed {
        bail!("{f}");
    }
    Ok(())
}
