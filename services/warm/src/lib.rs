//! `dualcam-warm`: keeps the pipeline's cores awake through each frame (issue 21).
//!
//! It follows the cameras' trigger and runs, pinned to each core it is given, a thread of
//! the idle scheduling class (`SCHED_IDLE`) that spins from `--lead-us` before each trigger
//! to `--hold-us` after it and sleeps the rest of the period (the policy:
//! [`dualcam_runtime::warm`]). An idle-class thread runs only on a core nothing else wants
//! and yields it at once, so the pipeline's own work is never delayed by it; what it buys is
//! that the core is running, not halted, when the next stage's wake-up arrives. Its CPU
//! time is counted and reported: it is the price of the shorter tail.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use anyhow::{Context, bail};
use dualcam_ipc::{Trigger, names};
use dualcam_runtime::warm::{Phase, Step, Window};
use dualcam_runtime::{ActorSpec, Event, Exit, Flow, LoopCtx, Qos, Service, now_ns};
use serde::Serialize;

/// Arguments of `dualcam-warm`.
#[derive(Debug, Clone, clap::Args)]
pub struct WarmArgs {
    /// The cores to keep awake, comma-separated (default: every core).
    #[arg(long, value_delimiter = ',')]
    pub keep: Vec<usize>,
    /// Spin from this long before each trigger, µs.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(0..=100_000))]
    pub lead_us: u64,
    /// … to this long after it, µs (the frame's way through the pipeline).
    #[arg(long, default_value_t = 4000, value_parser = clap::value_parser!(u64).range(0..=1_000_000))]
    pub hold_us: u64,
    /// The trigger's rate until its stamps give the period, Hz.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..=2000))]
    pub rate: u32,
}

dualcam_runtime::ports! {
    /// The keep-warm service's ports.
    pub struct WarmPorts(a: WarmArgs) {
        inputs WarmInput {
            /// The cameras' common trigger.
            Trigger => trigger: Trigger = names::TRIGGER, Qos::TRIGGER;
        }
        outputs {}
    }
}

/// What one core's thread did.
#[derive(Debug, Default, Clone, Serialize)]
pub struct CoreSummary {
    pub core: usize,
    /// Whether the thread runs in the idle class (false: the kernel refused it and the
    /// thread stopped rather than spin at normal priority).
    pub idle_class: bool,
    /// Time spent spinning, s.
    pub spun_s: f64,
    /// The thread's CPU time, s (spinning in the idle class takes only idle cycles).
    pub cpu_s: f64,
    /// Windows spun through.
    pub windows: u64,
}

/// What the service did, printed as one JSON line at the end.
#[derive(Debug, Default, Serialize)]
pub struct WarmSummary {
    pub triggers: u64,
    /// The trigger period learned, ms.
    pub period_ms: f64,
    /// The share of each period spent spinning.
    pub duty: f64,
    pub lead_us: u64,
    pub hold_us: u64,
    pub cores: Vec<CoreSummary>,
    /// Wall time of the run, s (the CPU shares are over it).
    pub wall_s: f64,
}

struct Shared {
    phase: Mutex<Phase>,
    stop: AtomicBool,
}

/// The keep-warm service's state.
pub struct WarmService {
    shared: Arc<Shared>,
    window: Window,
    cores: Vec<usize>,
    threads: Vec<JoinHandle<CoreSummary>>,
    triggers: u64,
    started_ns: u64,
}

/// Puts the calling thread in the idle scheduling class.
fn idle_class() -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sets the calling thread's policy; `param` outlives the call.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn sleep_until(at_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (at_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (at_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: an absolute sleep on CLOCK_MONOTONIC (the clock of now_ns); an interruption
    // only ends it early, and the caller looks again.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

/// One core's thread: idle class, pinned, spinning through the windows.
fn keep_warm(core: usize, shared: Arc<Shared>, window: Window) -> CoreSummary {
    let mut s = CoreSummary {
        core,
        ..CoreSummary::default()
    };
    if !core_affinity::set_for_current(core_affinity::CoreId { id: core }) {
        tracing::warn!(core, "pinning the keep-warm thread was refused; it stops");
        return s;
    }
    if let Err(e) = idle_class() {
        tracing::warn!(core, error = %e, "SCHED_IDLE was refused; the keep-warm thread stops rather than compete with the pipeline");
        return s;
    }
    s.idle_class = true;
    let cpu0 = dualcam_runtime::proc::thread_cpu_seconds();
    let mut spun_ns = 0u64;
    while !shared.stop.load(Ordering::Relaxed) {
        let now = now_ns();
        let step = match shared.phase.lock() {
            Ok(p) => window.step(&p, now),
            Err(_) => break,
        };
        match step {
            Step::Spin { until_ns } => {
                s.windows += 1;
                let mut t = now;
                while t < until_ns && !shared.stop.load(Ordering::Relaxed) {
                    std::hint::spin_loop();
                    t = now_ns();
                }
                spun_ns += t - now;
            }
            // at most 100 ms at a time, so that a stop is seen
            Step::Sleep { until_ns } => sleep_until(until_ns.min(now + 100_000_000)),
        }
    }
    s.spun_s = spun_ns as f64 * 1e-9;
    s.cpu_s = dualcam_runtime::proc::thread_cpu_seconds() - cpu0;
    s
}

impl Service for WarmService {
    const BINARY: &'static str = "dualcam-warm";
    const ABOUT: &'static str =
        "Keeps the cores awake around each camera trigger (idle-class spinning)";
    type Ports = WarmPorts;
    type Summary = WarmSummary;

    fn spec(_: &WarmArgs) -> ActorSpec {
        ActorSpec::new("warm", "warm")
    }

    fn start(a: &WarmArgs) -> anyhow::Result<Self> {
        let available = core_affinity::get_core_ids()
            .context("listing the cores")?
            .into_iter()
            .map(|c| c.id)
            .collect::<Vec<_>>();
        let cores = if a.keep.is_empty() {
            available.clone()
        } else {
            a.keep.clone()
        };
        for c in &cores {
            if !available.contains(c) {
                bail!("--keep {c}: this machine's cores are {available:?}; name cores it has");
            }
        }
        Ok(Self {
            shared: Arc::new(Shared {
                phase: Mutex::new(Phase::new(1_000_000_000 / u64::from(a.rate))),
                stop: AtomicBool::new(false),
            }),
            window: Window {
                lead_ns: a.lead_us * 1000,
                hold_ns: a.hold_us * 1000,
            },
            cores,
            threads: Vec::new(),
            triggers: 0,
            started_ns: now_ns(),
        })
    }

    fn opened(&mut self, _: &WarmPorts, _: &dualcam_runtime::Actor) -> anyhow::Result<()> {
        for &core in &self.cores {
            let (shared, window) = (self.shared.clone(), self.window);
            self.threads.push(
                std::thread::Builder::new()
                    .name(format!("warm{core}"))
                    .spawn(move || keep_warm(core, shared, window))
                    .context("starting a keep-warm thread")?,
            );
        }
        Ok(())
    }

    fn handle(
        &mut self,
        event: Event<WarmInput>,
        ports: &WarmPorts,
        _: &mut LoopCtx,
    ) -> anyhow::Result<Flow> {
        if event == Event::Input(WarmInput::Trigger) {
            let mut phase = self.shared.phase.lock().ok();
            self.triggers += ports.trigger.drain(|t| {
                if let Some(p) = phase.as_mut() {
                    p.on_trigger(t.capture_ns);
                }
            }) as u64;
        }
        Ok(Flow::Continue)
    }

    fn finish(self, _: Exit, _: &WarmPorts, _: &LoopCtx) -> anyhow::Result<WarmSummary> {
        self.shared.stop.store(true, Ordering::Relaxed);
        let period = self.shared.phase.lock().map(|p| p.period_ns()).unwrap_or(0);
        let cores = self
            .threads
            .into_iter()
            .filter_map(|t| t.join().ok())
            .collect();
        Ok(WarmSummary {
            triggers: self.triggers,
            period_ms: period as f64 * 1e-6,
            duty: self.window.duty(period),
            lead_us: self.window.lead_ns / 1000,
            hold_us: self.window.hold_ns / 1000,
            cores,
            wall_s: (now_ns() - self.started_ns) as f64 * 1e-9,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_core_is_kept_awake_only_in_the_windows_around_the_triggers() {
        let period = 33_333_333;
        let shared = Arc::new(Shared {
            phase: Mutex::new(Phase::new(period)),
            stop: AtomicBool::new(false),
        });
        let window = Window {
            lead_ns: 1_000_000,
            hold_ns: 4_000_000,
        };
        let (s, w) = (shared.clone(), window);
        let t = std::thread::spawn(move || keep_warm(0, s, w));
        // a 30 Hz trigger for 0.6 s
        let start = now_ns();
        for i in 0..18u64 {
            let due = start + i * period;
            sleep_until(due);
            shared.phase.lock().unwrap().on_trigger(due);
        }
        shared.stop.store(true, Ordering::Relaxed);
        let wall = (now_ns() - start) as f64 * 1e-9;
        let c = t.join().unwrap();
        // it ran in the idle class and stopped when told
        assert!(c.idle_class, "{c:?}");
        // it spun only in the windows: 15 % of the time at most (less on a core that
        // something else kept busy: the idle class then runs little or not at all)
        let share = c.spun_s / wall;
        assert!(share < 0.2, "spun {share:.3} of the time: {c:?}");
        assert!(c.windows <= 19, "{c:?}");
        // and used no CPU outside them
        assert!(c.cpu_s <= c.spun_s + 0.05, "{c:?}");
    }

    #[test]
    fn cores_the_machine_lacks_are_refused_by_name() {
        let a = WarmArgs {
            keep: vec![0, 4096],
            lead_us: 1000,
            hold_us: 4000,
            rate: 30,
        };
        let e = WarmService::start(&a).err().unwrap().to_string();
        assert!(e.contains("--keep 4096"), "{e}");
    }
}
