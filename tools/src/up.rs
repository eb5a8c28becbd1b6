//! `dualcam up [MANIFEST]`: starts the service set of a manifest (default `deploy/sim.toml`),
//! prints a status line a second, and at the end (Ctrl-C, SIGTERM, `--duration`, or a
//! service out of restarts) a summary: tracking error against the truth, frames dropped,
//! deadline misses, latency percentiles, and where the run directory is. `--dry-run` checks
//! the manifest and prints the start order without starting anything.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use dualcam_client::set::{process_graph, with_recorder, with_viewer};
use dualcam_record::policy::{Compress, FramePolicy};
use dualcam_supervisor::manifest;
use dualcam_supervisor::run::{UpOptions, up};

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
    #[command(flatten)]
    pub record: RecordArgs,
    /// Serve the set live to Foxglove over its WebSocket protocol at ADDR (host:port;
    /// default 127.0.0.1:8765; port 0 picks a free one, which `viewer.json` in the run
    /// directory names).
    #[arg(long, num_args = 0..=1, default_missing_value = DEFAULT_VIEW, value_name = "ADDR", value_parser = parse_view)]
    pub view: Option<(String, u16)>,
    /// Start this host's part of a set split across hosts (the manifest's `host =`).
    #[arg(long, value_name = "NAME")]
    pub host: Option<String>,
    /// Watch the set in `dualcam top` (the set runs as a child; leaving top stops it, and
    /// the summary follows).
    #[arg(long, conflicts_with = "dry_run")]
    pub top: bool,
}

/// Where `--view` serves when given no address.
pub const DEFAULT_VIEW: &str = "127.0.0.1:8765";

/// `host:port` of `--view`.
pub fn parse_view(s: &str) -> Result<(String, u16), String> {
    let (host, port) = s.rsplit_once(':').ok_or_else(|| {
        format!("{s:?}: give host:port, e.g. {DEFAULT_VIEW} (port 0 picks a free one)")
    })?;
    let port = port
        .parse::<u16>()
        .map_err(|_| format!("{s:?}: the port {port:?} is not a number from 0 to 65535"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(format!(
            "{s:?}: no host (127.0.0.1 serves this machine alone)"
        ));
    }
    Ok((host.to_string(), port))
}

/// The summary's latency lines: one per stage that has samples; when none has, why.
fn latency_lines(
    latency: &std::collections::BTreeMap<String, dualcam_runtime::latency::Percentiles>,
    remote: bool,
) -> Vec<String> {
    let lines: Vec<String> = latency
        .iter()
        .filter(|(_, p)| p.count > 0)
        .map(|(stage, p)| {
            format!(
                "latency {stage:<24} p50 {:>8.1} µs  p99 {:>8.1} µs  max {:>8.1} µs  ({} samples)",
                p.p50, p.p99, p.max, p.count
            )
        })
        .collect();
    if !lines.is_empty() {
        lines
    } else if remote {
        vec![
            "latency: none here (the loop's commands are transmitted on another host, whose summary has it)"
                .into(),
        ]
    } else {
        vec!["latency: no command was transmitted, so no sample".into()]
    }
}

/// Recording a run (`--record`, or the manifest's `[record]`), or a flight recorder's ring
/// (`--ring`).
#[derive(Debug, Clone, Args)]
pub struct RecordArgs {
    /// Record every topic of the run to `recording.mcap` in its run directory.
    #[arg(long, conflicts_with = "ring")]
    pub record: bool,
    /// A flight recorder's ring instead: the last SECONDS of every topic kept in memory,
    /// written as `ring-NNN-<trigger>.mcap` (with as many seconds after) when a restart, a
    /// hang, a stall, a promotion, an aborted swap or the failsafe happens, or on `dualcam
    /// record save`; each file listed in events.log.
    #[arg(long, value_name = "SECONDS", value_parser = dualcam_runtime::args::finite_in(1.0, 600.0))]
    pub ring: Option<f64>,
    /// With --record or --ring: which frames' images to keep: all, every:N, none (headers
    /// always; the ring's default every:3).
    #[arg(long)]
    pub frames: Option<FramePolicy>,
    /// With --record or --ring: chunk compression.
    #[arg(long, value_enum)]
    pub compress: Option<Compress>,
}

impl RecordArgs {
    /// Refuses --frames or --compress without a recording to apply them to.
    pub fn check(&self, m: &manifest::Manifest) -> anyhow::Result<()> {
        let recording = self.record || self.ring.is_some() || m.record.is_some();
        if !recording && (self.frames.is_some() || self.compress.is_some()) {
            bail!(
                "--frames and --compress apply to a recording: add --record (or --ring SECONDS), or a [record] section to the manifest"
            );
        }
        Ok(())
    }

    /// The recording asked for: the flags over the manifest's `[record]` (the ring's own
    /// defaults with --ring).
    pub fn wanted(&self, m: &manifest::Manifest) -> Option<manifest::Record> {
        let ring = self.ring.map(|_| manifest::Record {
            frames: FramePolicy::Every(3),
            compress: Compress::Lz4,
        });
        let base = ring
            .or(m.record)
            .or(self.record.then_some(manifest::Record {
                frames: FramePolicy::All,
                compress: Compress::Zstd,
            }))?;
        Some(manifest::Record {
            frames: self.frames.unwrap_or(base.frames),
            compress: self.compress.unwrap_or(base.compress),
        })
    }
}

/// Runs `dualcam up`.
pub fn run(a: UpArgs) -> anyhow::Result<()> {
    if a.top {
        return with_top(&a);
    }
    let bin = manifest::binary_dir()
        .ok_or_else(|| anyhow::anyhow!("cannot locate the dualcam executable"))?;
    let mut m = manifest::load(&a.manifest, &bin).and_then(|m| m.part(a.host.as_deref()))?;
    let workdir = std::env::current_dir()?;
    a.record.check(&m)?;
    let rec = a.record.wanted(&m);
    let ring: Vec<String> = a
        .record
        .ring
        .map(|s| vec!["--ring".into(), s.to_string()])
        .unwrap_or_default();
    with_recorder(&mut m, rec, &ring, &workdir, &bin)?;
    with_viewer(&mut m, a.view.as_ref(), &workdir, &bin)?;
    if a.dry_run {
        let (graph, _) = process_graph(&m, &workdir)?;
        println!(
            "manifest {} is valid; deployment {:?}; start order:",
            a.manifest.display(),
            m.deployment.name
        );
        if let Some(h) = &m.host {
            println!(
                "host {h}'s part: {} of {} services (the others run on {})",
                m.services.len(),
                m.services.len() + m.remote.len(),
                m.hosts()
                    .into_iter()
                    .filter(|x| x != h)
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        for (i, s) in m.services.iter().enumerate() {
            println!(
                "{:>2}. {:<18} {} {}  (core {}, priority {}, restart {:?} ×{}, heartbeat {} ms)",
                i + 1,
                s.spec.name,
                s.program(),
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
        workdir,
        status_lines: true,
    };
    if let Some((host, port)) = &a.view {
        if *port == 0 {
            println!(
                "live view: on a free port of {host}, named in the run directory's viewer.json (dualcam view probe finds it)"
            );
        } else {
            println!(
                "live view: ws://{host}:{port} (in Foxglove: Open connection → Foxglove WebSocket; layout deploy/foxglove/dualcam-layout.json)"
            );
        }
    }
    let s = up(&m, &opt)?;
    let recorded = m.services.iter().any(|s| s.spec.name == manifest::RECORDER);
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
    if s.poses_compared > 0 {
        println!(
            "tracking error against the truth: mean {:.2} cm, max {:.2} cm over {} poses",
            s.tracking_error_cm_mean, s.tracking_error_cm_max, s.poses_compared
        );
    } else {
        println!("tracking error against the truth: no pose was compared (no truth, or no pose)");
    }
    println!(
        "frames dropped {}, deadline misses {}",
        s.frames_dropped, s.deadline_misses
    );
    for l in latency_lines(&s.latency_us, !m.remote.is_empty()) {
        println!("{l}");
    }
    for b in m
        .services
        .iter()
        .filter(|x| x.spec.binary == "dualcam-bridge")
    {
        print_link(
            &b.spec.name,
            &s.run_dir.join("logs").join(format!("{}.log", b.spec.name)),
        );
    }
    if recorded && s.run_dir.join("ring.json").is_file() {
        print_ring(&s.run_dir);
    } else if recorded {
        print_recording(&s.run_dir.join("recording.mcap"));
    }
    println!("run directory: {}", s.run_dir.display());
    if let Some(f) = s.failed {
        bail!("{f}");
    }
    Ok(())
}

/// What the ring of a run wrote.
fn print_ring(dir: &std::path::Path) {
    let text = std::fs::read_to_string(dir.join("ring.json")).unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let r = &v["ring"];
    let saves = r["saves"].as_array().cloned().unwrap_or_default();
    println!(
        "ring: {:.0} s before and {:.0} s after each trigger, {:.0} MB held at most; {} file(s) written",
        r["span_s"].as_f64().unwrap_or(0.0),
        r["after_s"].as_f64().unwrap_or(0.0),
        r["held_max_mb"].as_f64().unwrap_or(0.0),
        saves.len()
    );
    for f in &saves {
        println!(
            "  {} ({}, {} messages, {:.1} MB)",
            f["file"].as_str().unwrap_or("?"),
            f["trigger"].as_str().unwrap_or("?"),
            f["messages"],
            f["bytes"].as_f64().unwrap_or(0.0) / 1e6
        );
    }
    for e in r["errors"].as_array().into_iter().flatten() {
        println!("  a save failed: {e}");
    }
}

/// The recorder's summary of a run, in a few lines.
pub fn print_recording(file: &std::path::Path) {
    let beside = dualcam_record::service::summary_path(file);
    let Ok(text) = std::fs::read_to_string(&beside) else {
        println!(
            "recording: no summary at {} (the recorder did not finish; dualcam inspect {} says what is readable)",
            beside.display(),
            file.display()
        );
        return;
    };
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    println!(
        "recording {}: {:.1} MB, {:.2} MB/s, frames {}, compress {}, missed {}",
        file.display(),
        v["bytes"].as_f64().unwrap_or(0.0) / 1e6,
        v["mb_per_s"].as_f64().unwrap_or(0.0),
        v["frames"].as_str().unwrap_or("?"),
        v["compress"].as_str().unwrap_or("?"),
        v["missed_total"].as_u64().unwrap_or(0)
    );
    if let Some(topics) = v["topics"].as_object() {
        for (t, c) in topics {
            if c["missed"].as_u64().unwrap_or(0) > 0 || c["images_missed"].as_u64().unwrap_or(0) > 0
            {
                println!(
                    "  {t}: recorded {} missed {} (queue full {}, seq gaps {}), images missed {}",
                    c["recorded"], c["missed"], c["queue_full"], c["seq_gaps"], c["images_missed"]
                );
            }
        }
    }
}

/// `dualcam up --top`: the same `dualcam up` as a child (its output to a file), `dualcam
/// top` on the terminal once its run exists, then the set stopped and its summary printed.
fn with_top(a: &UpArgs) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("locating the dualcam executable")?;
    let args: Vec<std::ffi::OsString> = std::env::args_os()
        .skip(1)
        .filter(|x| x != "--top")
        .collect();
    std::fs::create_dir_all(&a.runs).with_context(|| format!("creating {}", a.runs.display()))?;
    let out_path = a.runs.join(format!(".up-{}.out", std::process::id()));
    let out = std::fs::File::create(&out_path)
        .with_context(|| format!("creating {}", out_path.display()))?;
    let mut child = std::process::Command::new(&exe)
        .args(&args)
        .stdin(std::process::Stdio::null())
        .stdout(out.try_clone()?)
        .stderr(out)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid = child.id();
    // the run is the one whose ipc.json names the child as its supervisor
    let dir = dualcam_client::run::wait_for_run_of(&a.runs, pid, Duration::from_secs(60), || {
        child.try_wait().map_or(true, |s| s.is_some())
    })
    .map(|info| info.dir);
    let run = dir.as_ref().map(|d| dualcam_client::run::RunArg {
        run: Some(d.clone()),
        runs: a.runs.clone(),
    });
    let watched = match &run {
        Some(r) => crate::top::run(crate::top::TopArgs {
            refresh_ms: 500,
            run: dualcam_client::run::RunArg {
                run: r.run.clone(),
                runs: r.runs.clone(),
            },
        }),
        None => Ok(()),
    };
    if child.try_wait()?.is_none() {
        let stopped = run.as_ref().is_some_and(|r| {
            dualcam_client::run::ask(r, dualcam_ipc::SupervisorOp::Stop, "").is_ok()
        });
        if !stopped {
            // SAFETY: kill takes plain integers; the pid is our child's, not yet reaped.
            unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
        }
    }
    let status = child.wait()?;
    let text = std::fs::read_to_string(&out_path).unwrap_or_default();
    let _ = std::fs::remove_file(&out_path);
    // the status lines were for a terminal top replaced: the summary, or everything on failure
    match text.find("--- summary ---") {
        Some(i) => print!("{}", &text[i..]),
        None => print!("{text}"),
    }
    watched?;
    if !status.success() {
        bail!("dualcam up ended with {status}");
    }
    Ok(())
}

/// A bridge's link in the summary: its transport, who connected, what was refused (from
/// the summary line at the end of its log).
fn print_link(name: &str, log: &std::path::Path) {
    let j = dualcam_client::run::last_json_line(log);
    let sec = &j["security"];
    let Some(transport) = sec["transport"].as_str() else {
        println!("link {name:<13} no summary in {}", log.display());
        return;
    };
    let n = |v: &serde_json::Value| -> u64 {
        v.as_object()
            .map_or(0, |o| o.values().filter_map(|x| x.as_u64()).sum())
    };
    println!(
        "link {name:<13} {transport}; peer {} (expected {}); refused: {} connections, {} of other names, {} access-control drops, {} samples",
        sec["peer_identities"]
            .as_array()
            .map(|a| a
                .iter()
                .filter_map(|v| v.as_str())
                .collect::<Vec<_>>()
                .join(", "))
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| "unnamed".into()),
        sec["peer_expected"].as_str().unwrap_or("?"),
        n(&sec["refused_connections"]),
        sec["wrong_identity"].as_u64().unwrap_or(0),
        n(&sec["acl_dropped"]),
        n(&sec["refused_samples"]),
    );
}

#[cfg(test)]
mod summary_tests {
    use dualcam_runtime::latency::Percentiles;

    use super::latency_lines;

    #[test]
    fn stages_without_samples_print_no_line_and_none_at_all_says_why() {
        let p = |count| Percentiles {
            count,
            p50: 10.0,
            ..Percentiles::default()
        };
        let m: std::collections::BTreeMap<String, Percentiles> = [
            ("end-to-end".to_string(), p(5)),
            ("tracked".to_string(), p(0)),
        ]
        .into();
        let l = latency_lines(&m, false);
        assert_eq!(l.len(), 1, "{l:?}");
        assert!(
            l[0].starts_with("latency end-to-end") && l[0].ends_with("(5 samples)"),
            "{l:?}"
        );
        let none: std::collections::BTreeMap<String, Percentiles> =
            [("end-to-end".to_string(), p(0))].into();
        assert_eq!(
            latency_lines(&none, false),
            ["latency: no command was transmitted, so no sample"]
        );
        assert!(latency_lines(&none, true)[0].contains("another host"));
    }
}
