//! `dualcam bench sim`: the cost of one plant step (full model, RK4) and of one controller
//! step of each kind, in ns, and the simulator's throughput against real time (goal ≥ 100×
//! for the full model at 1 kHz).

use std::hint::black_box;
use std::time::Instant;

use dualcam_controller::{ControllerKind, Setpoint};
use dualcam_plant::{Plant, QuadParams, State};

/// Arguments of `dualcam bench sim`.
#[derive(Debug, clap::Args)]
pub struct BenchSimArgs {
    /// Steps per measurement.
    #[arg(long, default_value_t = 200_000, value_parser = clap::value_parser!(u64).range(1000..))]
    pub steps: u64,
    /// Repetitions; the median is reported.
    #[arg(long, default_value_t = 7, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub reps: u64,
}

fn median_ns(reps: u64, steps: u64, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..steps {
                f();
            }
            t.elapsed().as_nanos() as f64 / steps as f64
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(a: BenchSimArgs) -> anyhow::Result<()> {
    let p = QuadParams::PAPER;
    let mut plant = Plant::new(
        p,
        State::at(0.1, 0.2, 1.0).with_attitude(0.1, 0.05, -0.03),
        0.001,
    );
    let f = [
        p.hover_force() * 1.01,
        p.hover_force(),
        p.hover_force() * 0.99,
        p.hover_force(),
    ];
    let plant_ns = median_ns(a.reps, a.steps, || {
        plant.step(black_box(f));
    });
    println!("plant step (full model, RK4):       {plant_ns:>8.1} ns");
    let est = State::at(0.2, 0.1, 1.0)
        .with_attitude(0.2, 0.03, -0.02)
        .estimate();
    let sp = Setpoint::hold(0.0, 0.0, 1.0, 0.0);
    let mut ctrl_ns = 0.0f64;
    for kind in [
        ControllerKind::Pd,
        ControllerKind::Backstepping,
        ControllerKind::FeedbackLinearising,
    ] {
        let mut c = dualcam_controller::make(kind, p);
        let ns = median_ns(a.reps, a.steps, || {
            black_box(c.step(black_box(&est), &sp, 0.001));
        });
        ctrl_ns = ctrl_ns.max(ns);
        println!("controller step {:<20} {ns:>8.1} ns", format!("{kind:?}:"));
    }
    let sc = crate::sim::builtin("fig5")?;
    let mut speedups: Vec<f64> = (0..a.reps.min(5))
        .map(|_| crate::sim::run(&sc).speedup())
        .collect();
    speedups.sort_by(f64::total_cmp);
    let s = speedups[speedups.len() / 2];
    println!(
        "simulator (fig5, 20 s at 1 kHz, with measurement model and recording): {s:.0}x real time (goal >= 100x: {})",
        if s >= 100.0 { "met" } else { "NOT met" }
    );
    println!(
        "bound from the step costs alone: {:.0}x real time",
        1e9 / ((plant_ns + ctrl_ns) * 1000.0)
    );
    Ok(())
}
