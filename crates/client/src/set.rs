//! Making and starting a set from the client's side: the live view and the recorder added
//! to a manifest (what its process graph publishes), the graph itself (each binary's
//! declared ports), and a whole set run in this process around a piece of work
//! ([`in_process`], what the benchmarks and `dualcam chaos` do).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use dualcam_runtime::PortDecl;
use dualcam_supervisor::run::{UpOptions, up};
use dualcam_supervisor::{graph, manifest};

use crate::run::{RunArg, RunInfo, ask, wait_for_new_run_of};

/// Adds the live view to `m` when one is wanted: it shows the topics the set publishes.
pub fn with_viewer(
    m: &mut manifest::Manifest,
    view: Option<&(String, u16)>,
    workdir: &std::path::Path,
    bin: &std::path::Path,
) -> anyhow::Result<()> {
    let Some((host, port)) = view else {
        return Ok(());
    };
    let (graph, _) = process_graph(m, workdir)?;
    let topics: Vec<&str> = dualcam_viewer::TOPICS
        .iter()
        .copied()
        .filter(|t| {
            graph
                .topics
                .get(*t)
                .is_some_and(|i| !i.publishers.is_empty())
        })
        .collect();
    let args = vec![
        "--host".to_string(),
        host.clone(),
        "--port".into(),
        port.to_string(),
        "--topics".into(),
        topics.join(","),
    ];
    Ok(m.add_viewer(args, bin)?)
}

/// The arguments of a set's services that name files relative to `workdir`: what a
/// recording attaches, so that a replay runs on the same rig, tables and mission (an
/// absolute path is left as it is: a replay on this machine finds it there).
pub fn file_args(m: &manifest::Manifest, workdir: &std::path::Path) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for s in &m.services {
        for a in &s.spec.args {
            let p = workdir.join(a);
            if !a.starts_with('-')
                && std::path::Path::new(a).is_relative()
                && p.is_file()
                && !out.contains(a)
            {
                out.push(a.clone());
            }
        }
    }
    out
}

/// Adds the recorder to `m` when a recording is wanted: it subscribes the topics the set
/// publishes (from its process graph) and attaches the files its arguments name.
pub fn with_recorder(
    m: &mut manifest::Manifest,
    rec: Option<manifest::Record>,
    extra: &[String],
    workdir: &std::path::Path,
    bin: &std::path::Path,
) -> anyhow::Result<()> {
    let Some(rec) = rec else { return Ok(()) };
    let (graph, _) = process_graph(m, workdir)?;
    let topics: Vec<String> = graph
        .topics
        .iter()
        .filter(|(t, info)| {
            !info.publishers.is_empty() && dualcam_record::topics::info(t).is_some()
        })
        .map(|(t, _)| t.clone())
        .collect();
    let attach = file_args(m, workdir);
    Ok(m.add_recorder(&rec, &topics, &attach, extra, bin)?)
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
        let mut cmd = s.command();
        if let Some(d) = manifest::binary_dir() {
            cmd.env("DUALCAM_BIN_DIR", d);
        }
        let out = cmd
            .args(&s.spec.args)
            .arg("--ports")
            .current_dir(workdir)
            .stdin(std::process::Stdio::null())
            .output();
        let out = match out {
            Ok(o) => o,
            Err(e) => {
                errors.push(format!("{}: cannot run {}: {e}", s.spec.name, s.program()));
                continue;
            }
        };
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            errors.push(format!(
                "{}: {} refuses its arguments: {}",
                s.spec.name,
                s.program(),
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
                s.program(),
                text.trim()
            )),
        }
    }
    if errors.is_empty() {
        match graph::check_with(&nodes, m.host.is_some()) {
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

/// A set run by a supervisor in this process (a benchmark's): `m` is started in the
/// working directory with its run under `runs` (passing over `known`, earlier runs of this
/// process), `during` runs once the run is there (its control service open), and the set is
/// then stopped, whatever `during` returned, and its summary waited for. `duration` bounds
/// the set in case this process dies before it stops it. `what` names the command in a
/// failed stop's message. A failed set is an error.
pub fn in_process<T>(
    m: dualcam_supervisor::manifest::Manifest,
    runs: &std::path::Path,
    known: &[PathBuf],
    duration: Duration,
    what: &str,
    during: impl FnOnce(&RunInfo) -> anyhow::Result<T>,
) -> anyhow::Result<(T, RunInfo)> {
    let opt = UpOptions {
        duration: Some(duration),
        runs: runs.to_path_buf(),
        workdir: std::env::current_dir()?,
        status_lines: false,
    };
    let set = std::thread::spawn(move || up(&m, &opt));
    // the supervisor runs in this process: its run is the one that names this pid
    let found = wait_for_new_run_of(
        runs,
        std::process::id(),
        known,
        Duration::from_secs(60),
        || set.is_finished(),
    );
    let result = match &found {
        Some(info) => during(info),
        None => Err(anyhow::anyhow!(
            "no run appeared under {} within 60 s",
            runs.display()
        )),
    };
    // stop the set whatever happened, then wait for its summary
    if let Some(info) = &found {
        let run = RunArg {
            run: Some(info.dir.clone()),
            runs: runs.to_path_buf(),
        };
        if let Err(e) = ask(&run, dualcam_ipc::SupervisorOp::Stop, "") {
            eprintln!("{what}: stopping the set: {e:#}");
        }
    }
    let summary = set
        .join()
        .map_err(|_| anyhow::anyhow!("the supervisor thread panicked"))??;
    let out = result?;
    if let Some(f) = summary.failed {
        bail!("the set failed: {f}");
    }
    Ok((out, found.context("no run directory")?))
}
