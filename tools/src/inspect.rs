//! `dualcam inspect RUN.mcap`: what a recording holds (channels, schemas, counts, rates,
//! gaps, what the recorder missed), how much of a damaged one is readable, its poses, truth
//! and commands as CSV, and a flight figure.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, ValueEnum};
use dualcam_ipc::{ControlCommand, ControllerState, PoseEstimate, Trigger, names};
use dualcam_record::read::{Message, Recording, Scan, channel_stats};
use dualcam_record::topics;

use crate::plot::{Panel, panels};

/// Arguments of `dualcam inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The recording (`<run>/recording.mcap`).
    pub file: PathBuf,
    /// Export poses, truth, commands and set-points as CSV files into `--out`.
    #[arg(long, value_enum)]
    pub export: Option<Export>,
    /// Draw the flight (trajectory against the set-points, pose error, commands) as a PNG.
    #[arg(long)]
    pub plot: bool,
    /// Where exports and the plot go (default: beside the file).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the figures as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write every message of the recording's intact parts, with its channels,
    /// attachments and metadata, into a new finished file RECOVERED (as `mcap recover`
    /// does), and say what was skipped.
    #[arg(long, value_name = "RECOVERED")]
    pub recover: Option<PathBuf>,
}

/// Export formats.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Export {
    /// Comma-separated values, one file per stream.
    Csv,
}

/// The flight a recording holds, by seq.
#[derive(Debug, Default)]
pub struct Flight {
    /// Poses in file order.
    pub poses: Vec<PoseEstimate>,
    /// Truth at each trigger (the instant both frames show), by seq.
    pub truth: BTreeMap<u64, Trigger>,
    /// Commands in file order.
    pub commands: Vec<ControlCommand>,
    /// Controller states in file order.
    pub states: Vec<ControllerState>,
    /// Messages that did not decode.
    pub undecodable: u64,
}

impl Flight {
    /// The flight in `scan`.
    pub fn of(scan: &Scan) -> Self {
        let mut f = Flight::default();
        for m in &scan.messages {
            let ok = match m.topic() {
                Some(names::POSE) => push(&mut f.poses, m),
                Some(names::COMMAND) => push(&mut f.commands, m),
                Some(names::CONTROLLER_STATE) => push(&mut f.states, m),
                Some(names::TRIGGER) => match m.decode::<Trigger>() {
                    Ok(t) => {
                        f.truth.insert(t.seq, t);
                        true
                    }
                    Err(_) => false,
                },
                _ => true,
            };
            if !ok {
                f.undecodable += 1;
            }
        }
        f
    }

    /// Position error of each valid pose against the truth of its seq: (sim s, cm).
    pub fn errors_cm(&self) -> Vec<(f64, f64)> {
        self.poses
            .iter()
            .filter(|p| p.valid == 1)
            .filter_map(|p| {
                let t = self.truth.get(&p.trace.seq)?;
                let d: f64 = (0..3)
                    .map(|i| (p.position[i] - t.position[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                Some((p.sim_time_ns as f64 * 1e-9, d * 100.0))
            })
            .collect()
    }
}

/// Mean and standard deviation of one quantity over a hold.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

impl MeanStd {
    fn of(v: &[f64]) -> Self {
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean,
            std: var.sqrt(),
        }
    }
}

/// Where the vehicle truly was while the controller held a hover: the figures of the
/// paper's Fig. 16 (cm and degrees).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Hold {
    pub samples: usize,
    pub seconds: f64,
    pub z_cm: MeanStd,
    pub x_cm: MeanStd,
    pub y_cm: MeanStd,
    pub yaw_deg: MeanStd,
}

impl Flight {
    /// The truth at the poses the controller flew in hover mode (None: it never hovered).
    pub fn hold(&self) -> Option<Hold> {
        let hover = dualcam_ipc::FlightMode::Hover as u8;
        let seqs: std::collections::BTreeSet<u64> = self
            .states
            .iter()
            .filter(|s| s.mode == hover)
            .map(|s| s.last_seq)
            .collect();
        let truth: Vec<&Trigger> = seqs.iter().filter_map(|q| self.truth.get(q)).collect();
        if truth.len() < 2 {
            return None;
        }
        let col = |f: &dyn Fn(&Trigger) -> f64| truth.iter().map(|t| f(t)).collect::<Vec<_>>();
        let span = truth
            .last()?
            .sim_time_ns
            .saturating_sub(truth.first()?.sim_time_ns);
        Some(Hold {
            samples: truth.len(),
            seconds: span as f64 * 1e-9,
            z_cm: MeanStd::of(&col(&|t| t.position[2] * 100.0)),
            x_cm: MeanStd::of(&col(&|t| t.position[0] * 100.0)),
            y_cm: MeanStd::of(&col(&|t| t.position[1] * 100.0)),
            yaw_deg: MeanStd::of(&col(&|t| t.yaw_pitch_roll[0].to_degrees())),
        })
    }
}

/// The hold's lines beside the paper's Fig. 16.
pub fn hold_lines(h: &Hold) -> String {
    format!(
        "hold (hover mode, truth): {} samples over {:.1} s\n  \
         z   {:8.2} ± {:6.2} cm   (paper, Fig. 16: 106 ± 17.4 cm)\n  \
         x   {:8.2} ± {:6.2} cm   (paper: -25.15 ± 10.07 cm)\n  \
         y   {:8.2} ± {:6.2} cm   (paper: -7.57 ± 9.51 cm)\n  \
         yaw {:8.2} ± {:6.2} deg  (paper: 4.96 ± 18.3 deg)\n",
        h.samples,
        h.seconds,
        h.z_cm.mean,
        h.z_cm.std,
        h.x_cm.mean,
        h.x_cm.std,
        h.y_cm.mean,
        h.y_cm.std,
        h.yaw_deg.mean,
        h.yaw_deg.std
    )
}

fn push<T: serde::de::DeserializeOwned>(v: &mut Vec<T>, m: &Message) -> bool {
    match m.decode::<T>() {
        Ok(x) => {
            v.push(x);
            true
        }
        Err(_) => false,
    }
}

/// Runs `dualcam inspect`.
pub fn run(a: InspectArgs) -> anyhow::Result<()> {
    let rec = Recording::open(&a.file)?;
    if let Some(out) = &a.recover {
        if out.exists() {
            anyhow::bail!(
                "--recover {}: the file exists; name a new one (a recording is never overwritten)",
                out.display()
            );
        }
        let r = rec.recover(out)?;
        for s in &r.skipped {
            println!("skipped {s}");
        }
        println!(
            "{}: {}",
            out.display(),
            r.damage
                .as_deref()
                .unwrap_or("nothing was damaged; every message copied")
        );
        return Ok(());
    }
    let scan = rec.scan();
    let extras = rec.extras();
    let stats = channel_stats(&scan.messages);
    let counts = extras.recorder_counts();
    let flight = Flight::of(&scan);
    let hold = flight.hold();
    if a.json {
        let v = serde_json::json!({
            "hold": hold,
            "file": a.file,
            "bytes": rec.len(),
            "finished": scan.finished,
            "damage": scan.damage,
            "messages": scan.messages.len(),
            "channels": stats,
            "attachments": extras.attachments.iter().map(|(n, d)| serde_json::json!({"name": n, "bytes": d.len()})).collect::<Vec<_>>(),
            "metadata": extras.metadata.iter().map(|(n, m)| serde_json::json!({"name": n, "fields": m})).collect::<Vec<_>>(),
            "recorder": counts,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!(
            "{}",
            report(&a.file, &rec, &scan, &stats, &extras, counts.as_ref())
        );
        if let Some(h) = &hold {
            print!("{}", hold_lines(h));
        }
    }
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| a.file.parent().unwrap_or(Path::new(".")).to_path_buf());
    if a.export.is_some() || a.plot {
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    }
    let stem = a
        .file
        .file_stem()
        .map_or("recording".into(), |s| s.to_string_lossy().into_owned());
    if let Some(Export::Csv) = a.export {
        for (name, text) in csv(&flight) {
            let p = out.join(format!("{stem}-{name}.csv"));
            std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
            println!("wrote {}", p.display());
        }
    }
    if a.plot {
        let p = out.join(format!("{stem}-flight.png"));
        plot(&flight, &p, &a.file)?;
        println!("wrote {}", p.display());
    }
    if let Some(d) = &scan.damage {
        anyhow::bail!(
            "{} is damaged: {d}; {} messages were readable",
            a.file.display(),
            scan.messages.len()
        );
    }
    Ok(())
}

fn report(
    file: &Path,
    rec: &Recording,
    scan: &Scan,
    stats: &BTreeMap<String, dualcam_record::read::ChannelStats>,
    extras: &dualcam_record::read::Extras,
    counts: Option<&BTreeMap<String, dualcam_record::policy::TopicCount>>,
) -> String {
    let mut o = String::new();
    let span = |a: u64, b: u64| b.saturating_sub(a) as f64 * 1e-9;
    let (t0, t1) = scan.messages.iter().fold((u64::MAX, 0), |(a, b), m| {
        (a.min(m.log_time), b.max(m.log_time))
    });
    let _ = writeln!(
        o,
        "{}: {:.1} MB, {} messages over {:.1} s, {}",
        file.display(),
        rec.len() as f64 / 1e6,
        scan.messages.len(),
        if t1 > t0 { span(t0, t1) } else { 0.0 },
        if scan.finished {
            "finished"
        } else {
            "NOT finished"
        }
    );
    if let Some(d) = &scan.damage {
        let _ = writeln!(o, "damaged: {d}");
    }
    if let Some(run) = extras.meta("dualcam.run") {
        let get = |k: &str| run.get(k).map_or("?", String::as_str);
        let _ = writeln!(
            o,
            "recorded with frames {} compress {} from {}",
            get("frames"),
            get("compress"),
            get("workdir")
        );
    }
    for (name, data) in &extras.attachments {
        let _ = writeln!(o, "attachment {name} ({} bytes)", data.len());
    }
    let _ = writeln!(
        o,
        "{:<28} {:<28} {:>7} {:>8} {:>9} {:>8} {:>7}",
        "channel", "schema", "count", "rate Hz", "max gap s", "seq gaps", "missed"
    );
    for (ch, s) in stats {
        let missed = topics::topic_of_channel(ch)
            .and_then(|t| counts.and_then(|c| c.get(t)))
            .map_or("-".to_string(), |c| c.missed.to_string());
        let _ = writeln!(
            o,
            "{:<28} {:<28} {:>7} {:>8.2} {:>9.3} {:>8} {:>7}",
            ch, s.schema, s.count, s.rate_hz, s.max_gap_s, s.seq_missing, missed
        );
    }
    if let Some(c) = counts {
        for (t, c) in c {
            let have = stats.get(&topics::channel(t)).map_or(0, |s| s.count);
            if have != c.recorded {
                let _ = writeln!(
                    o,
                    "MISMATCH: the recorder wrote {} messages of {t}; the file holds {have}",
                    c.recorded
                );
            }
        }
    } else if scan.finished {
        let _ = writeln!(
            o,
            "no recorder summary in the file (not written by dualcam-recorder?)"
        );
    }
    o
}

/// The CSV files of a flight: (name, text).
fn csv(f: &Flight) -> Vec<(&'static str, String)> {
    let mut poses = String::from(
        "seq,sim_time_s,valid,method,fallback,quality,x,y,z,yaw,pitch,roll,vx,vy,vz\n",
    );
    for p in &f.poses {
        let _ = writeln!(
            poses,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            p.trace.seq,
            p.sim_time_ns as f64 * 1e-9,
            p.valid,
            p.method,
            p.fallback,
            p.quality,
            p.position[0],
            p.position[1],
            p.position[2],
            p.yaw_pitch_roll[0],
            p.yaw_pitch_roll[1],
            p.yaw_pitch_roll[2],
            p.velocity[0],
            p.velocity[1],
            p.velocity[2]
        );
    }
    let mut truth = String::from("seq,sim_time_s,x,y,z,yaw,pitch,roll\n");
    for t in f.truth.values() {
        let _ = writeln!(
            truth,
            "{},{},{},{},{},{},{},{}",
            t.seq,
            t.sim_time_ns as f64 * 1e-9,
            t.position[0],
            t.position[1],
            t.position[2],
            t.yaw_pitch_roll[0],
            t.yaw_pitch_roll[1],
            t.yaw_pitch_roll[2]
        );
    }
    let mut commands = String::from("seq,generation,mode,valid,u1,u2,u3,u4,f1,f2,f3,f4\n");
    for c in &f.commands {
        let _ = writeln!(
            commands,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            c.trace.seq,
            c.generation,
            c.mode,
            c.valid,
            c.u[0],
            c.u[1],
            c.u[2],
            c.u[3],
            c.forces[0],
            c.forces[1],
            c.forces[2],
            c.forces[3]
        );
    }
    let mut setpoints = String::from("last_seq,generation,mission_step,mode,x,y,z,yaw\n");
    for s in &f.states {
        let _ = writeln!(
            setpoints,
            "{},{},{},{},{},{},{},{}",
            s.last_seq,
            s.generation,
            s.mission_step,
            s.mode,
            s.setpoint[0],
            s.setpoint[1],
            s.setpoint[2],
            s.setpoint[3]
        );
    }
    vec![
        ("poses", poses),
        ("truth", truth),
        ("commands", commands),
        ("setpoints", setpoints),
    ]
}

fn plot(f: &Flight, path: &Path, file: &Path) -> anyhow::Result<()> {
    if f.poses.is_empty() {
        anyhow::bail!(
            "{}: no poses to plot (was the pose topic recorded?)",
            file.display()
        );
    }
    // the sim time of each seq, from the trigger or the pose
    let mut time: BTreeMap<u64, f64> = f
        .truth
        .values()
        .map(|t| (t.seq, t.sim_time_ns as f64 * 1e-9))
        .collect();
    for p in &f.poses {
        time.entry(p.trace.seq)
            .or_insert(p.sim_time_ns as f64 * 1e-9);
    }
    let axis = |i: usize| {
        let est: Vec<(f64, f64)> = f
            .poses
            .iter()
            .filter(|p| p.valid == 1)
            .map(|p| (p.sim_time_ns as f64 * 1e-9, p.position[i]))
            .collect();
        let truth: Vec<(f64, f64)> = f
            .truth
            .values()
            .map(|t| (t.sim_time_ns as f64 * 1e-9, t.position[i]))
            .collect();
        let set: Vec<(f64, f64)> = f
            .states
            .iter()
            .filter_map(|s| Some((*time.get(&s.last_seq)?, s.setpoint[i])))
            .collect();
        (est, truth, set)
    };
    let (ex, tx, sx) = axis(0);
    let (ey, ty, sy) = axis(1);
    let (ez, tz, sz) = axis(2);
    let u = |k: usize| -> Vec<(f64, f64)> {
        f.commands
            .iter()
            .filter_map(|c| Some((*time.get(&c.trace.seq)?, c.u[k])))
            .collect()
    };
    panels(
        path,
        &format!("flight of {}", file.display()),
        "simulated time, s",
        &[
            Panel {
                y_label: "x, m",
                series: vec![("estimate", ex), ("truth", tx), ("set-point", sx)],
            },
            Panel {
                y_label: "y, m",
                series: vec![("estimate", ey), ("truth", ty), ("set-point", sy)],
            },
            Panel {
                y_label: "z, m",
                series: vec![("estimate", ez), ("truth", tz), ("set-point", sz)],
            },
            Panel {
                y_label: "pose error, cm",
                series: vec![("|estimate - truth|", f.errors_cm())],
            },
            Panel {
                y_label: "commands",
                series: vec![
                    ("u1 (m/s²)", u(0)),
                    ("u2", u(1)),
                    ("u3", u(2)),
                    ("u4", u(3)),
                ],
            },
        ],
    )
}
