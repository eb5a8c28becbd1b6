//! `dualcam top`: a full-screen dashboard of the running set (ratatui), refreshed twice a
//! second: every service's state, pid, restarts, core and priority applied, loop rate,
//! deadline misses, drops and CPU; per-stage and end-to-end p50/p99 of the last second with a
//! sparkline of the last minute; the pose against the set-point, the mission step, the
//! flying generation and a swap in progress; the last events. Keys restart a service, start
//! a swap and stop the set, each after a y/n.
//!
//! It reads the supervisor's control service (`Status`, as `dualcam status` does), the
//! loop's `transmitted`, `pose`, `controller/state` and `transmitter/status` through
//! subscribers of its own (it publishes nothing), each pid's CPU time from `/proc`, and the
//! run's `events.log`. The state and the keys are [`model`], the drawing [`view`]; this
//! module is the I/O.

pub mod model;
pub mod view;

use std::collections::HashMap;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use dualcam_ipc::{
    Actuation, ControllerState, PoseEstimate, SupervisorOp, SupervisorRequest, TransmitterStatus,
    fixed_name, names, text_str,
};
use dualcam_runtime::{EventSubscriber, Qos, open_subscriber};
use iceoryx2::prelude::*;
use ratatui::crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind};

use dualcam_client::run::{ControlClient, RunArg, RunInfo, request, run_info};
use model::{Action, Dash, Key, Row};

/// Arguments of `dualcam top`.
#[derive(Debug, Args)]
pub struct TopArgs {
    /// Refresh period, ms.
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(100..=1000))]
    pub refresh_ms: u64,
    #[command(flatten)]
    pub run: RunArg,
}

/// Runs `dualcam top`.
pub fn run(a: TopArgs) -> anyhow::Result<()> {
    let info = run_info(&a.run)?;
    if !std::io::IsTerminal::is_terminal(&std::io::stdout()) {
        anyhow::bail!("dualcam top draws on a terminal; for a table on a pipe use dualcam status");
    }
    let mut terminal = ratatui::init();
    let r = main_loop(&mut terminal, &a, &info);
    ratatui::restore();
    // top's node kept the set's private root alive when the supervisor cleaned it up: once
    // the set is gone, what is left of its world goes too
    info.tidy_after();
    r
}

/// The loop's topics the dashboard follows.
struct Feeds {
    actuation: Option<EventSubscriber<Actuation>>,
    pose: Option<EventSubscriber<PoseEstimate>>,
    controller: Option<EventSubscriber<ControllerState>>,
    tx: Option<EventSubscriber<TransmitterStatus>>,
}

impl Feeds {
    fn open(node: &Node<ipc::Service>, deployment: &str) -> Self {
        Self {
            actuation: open_subscriber(node, deployment, names::TRANSMITTED, Qos::STREAM, None)
                .ok(),
            pose: open_subscriber(node, deployment, names::POSE, Qos::STREAM, None).ok(),
            controller: open_subscriber(
                node,
                deployment,
                names::CONTROLLER_STATE,
                Qos::LATEST,
                None,
            )
            .ok(),
            tx: open_subscriber(
                node,
                deployment,
                names::TRANSMITTER_STATUS,
                Qos::LATEST,
                None,
            )
            .ok(),
        }
    }

    fn drain(&self, d: &mut Dash, now: Instant) {
        if let Some(s) = &self.actuation {
            s.drain(|a| d.on_trace(a.trace, now));
        }
        if let Some(s) = &self.pose {
            s.drain(|p| d.pose = Some(*p));
        }
        if let Some(s) = &self.controller {
            s.drain(|c| d.controller = Some(*c));
        }
        if let Some(s) = &self.tx {
            s.drain(|t| d.flying_generation = Some(t.active_generation));
        }
    }
}

fn key_of(code: KeyCode) -> Option<Key> {
    Some(match code {
        KeyCode::Up => Key::Up,
        KeyCode::Down => Key::Down,
        KeyCode::Esc => Key::Esc,
        KeyCode::Enter => Key::Enter,
        KeyCode::Char(c) => Key::Char(c),
        _ => return None,
    })
}

fn main_loop(
    terminal: &mut ratatui::DefaultTerminal,
    a: &TopArgs,
    info: &RunInfo,
) -> anyhow::Result<()> {
    let node = NodeBuilder::new()
        .config(&info.ipc.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("creating an iceoryx2 node: {e:?}"))?;
    let feeds = Feeds::open(&node, &info.ipc.deployment);
    let run = RunArg {
        run: Some(info.dir.clone()),
        runs: "runs".into(),
    };
    let mut events = dualcam_record::service::EventFollower::new(info.dir.join("events.log"));
    let mut d = Dash::default();
    let mut cpu: HashMap<u32, (f64, Instant)> = HashMap::new();
    let mut control: Option<ControlClient> = None;
    let refresh = Duration::from_millis(a.refresh_ms);
    let mut next = Instant::now();
    // a swap's answer comes when it ends: it is waited for on a thread of its own
    let (swap_tx, swap_rx) = mpsc::channel::<String>();
    loop {
        let now = Instant::now();
        feeds.drain(&mut d, now);
        if now >= next {
            next = now + refresh;
            for line in events.new_lines() {
                d.on_event(&line);
            }
            refresh_status(&mut control, info, &mut d, &mut cpu, now);
        }
        if let Ok(m) = swap_rx.try_recv() {
            d.notice = m;
        }
        let stages = d.stages(now);
        terminal
            .draw(|f| view::draw(f, &d, &stages))
            .context("drawing the dashboard")?;
        if !event::poll(Duration::from_millis(20)).context("reading the terminal")? {
            continue;
        }
        let TermEvent::Key(k) = event::read().context("reading the terminal")? else {
            continue;
        };
        if k.kind != KeyEventKind::Press {
            continue;
        }
        let ctrl_c =
            k.code == KeyCode::Char('c') && k.modifiers.contains(event::KeyModifiers::CONTROL);
        if ctrl_c {
            return Ok(());
        }
        let Some(key) = key_of(k.code) else { continue };
        match d.on_key(key) {
            None => {}
            Some(Action::Quit) => return Ok(()),
            Some(Action::Restart(n)) => {
                d.notice = ask(&run, SupervisorOp::Restart, &n);
            }
            Some(Action::Stop) => {
                d.notice = ask(&run, SupervisorOp::Stop, "");
            }
            Some(Action::Swap(n)) => {
                d.notice = format!("swapping {n}…");
                let tx = swap_tx.clone();
                let run = RunArg {
                    run: run.run.clone(),
                    runs: run.runs.clone(),
                };
                std::thread::spawn(move || {
                    let req = SupervisorRequest {
                        op: SupervisorOp::Swap as u8,
                        name: fixed_name(&n),
                        ..Default::default()
                    };
                    let m = match request(&run, req, Duration::from_secs(60), |_| {}) {
                        Ok(r) => format!("swap of {n}: {}", text_str(&r.message)),
                        Err(e) => format!("swap of {n}: {e:#}"),
                    };
                    let _ = tx.send(m);
                });
            }
        }
    }
}

/// A short request; its answer (or why there was none) as one line.
fn ask(run: &RunArg, op: SupervisorOp, name: &str) -> String {
    match dualcam_client::run::ask(run, op, name) {
        Ok(r) => text_str(&r.message),
        Err(e) => format!("{e:#}"),
    }
}

fn refresh_status(
    control: &mut Option<ControlClient>,
    info: &RunInfo,
    d: &mut Dash,
    cpu: &mut HashMap<u32, (f64, Instant)>,
    now: Instant,
) {
    if !info.running() {
        d.on_gone(format!(
            "its supervisor (pid {}) has exited",
            info.supervisor_pid.unwrap_or(0)
        ));
        return;
    }
    let req = SupervisorRequest {
        op: SupervisorOp::Status as u8,
        ..Default::default()
    };
    // one client for the whole session, opened again after a failure
    if control.is_none() {
        *control = ControlClient::open(&info.ipc).ok();
    }
    let answer = match control.as_ref() {
        Some(c) => c.request(req, Duration::from_secs(1), |_| {}),
        None => Err(anyhow::anyhow!(
            "the supervisor's control service is not there (yet)"
        )),
    };
    if answer.is_err() {
        *control = None;
    }
    match answer {
        Ok(r) => {
            let n = (r.count as usize).min(r.services.len());
            let mut rows: Vec<Row> = r.services[..n].iter().map(Row::of).collect();
            for row in &mut rows {
                // another host's pid is not a process here
                if row.pid == 0 || row.remote {
                    continue;
                }
                if let Some(s) = dualcam_runtime::proc::cpu_seconds(row.pid) {
                    if let Some((s0, t0)) = cpu.get(&row.pid) {
                        let dt = now.duration_since(*t0).as_secs_f64();
                        if dt > 0.0 {
                            row.cpu_pct = Some(((s - s0) / dt * 100.0).max(0.0));
                        }
                    }
                    cpu.insert(row.pid, (s, now));
                }
            }
            d.on_status(
                text_str(&r.message),
                rows,
                (r.e2e_p50_us, r.e2e_p99_us),
                now,
            );
        }
        Err(e) => d.on_no_status(format!("{e:#}")),
    }
}
