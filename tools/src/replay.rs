//! `dualcam replay RUN.mcap [--replace cameras|trackers|estimator] [--rate max|1]`: a set in
//! which the replaced services' topics come from the recording and the rest are the real
//! processes, itself recorded, then compared with the recording.
//!
//! The set is the recording's own manifest (an attachment) on its own files (the rig, the
//! colour tables, the mission, the transmitter's config: attachments too, written into the
//! replay's input directory at the relative paths the manifest names), without the services
//! the file stands in for (the replaced ones and those upstream, the plant among them), with
//! `dualcam-player` publishing the file and a recorder. The player's end ends the run.
//!
//! In lock-step (`--rate max`, the default) the replay is deterministic and must reproduce
//! the recorded blob lists, poses and commands bit for bit: any difference fails the command.
//! At the recorded pace (`--rate 1`) the set's own timing (the estimator's pairing timeout,
//! a stale on-board stream, the transmitter's watchdog) can differ from the recording's, so
//! the comparison is reported, not required.

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use dualcam_record::compare::{TopicComparison, compare};
use dualcam_record::player::{Rate, Replace};
use dualcam_record::policy::{Compress, FramePolicy};
use dualcam_record::read::{Message, Recording};
use dualcam_record::topics;
use dualcam_supervisor::manifest::{self, Restart, ServiceSpec};
use dualcam_supervisor::run::{UpOptions, up};

/// Arguments of `dualcam replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (`<run>/recording.mcap`).
    pub file: PathBuf,
    /// Which services the file stands in for (with everything upstream of them).
    #[arg(long, value_enum, default_value_t = Replace::Cameras)]
    pub replace: Replace,
    /// max: lock-step, deterministic; or a factor of the recorded pace (1 = as recorded).
    #[arg(long, default_value = "max")]
    pub rate: Rate,
    /// Parent of the run directories.
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Give up after this long, s (default: three times the recording's span plus 60 s).
    #[arg(long, value_parser = dualcam_runtime::args::parse_seconds)]
    pub timeout: Option<f64>,
}

/// What a replay found.
#[derive(Debug, serde::Serialize)]
pub struct ReplayReport {
    pub recording: PathBuf,
    pub replay: PathBuf,
    pub replace: Replace,
    pub rate: String,
    pub topics: Vec<TopicComparison>,
    pub bit_exact: bool,
    pub player: serde_json::Value,
}

/// A relative path that stays inside the directory it is joined to.
fn contained(name: &str) -> Option<PathBuf> {
    let p = Path::new(name);
    (!name.is_empty() && p.components().all(|c| matches!(c, Component::Normal(_))))
        .then(|| p.to_path_buf())
}

/// Writes the recording's attachments into `dir`: the manifest and the files it names.
fn unpack(rec: &Recording, dir: &Path) -> anyhow::Result<(String, Vec<String>)> {
    let extras = rec.extras();
    let manifest = extras.attachment("manifest.toml").with_context(|| {
        format!(
            "{}: no manifest.toml attachment; only a recording made by dualcam up --record can be replayed",
            rec.path.display()
        )
    })?;
    let text = String::from_utf8(manifest.to_vec())
        .with_context(|| format!("{}: its manifest is not UTF-8", rec.path.display()))?;
    let mut files = Vec::new();
    for (name, data) in &extras.attachments {
        if name == "manifest.toml" {
            continue;
        }
        let Some(rel) = contained(name) else {
            bail!(
                "{}: attachment {name:?} is not a relative path inside the set's directory; refusing to write it",
                rec.path.display()
            );
        };
        let p = dir.join(&rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        std::fs::write(&p, data).with_context(|| format!("writing {}", p.display()))?;
        files.push(name.clone());
    }
    Ok((text, files))
}

/// The exact messages of `topics` in a recording.
fn messages_of(
    rec: &Recording,
    wanted: &[&str],
) -> (BTreeMap<String, Vec<Message>>, Option<String>) {
    let mut out: BTreeMap<String, Vec<Message>> = BTreeMap::new();
    let channels: Vec<String> = wanted.iter().map(|t| topics::channel(t)).collect();
    let scan = rec.visit(|m| {
        if channels.contains(&m.channel)
            && let Some(t) = m.topic()
        {
            out.entry(t.to_string()).or_default().push(m);
        }
    });
    (out, scan.damage)
}

/// Runs `dualcam replay`.
pub fn run(a: ReplayArgs) -> anyhow::Result<()> {
    let file = std::fs::canonicalize(&a.file)
        .with_context(|| format!("{}: cannot open it", a.file.display()))?;
    let rec = Recording::open(&file)?;
    let bin = manifest::binary_dir()
        .ok_or_else(|| anyhow::anyhow!("cannot locate the dualcam executable"))?;
    std::fs::create_dir_all(&a.runs).with_context(|| format!("creating {}", a.runs.display()))?;
    let inputs = dualcam_runtime::cleanup::new_private_dir(&a.runs, "replay-inputs-")
        .with_context(|| {
            format!(
                "creating the replay's input directory in {}",
                a.runs.display()
            )
        })?;
    let result = replay(&a, &file, &rec, &bin, &inputs);
    let _ = std::fs::remove_dir_all(&inputs);
    let report = result?;
    let out = report
        .replay
        .parent()
        .unwrap_or(Path::new("."))
        .join("replay.json");
    std::fs::write(&out, serde_json::to_string_pretty(&report)?)?;
    println!(
        "replay of {} (--replace {} --rate {}):",
        report.recording.display(),
        report.replace.as_str(),
        report.rate
    );
    for c in &report.topics {
        println!(
            "  {:<14} recorded {:>5} replayed {:>5} compared {:>5} identical {:>5} missing {:>3} extra {:>3} after the end {:>2}  {}",
            c.topic,
            c.recorded,
            c.replayed,
            c.compared,
            c.identical,
            c.missing,
            c.extra,
            c.after_end,
            if c.exact() { "bit-exact" } else { "DIFFERS" }
        );
        if let Some(d) = &c.first_difference {
            println!(
                "      first difference: seq {} {}: recorded {} replayed {}",
                d.seq, d.field, d.recorded, d.replayed
            );
        }
    }
    println!(
        "player: {} steps, {} answered, {} timed out",
        report.player["steps"], report.player["answered"], report.player["timed_out"]
    );
    println!("replayed run recorded to {}", report.replay.display());
    println!("report: {}", out.display());
    if report.bit_exact {
        println!("the replay reproduces the recording bit for bit");
        return Ok(());
    }
    match a.rate {
        Rate::Max => bail!(
            "the lock-step replay does not reproduce the recording (see the differences above); the services are not deterministic on these inputs"
        ),
        Rate::Paced(_) => {
            println!(
                "at the recorded pace the set's timing (pairing timeouts, a stale stream, watchdogs) is its own, so differences can be timing; --rate max replays deterministically"
            );
            Ok(())
        }
    }
}

fn replay(
    a: &ReplayArgs,
    file: &Path,
    rec: &Recording,
    bin: &Path,
    inputs: &Path,
) -> anyhow::Result<ReplayReport> {
    let (text, _files) = unpack(rec, inputs)?;
    // the run directory is named after the manifest: replay-<time>-<pid>
    let mpath = inputs.join("replay.toml");
    std::fs::write(&mpath, &text)?;
    let mut m = manifest::parse(&mpath, &text, bin)?;
    let removed: Vec<String> = m
        .services
        .iter()
        .filter(|s| a.replace.replaced_binaries().iter().any(|b| s.runs(b)))
        .map(|s| s.spec.name.clone())
        .collect();
    if removed.is_empty() {
        bail!(
            "the recording's set has no service the file could stand in for with --replace {}",
            a.replace.as_str()
        );
    }
    // the robot's odometry reaches the estimator beside the blobs, as the IMU does: the
    // player does not interleave it, so only the poses replay a robot's set
    if a.replace != Replace::Estimator && m.services.iter().any(|s| s.runs("dualcam-robot")) {
        bail!(
            "the recording's set has a robot (dualcam-robot) whose odometry its estimator reads; the player does not yet interleave the robot's states with the {} in the order the estimator took them, so this replay could not be bit-exact: replay it with --replace estimator (the controller and the transmitter on the recorded poses)",
            a.replace.as_str()
        );
    }
    m.services.retain(|s| !removed.contains(&s.spec.name));
    for s in &mut m.services {
        s.spec.after.retain(|x| !removed.contains(x));
    }
    let player_bin = bin.join("dualcam-player");
    let rate = match a.rate {
        Rate::Max => "max".to_string(),
        Rate::Paced(r) => r.to_string(),
    };
    let mut spec = ServiceSpec::new(
        "player",
        &player_bin,
        vec![
            "--file".into(),
            file.display().to_string(),
            "--replace".into(),
            a.replace.as_str().into(),
            "--rate".into(),
            rate.clone(),
        ],
        "player",
    );
    spec.restart = Restart::Never;
    spec.ends_set = true;
    spec.after = m.services.iter().map(|s| s.spec.name.clone()).collect();
    let n = m.services.len();
    m.insert(n, spec, player_bin);
    dualcam_client::set::with_recorder(
        &mut m,
        Some(manifest::Record {
            frames: FramePolicy::None,
            compress: Compress::Zstd,
        }),
        &["--progress".to_string(), "--poll-ms".into(), "1".into()],
        inputs,
        bin,
    )?;
    // now that the recorder publishes its progress, the player may wait on it (the graph
    // the recorder's topics come from had no publisher of it yet)
    if let Some(p) = m.services.iter_mut().find(|s| s.spec.name == "player") {
        p.spec.args.push("--await-recorder".into());
    }
    // the recording's span bounds the run
    let mut first = u64::MAX;
    let mut last = 0;
    let (recorded, damage) = messages_of(rec, a.replace.compared());
    for ms in recorded.values() {
        for x in ms {
            first = first.min(x.log_time);
            last = last.max(x.log_time);
        }
    }
    if let Some(d) = damage {
        eprintln!(
            "dualcam replay: {} is damaged ({d}); replaying what is readable",
            file.display()
        );
    }
    let span = if last > first {
        (last - first) as f64 * 1e-9
    } else {
        0.0
    };
    let timeout = a.timeout.unwrap_or(span * 3.0 + 60.0);
    let s = up(
        &m,
        &UpOptions {
            duration: Some(Duration::from_secs_f64(timeout)),
            runs: a.runs.clone(),
            workdir: inputs.to_path_buf(),
            status_lines: false,
        },
    )?;
    if let Some(f) = &s.failed {
        bail!(
            "the replay's set failed: {f} (run directory {})",
            s.run_dir.display()
        );
    }
    if !s.stopped_by.ends_with("completed") {
        bail!(
            "the replay did not finish: stopped by {} after {:.1} s (run directory {})",
            s.stopped_by,
            s.seconds,
            s.run_dir.display()
        );
    }
    let replay_file = s.run_dir.join("recording.mcap");
    let replayed = Recording::open(&replay_file)?;
    let (again, damage) = messages_of(&replayed, a.replace.compared());
    if let Some(d) = damage {
        bail!(
            "the replay's recording {} is damaged: {d}",
            replay_file.display()
        );
    }
    let empty = Vec::new();
    let topics: Vec<TopicComparison> = a
        .replace
        .compared()
        .iter()
        .map(|t| {
            compare(
                t,
                recorded.get(*t).unwrap_or(&empty),
                again.get(*t).unwrap_or(&empty),
            )
        })
        .collect();
    // a topic the recorded set never made (the on-board blobs of a one-camera set) is
    // exact when the replay makes none either
    let bit_exact =
        topics.iter().all(TopicComparison::exact) && topics.iter().any(|c| c.recorded > 0);
    let player = dualcam_client::run::last_json_line(&s.run_dir.join("logs").join("player.log"));
    Ok(ReplayReport {
        recording: file.to_path_buf(),
        replay: replay_file,
        replace: a.replace,
        rate,
        topics,
        bit_exact,
        player,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attachment_names_stay_inside() {
        assert!(contained("deploy/rigs/sim.toml").is_some());
        for bad in ["/etc/passwd", "../x", "deploy/../../x", "", "./a/../../b"] {
            assert!(contained(bad).is_none(), "{bad}");
        }
    }
}
