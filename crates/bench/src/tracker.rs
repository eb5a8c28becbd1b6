//! `dualcam bench tracker`: our tracker against the OpenCV baseline on the same 640×480
//! frame with six blobs, interleaved in one run, beside the memory-bandwidth bound (the bytes
//! a frame holds over the copy bandwidth measured in the same run: no tracker that reads
//! every byte once can be faster).

use dualcam_runtime::stats::quantile;
use std::time::Instant;

use clap::Args;
use dualcam_camera::model::{CameraId, Rig};
use dualcam_camera::render::{Disc, RenderConfig, Renderer};
use dualcam_camera::yuv::rgb_to_yuv;
use dualcam_tracker::baseline::Baseline;
use dualcam_tracker::cmvision::{Tracker, TrackerConfig};
use dualcam_tracker::table::ColorTable;
use nalgebra::Vector3;

/// Arguments of `dualcam bench tracker`.
#[derive(Debug, Args)]
pub struct BenchTrackerArgs {
    /// Frames per tracker.
    #[arg(long, default_value_t = 400)]
    pub iterations: usize,
    /// The colour table.
    #[arg(long, default_value = "deploy/colors/sim.txt")]
    pub table: std::path::PathBuf,
    /// Pin to this core first.
    #[arg(long)]
    pub core: Option<usize>,
}

/// Runs the benchmark.
pub fn run(a: BenchTrackerArgs) -> anyhow::Result<()> {
    if a.iterations < 10 {
        anyhow::bail!("--iterations {}: at least 10", a.iterations);
    }
    if let Some(c) = a.core {
        let ids = core_ids();
        let id = ids
            .into_iter()
            .find(|i| i.id == c)
            .ok_or_else(|| anyhow::anyhow!("--core {c}: no such core"))?;
        if !core_affinity::set_for_current(id) {
            eprintln!("pinning to core {c} was refused; running unpinned");
        }
    }
    let table = ColorTable::load(&a.table).map_err(|e| anyhow::anyhow!("colour table {e}"))?;
    // six blobs of the six colours, spread over the ground camera's view at 1.2 m
    let rig = Rig::default();
    let discs: Vec<Disc> = rig
        .layout
        .blobs
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let ang = i as f64 / 6.0 * std::f64::consts::TAU;
            Disc {
                number: b.number,
                class: b.class,
                yuv: rgb_to_yuv(b.rgb),
                centre: Vector3::new(0.25 * ang.cos(), 0.18 * ang.sin(), 1.2),
                normal: Vector3::new(0.0, 0.0, -1.0),
                radius: 0.025,
            }
        })
        .collect();
    let mut r = Renderer::new(CameraId::Ground, Rig::default(), RenderConfig::default());
    let mut frame = vec![0u8; r.frame_len()];
    r.render_discs(&discs, &mut frame);
    let mut ours = Tracker::new(table.clone(), TrackerConfig::default());
    let mut plain = Tracker::new(table.clone(), TrackerConfig::default());
    plain.set_prefilter(false);
    let mut base = Baseline::new(&table, 1);
    let n_ours = ours.track(&frame, 640, 480, 1280)?.len();
    let n_plain = plain.track(&frame, 640, 480, 1280)?.len();
    let n_base = base.track(&frame, 640, 480, 1280)?.len();
    let (mut t_ours, mut t_plain, mut t_base) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..a.iterations + 20 {
        let t0 = Instant::now();
        std::hint::black_box(
            ours.track(std::hint::black_box(&frame), 640, 480, 1280)?
                .len(),
        );
        let t1 = Instant::now();
        std::hint::black_box(
            base.track(std::hint::black_box(&frame), 640, 480, 1280)?
                .len(),
        );
        let t2 = Instant::now();
        std::hint::black_box(
            plain
                .track(std::hint::black_box(&frame), 640, 480, 1280)?
                .len(),
        );
        let t3 = Instant::now();
        if i >= 20 {
            t_ours.push((t1 - t0).as_secs_f64() * 1e6);
            t_base.push((t2 - t1).as_secs_f64() * 1e6);
            t_plain.push((t3 - t2).as_secs_f64() * 1e6);
        }
    }
    // copy bandwidth: 64 MiB copied 8 times
    let src = vec![1u8; 64 << 20];
    let mut dst = vec![0u8; 64 << 20];
    let t0 = Instant::now();
    for _ in 0..8 {
        dst.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&dst);
    }
    let bw = (8 * src.len()) as f64 / t0.elapsed().as_secs_f64();
    let bound_us = frame.len() as f64 / bw * 1e6;
    t_ours.sort_by(f64::total_cmp);
    t_base.sort_by(f64::total_cmp);
    t_plain.sort_by(f64::total_cmp);
    let (om, op) = (quantile(&t_ours, 0.5), quantile(&t_ours, 0.99));
    let (pm, pp) = (quantile(&t_plain, 0.5), quantile(&t_plain, 0.99));
    let (bm, bp) = (quantile(&t_base, 0.5), quantile(&t_base, 0.99));
    println!(
        "640x480 YUYV frame, six blobs; {} frames each, interleaved",
        a.iterations
    );
    println!(
        "{:<18} {:>10} {:>10} {:>7}",
        "tracker", "median µs", "p99 µs", "blobs"
    );
    println!(
        "{:<18} {:>10.1} {:>10.1} {:>7}",
        if ours.prefilter_active() {
            "dualcam CMVision"
        } else {
            "dualcam (no SIMD)"
        },
        om,
        op,
        n_ours
    );
    println!(
        "{:<18} {:>10.1} {:>10.1} {:>7}",
        "  no prefilter", pm, pp, n_plain
    );
    println!(
        "{:<18} {:>10.1} {:>10.1} {:>7}",
        "OpenCV baseline", bm, bp, n_base
    );
    println!(
        "{:<18} {:>10.1} {:>10} {:>7}",
        "bandwidth bound", bound_us, "", ""
    );
    println!(
        "no prefilter / prefilter = {:.2}x (median); baseline / ours = {:.1}x; ours / bound = {:.1}x; copy bandwidth {:.2} GB/s",
        pm / om,
        bm / om,
        om / bound_us,
        bw / 1e9
    );
    // cold frames, as in the live set: each frame comes from a ring larger than the caches
    // (another process wrote it, or a DMA), so every frame is read from memory
    let ring: Vec<Vec<u8>> = (0..32).map(|_| frame.clone()).collect();
    let (mut c_ours, mut c_plain) = (Vec::new(), Vec::new());
    for i in 0..a.iterations {
        let f = &ring[i % ring.len()];
        let g = &ring[(i + ring.len() / 2) % ring.len()];
        let t0 = Instant::now();
        std::hint::black_box(ours.track(std::hint::black_box(f), 640, 480, 1280)?.len());
        let t1 = Instant::now();
        std::hint::black_box(plain.track(std::hint::black_box(g), 640, 480, 1280)?.len());
        let t2 = Instant::now();
        if i >= ring.len() {
            c_ours.push((t1 - t0).as_secs_f64() * 1e6);
            c_plain.push((t2 - t1).as_secs_f64() * 1e6);
        }
    }
    c_ours.sort_by(f64::total_cmp);
    c_plain.sort_by(f64::total_cmp);
    println!(
        "cold frames (a ring of {} frames, {:.1} MB): prefilter median {:.1} µs p99 {:.1}; no prefilter median {:.1} µs p99 {:.1}; ratio {:.2}x",
        ring.len(),
        (ring.len() * frame.len()) as f64 / 1e6,
        quantile(&c_ours, 0.5),
        quantile(&c_ours, 0.99),
        quantile(&c_plain, 0.5),
        quantile(&c_plain, 0.99),
        quantile(&c_plain, 0.5) / quantile(&c_ours, 0.5)
    );
    // the simulated cameras: a frame rendered from a pose, noise on, against the frame period
    let body = dualcam_camera::model::body_pose([0.25, 0.2, 1.2], [0.3, 0.05, -0.03]);
    for cam in [CameraId::Ground, CameraId::Onboard] {
        let mut r = Renderer::new(cam, Rig::default(), RenderConfig::default());
        let mut times = Vec::new();
        for i in 0..(a.iterations / 4).max(10) + 5 {
            let t0 = Instant::now();
            std::hint::black_box(r.render(&body, &mut frame).len());
            if i >= 5 {
                times.push(t0.elapsed().as_secs_f64() * 1e6);
            }
        }
        times.sort_by(f64::total_cmp);
        let (m, p) = (quantile(&times, 0.5), quantile(&times, 0.99));
        // cold: the caches flushed between frames by reading 32 MB, as 33 ms of the other
        // services do in the live set
        let evict = vec![1u8; 32 << 20];
        let mut cold = Vec::new();
        for i in 0..(a.iterations / 4).max(10) + 2 {
            std::hint::black_box(evict.iter().step_by(64).map(|&b| u64::from(b)).sum::<u64>());
            let t0 = Instant::now();
            std::hint::black_box(r.render(&body, &mut frame).len());
            if i >= 2 {
                cold.push(t0.elapsed().as_secs_f64() * 1e6);
            }
        }
        cold.sort_by(f64::total_cmp);
        println!(
            "render {:<8} cold caches: median {:>7.1} µs, p99 {:>7.1} µs",
            cam.as_str(),
            quantile(&cold, 0.5),
            quantile(&cold, 0.99)
        );
        println!(
            "render {:<8} median {:>7.1} µs, p99 {:>7.1} µs = {:.3} of the 33.3 ms frame period",
            cam.as_str(),
            m,
            p,
            p / 33_333.3
        );
    }
    Ok(())
}

fn core_ids() -> Vec<core_affinity::CoreId> {
    core_affinity::get_core_ids().unwrap_or_default()
}
