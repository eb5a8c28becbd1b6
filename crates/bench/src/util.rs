//! Helpers shared by subcommands.

use std::path::PathBuf;

use anyhow::{Context, bail};

/// The path of a sibling binary of this executable (all workspace binaries are built into
/// one directory).
pub fn sibling_binary(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the dualcam executable")?;
    let dir = exe
        .parent()
        .context("the dualcam executable has no parent directory")?;
    let path = dir.join(name);
    if !path.is_file() {
        bail!(
            "binary {} not found next to {}; build all binaries with \
             `cargo build --release --workspace --bins`",
            path.display(),
            exe.display()
        );
    }
    Ok(path)
}

/// A per-run iceoryx2 setup: deployment `<kind>-<pid>`, its own prefix, and a root under
/// /tmp, so a run never meets another's services.
pub fn isolated_ipc(kind: &str) -> dualcam_runtime::IpcArgs {
    let name = format!("{kind}-{}", std::process::id());
    let root = PathBuf::from(format!("/tmp/dualcam-{name}/"));
    dualcam_runtime::IpcArgs::isolated(&name, root)
}

/// A progress bar on stderr with the time elapsed and left, for a job of `len` steps;
/// hidden (drawing nothing) when stderr is not a terminal, so logs and pipes stay clean.
pub fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    progress_on(
        len,
        what,
        std::io::IsTerminal::is_terminal(&std::io::stderr()),
    )
}

/// [`progress`], drawn or not as `terminal` says.
pub fn progress_on(len: u64, what: &str, terminal: bool) -> indicatif::ProgressBar {
    if !terminal {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:30}] {pos}/{len}  {elapsed} elapsed, {eta} left",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .progress_chars("=> ");
    pb.set_style(style);
    pb.set_message(what.to_string());
    pb
}

/// The command line, as typed (the program named `dualcam`).
pub fn command_line() -> String {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    args.insert(0, "dualcam".into());
    args.join(" ")
}

/// The kernel, the CPU model and the cpuidle driver (what decides how a core wakes).
pub fn machine_description() -> String {
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .map(|s| s.trim().to_string())
            .ok()
    };
    let kernel = read("/proc/sys/kernel/osrelease").unwrap_or_else(|| "?".into());
    let cpu = read("/proc/cpuinfo")
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "?".into());
    let idle =
        read("/sys/devices/system/cpu/cpuidle/current_driver").unwrap_or_else(|| "unknown".into());
    format!("Linux {kernel}, {cpu}, cpuidle driver {idle}")
}

/// The versions the benchmarks' reports name: dualcam, the iceoryx2 that Cargo.lock
/// resolved, and the compiler that built this binary.
pub fn versions() -> String {
    format!(
        "dualcam {}, iceoryx2 {}, {}",
        env!("CARGO_PKG_VERSION"),
        env!("DUALCAM_ICEORYX2_VERSION"),
        env!("DUALCAM_RUSTC_VERSION")
    )
}

/// Runs lock-step scenarios on every core, a progress bar labelled `label` on a terminal;
/// the results in the jobs' order.
pub fn run_scenarios(
    jobs: &[dualcam_sim::Scenario],
    label: &str,
) -> anyhow::Result<Vec<dualcam_sim::RunResult>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get());
    let pb = progress(jobs.len() as u64, label);
    let mut out: Vec<(usize, dualcam_sim::RunResult)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| -> anyhow::Result<Vec<(usize, dualcam_sim::RunResult)>> {
                    let mut out = Vec::new();
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let Some(sc) = jobs.get(k) else { break };
                        out.push((k, dualcam_sim::run_any(sc)?));
                        pb.inc(1);
                    }
                    Ok(out)
                })
            })
            .collect();
        let mut all = Vec::new();
        for h in handles {
            all.extend(
                h.join()
                    .map_err(|_| anyhow::anyhow!("a simulation thread panicked"))??,
            );
        }
        Ok::<_, anyhow::Error>(all)
    })?;
    pb.finish_and_clear();
    out.sort_by_key(|x| x.0);
    Ok(out.into_iter().map(|x| x.1).collect())
}

#[cfg(test)]
mod progress_tests {
    #[test]
    fn a_bar_off_a_terminal_is_hidden_and_on_one_counts() {
        let off = super::progress_on(10, "x", false);
        assert!(off.is_hidden());
        let on = super::progress_on(10, "x", true);
        on.inc(3);
        assert_eq!(on.position(), 3);
        assert_eq!(on.length(), Some(10));
        on.finish_and_clear();
    }
}
