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
    let sc = dualcam_sim::builtin("fig5")?;
    let mut speedups: Vec<f64> = (0..a.reps.min(5))
        .map(|_| dualcam_sim::run(&sc).speedup())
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
    realistic_frames(a.reps)?;
    Ok(())
}

/// The cost of a realistic camera frame (`deploy/rigs/sim-real.toml`: through the exposure,
/// then the light path) against the plain render of the same pose, in the same run.
fn realistic_frames(reps: u64) -> anyhow::Result<()> {
    use dualcam_camera::model::{CameraId, body_pose};
    use dualcam_camera::render::{Exposure, Motion, RenderConfig, Renderer};
    use dualcam_camera::sensor::Sensor;
    let rig = dualcam_sim::scenario_rig("deploy/rigs/sim-real.toml")?;
    let real = &rig.sim.camera;
    let body = body_pose([0.05, -0.03, 1.2], [0.2, 0.02, -0.01]);
    let motion = Motion {
        velocity: nalgebra::Vector3::new(0.3, -0.2, 0.05),
        body_rates: nalgebra::Vector3::new(0.2, -0.1, 0.3),
    };
    let ex = Exposure {
        start_s: 0.0,
        exposure_s: real.exposure_ms * 1e-3,
        readout_s: real.readout_ms * 1e-3,
    };
    let frames = 30u64;
    for camera in [CameraId::Ground, CameraId::Onboard] {
        let mut plain = Renderer::new(camera, rig.rig.clone(), RenderConfig::default());
        let mut moving = Renderer::new(
            camera,
            rig.rig.clone(),
            RenderConfig {
                noise_std: 0.0,
                ..RenderConfig::default()
            },
        );
        let k = *rig.rig.intrinsics(camera);
        let mut sensor = Sensor::new(real, k.width as usize, k.height as usize, 0);
        let mut buf = vec![0u8; plain.frame_len()];
        let base = median_ns(reps, frames, || {
            black_box(plain.render(&body, &mut buf));
        });
        let blur = median_ns(reps, frames, || {
            black_box(moving.render_moving(&body, &motion, &ex, &mut buf));
        });
        let mut t = 0.0;
        let light = median_ns(reps, frames, || {
            t += 0.05;
            sensor.expose(&mut buf, t, 1.0);
        });
        println!(
            "{} camera frame: plain render {:.2} ms; realistic: through the exposure {:.2} ms ({:.1}x), light path {:.2} ms, together {:.1}x the plain render",
            camera.as_str(),
            base * 1e-6,
            blur * 1e-6,
            blur / base,
            light * 1e-6,
            (blur + light) / base
        );
    }
    Ok(())
}
