//! `dualcam swap`: hot-swap a controller of the running set. The supervisor starts the new
//! generation from the active one's state, shadows it, has the transmitter switch at a named
//! frame and stops the old one, or aborts and keeps the old one flying; this command prints
//! its progress and exits 1 when the swap was refused or aborted.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use dualcam_controller::config::ControllerConfig;
use dualcam_ipc::{
    ControllerKind, SupervisorOp, SupervisorRequest, SupervisorResponse, fixed_name, fixed_text,
    text_str,
};

use dualcam_client::run::{RunArg, request};

/// `dualcam swap`.
#[derive(Debug, Args)]
pub struct SwapArgs {
    /// The controller service to swap (its manifest name).
    #[arg(default_value = "controller")]
    pub service: String,
    /// A controller config (TOML: `controller` and gains, see
    /// `services/controller/src/config.rs`) for the new generation.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The new generation's binary (default: the running one's).
    #[arg(long)]
    pub binary: Option<PathBuf>,
    /// A controller written in Python (a script of `python/dualcam`'s controller, such as
    /// python/examples/pd.py) for the new generation, run by the repository's Python
    /// (target/pyenv) or by `--binary`; see docs/python.md.
    #[arg(long, conflicts_with_all = ["controller", "config"])]
    pub python: Option<PathBuf>,
    /// The new generation's controller: pd, backstepping or feedback-linearising (default:
    /// the config's, else the running one's).
    #[arg(long, value_parser = dualcam_model::kind::parse)]
    pub controller: Option<ControllerKind>,
    /// The new generation's mission (default: the running one's).
    #[arg(long)]
    pub mission: Option<PathBuf>,
    /// Healthy shadow frames in a row before the switch (default: the supervisor's, 30).
    #[arg(long)]
    pub shadow_frames: Option<u32>,
    /// The divergence bound |u_new − u_old| per channel, `u1,u2,u3,u4` (default: the
    /// supervisor's).
    #[arg(long, value_parser = parse_bound)]
    pub max_divergence: Option<Bound>,
    /// Give up waiting for the supervisor after this long, s.
    #[arg(long, default_value_t = 60.0, value_parser = dualcam_runtime::args::parse_seconds)]
    pub timeout_s: f64,
    /// Print the final report as one JSON line.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub run: RunArg,
}

/// Four per-channel bounds.
#[derive(Debug, Clone, Copy)]
pub struct Bound(pub [f64; 4]);

fn parse_bound(s: &str) -> Result<Bound, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{s:?}: {e}; give four numbers u1,u2,u3,u4"))?;
    let arr: [f64; 4] = v
        .try_into()
        .map_err(|v: Vec<f64>| format!("{s:?} has {} numbers; give four: u1,u2,u3,u4", v.len()))?;
    if arr.iter().any(|x| !x.is_finite() || *x <= 0.0) {
        return Err(format!("{s:?}: every bound must be a positive number"));
    }
    Ok(Bound(arr))
}

fn absolute(p: &Path, what: &str) -> anyhow::Result<String> {
    let abs = std::fs::canonicalize(p)
        .with_context(|| format!("--{what} {}: no such file", p.display()))?;
    let s = abs.to_string_lossy().into_owned();
    if s.len() >= dualcam_ipc::PATH_BYTES {
        bail!(
            "--{what} {}: the path is longer than {} bytes",
            abs.display(),
            dualcam_ipc::PATH_BYTES - 1
        );
    }
    Ok(s)
}

fn report_json(r: &SupervisorResponse) -> serde_json::Value {
    let s = &r.swap;
    serde_json::json!({
        "ok": r.ok == 1,
        "message": text_str(&r.message),
        "old_generation": s.old_generation,
        "new_generation": s.new_generation,
        "pid": s.pid,
        "shadow_compared": s.shadow_compared,
        "shadow_healthy": s.shadow_healthy,
        "divergence": s.divergence,
        "switch_seq": s.switch_seq,
        "switch_jump": s.switch_jump,
        "ready_ms": s.ready_ms,
        "total_ms": s.total_ms,
    })
}

/// Runs `dualcam swap`.
pub fn run(a: SwapArgs) -> anyhow::Result<()> {
    let mut req = SupervisorRequest {
        op: SupervisorOp::Swap as u8,
        name: fixed_name(&a.service),
        ..Default::default()
    };
    let mut kind: Option<ControllerKind> = a.controller;
    if let Some(c) = &a.config {
        let cfg = ControllerConfig::load(c).map_err(|e| anyhow::anyhow!("--config {e}"))?;
        match (kind, cfg.controller) {
            (Some(k), Some(ck)) if k != ck => bail!(
                "--controller {k:?} and --config {} (controller = {ck:?}) disagree: give one",
                c.display()
            ),
            (None, ck) => kind = ck,
            _ => {}
        }
        req.config = fixed_text(&absolute(c, "config")?);
    }
    if let Some(b) = &a.binary {
        req.binary = fixed_text(&absolute(b, "binary")?);
    }
    if let Some(p) = &a.python {
        if p.extension().is_none_or(|e| e != "py") {
            bail!(
                "--python {}: give a Python script (a .py file)",
                p.display()
            );
        }
        req.script = fixed_text(&absolute(p, "python")?);
    }
    if let Some(m) = &a.mission {
        dualcam_controller::mission::Mission::load(m)
            .map_err(|e| anyhow::anyhow!("--mission {e}"))?;
        req.mission = fixed_text(&absolute(m, "mission")?);
    }
    req.controller = kind.map_or(0, |k| k as u8 + 1);
    req.shadow_frames = a.shadow_frames.unwrap_or(0);
    if let Some(Bound(b)) = a.max_divergence {
        req.max_divergence = b;
    }
    let json = a.json;
    let r = request(
        &a.run,
        req,
        Duration::from_secs_f64(a.timeout_s.max(1.0)),
        |p| {
            if !json {
                println!("{}", text_str(&p.message));
            }
        },
    )?;
    if json {
        println!("{}", report_json(&r));
    } else {
        println!("{}", text_str(&r.message));
    }
    if r.ok != 1 {
        bail!("{}", text_str(&r.message));
    }
    Ok(())
}
