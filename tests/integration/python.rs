//! Controllers written in Python (`python/dualcam`, docs/python.md): the messages' layouts
//! and the ports against the Rust ones, the guide's swaps Rust → Python → Rust in a flying
//! hover with every pose transmitted exactly once, misbehaving Python laws refused by the
//! swap's gate while the Rust generation flies on, and a manifest whose controller is Python
//! started, checked and restarted by the supervisor.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Duration;

use crate::swap::{hover_set, swap};
use crate::util::{Collector, assert_consecutive, bin, ipc_of_run, python, repo, start_set};

/// `python ARGS` in the repository: exit code, stdout, stderr.
fn py(args: &[&str]) -> (Option<i32>, String, String) {
    let out = std::process::Command::new(python())
        .args(args)
        .current_dir(repo())
        .env("DUALCAM_BIN_DIR", bin("dualcam").parent().unwrap())
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The first difference between two JSON values, as a path and the two sides.
fn first_difference(path: &str, a: &serde_json::Value, b: &serde_json::Value) -> Option<String> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for k in x.keys().chain(y.keys()) {
                let (va, vb) = (x.get(k), y.get(k));
                match (va, vb) {
                    (Some(va), Some(vb)) => {
                        if let Some(d) = first_difference(&format!("{path}.{k}"), va, vb) {
                            return Some(d);
                        }
                    }
                    _ => return Some(format!("{path}.{k}: {va:?} against {vb:?}")),
                }
            }
            None
        }
        (Value::Array(x), Value::Array(y)) => {
            for i in 0..x.len().max(y.len()) {
                match (x.get(i), y.get(i)) {
                    (Some(va), Some(vb)) => {
                        // name an element by its name when it has one
                        let tag = va
                            .get("name")
                            .or_else(|| va.get("rust"))
                            .or_else(|| va.get("port"))
                            .and_then(|v| v.as_str())
                            .map_or(i.to_string(), str::to_string);
                        if let Some(d) = first_difference(&format!("{path}[{tag}]"), va, vb) {
                            return Some(d);
                        }
                    }
                    (va, vb) => return Some(format!("{path}[{i}]: {va:?} against {vb:?}")),
                }
            }
            None
        }
        _ if a == b => None,
        _ => Some(format!("{path}: {a} against {b}")),
    }
}

#[test]
fn the_python_messages_and_ports_are_the_rust_ones_field_by_field() {
    // every message: type name, size, alignment, and each field's name, offset, size, type
    let (code, out, err) = py(&["-m", "dualcam.messages"]);
    assert_eq!(code, Some(0), "{err}");
    let python: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let rust = serde_json::to_value(dualcam_ipc::layout::layouts()).unwrap();
    if let Some(d) = first_difference("messages", &rust, &python) {
        panic!("python/dualcam/messages.py has drifted from ipc_types (Rust against Python): {d}");
    }
    // the comparison sees a change: a field moved by one byte is found and named
    let mut moved = rust.clone();
    moved[1]["fields"][2]["offset"] = serde_json::json!(65);
    let d = first_difference("messages", &moved, &python).expect("a moved field is a difference");
    assert!(d.contains("PoseEstimate") && d.contains("method"), "{d}");
    // the controller's ports (topics, messages, QoS) as the Rust controller declares them,
    // with and without a predecessor to take over from
    for extra in [&[][..], &["--restore-from", "1", "--generation", "2"][..]] {
        let mut args = vec!["--mission", "deploy/missions/hover.toml"];
        args.extend_from_slice(extra);
        let rust = std::process::Command::new(bin("dualcam-controller"))
            .args(&args)
            .arg("--ports")
            .current_dir(repo())
            .output()
            .unwrap();
        assert!(rust.status.success());
        let rust: serde_json::Value = serde_json::from_slice(&rust.stdout).unwrap();
        let mut pargs = vec!["python/examples/pd.py", "--ports"];
        pargs.extend_from_slice(&args);
        let (code, out, err) = py(&pargs);
        assert_eq!(code, Some(0), "{err}");
        let python: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        // Rust lists the polled port before the outputs, as Python does
        if let Some(d) = first_difference("ports", &rust, &python) {
            panic!("the Python controller's ports differ from the Rust one's ({extra:?}): {d}");
        }
    }
    // the heartbeat's QoS, which no controller port shows
    let (code, out, err) = py(&[
        "-c",
        "import json, dualcam.service as s; print(json.dumps(s.HEARTBEAT.as_json()))",
    ]);
    assert_eq!(code, Some(0), "{err}");
    let hb: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(
        hb,
        serde_json::to_value(dualcam_runtime::Qos::HEARTBEAT).unwrap()
    );
    // a mission dualcam refuses is refused by the Python controller with dualcam's reason
    let bad = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(bad.path(), "[[step]]\nmode = \"take-off\"\nz = 50.0\n").unwrap();
    let (code, _, err) = py(&[
        "python/examples/pd.py",
        "--ports",
        "--mission",
        bad.path().to_str().unwrap(),
    ]);
    assert_eq!(code, Some(1));
    assert!(err.contains("outside the working volume"), "{err}");
    let (code, _, err) = py(&[
        "python/examples/pd.py",
        "--ports",
        "--mission",
        "deploy/missions/hover.toml",
        "--controller",
        "pd",
    ]);
    assert_eq!(code, Some(1));
    assert!(err.contains("a Python controller is its own law"), "{err}");
}

/// The `dualcam swap …` lines of the guide, in order.
fn guide_swaps() -> Vec<Vec<String>> {
    let guide = std::fs::read_to_string(repo().join("docs/python.md")).unwrap();
    guide
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("dualcam swap "))
        .map(|l| {
            l.split_whitespace()
                .skip(2)
                .take_while(|w| !w.starts_with('#'))
                .filter(|w| *w != "--run" && *w != "RUN")
                .map(str::to_string)
                .collect()
        })
        .collect()
}

#[test]
fn the_guides_swaps_fly_python_and_back_answering_every_pose_exactly_once() {
    let _heavy = crate::util::heavy();
    let swaps = guide_swaps();
    assert!(
        swaps.len() >= 2
            && swaps[0].iter().any(|w| w == "--python")
            && swaps.iter().any(|s| !s.iter().any(|w| w == "--python")),
        "docs/python.md swaps to Python and back: {swaps:?}"
    );
    let runs = tempfile::tempdir().unwrap();
    let (mut up, dir) = start_set(runs.path(), &hover_set(), "plant");
    let collector = Collector::start(ipc_of_run(&dir));
    crate::util::wait_for_hover(&ipc_of_run(&dir), Duration::from_secs(60));
    collector.watch.store(true, Ordering::Relaxed);
    // the guide's swaps, twice over: Rust → Python → Rust → Python → Rust
    let mut reports = Vec::new();
    let mut python_gens = Vec::new();
    let mut retried = 0;
    let plan: Vec<&Vec<String>> = swaps.iter().chain(swaps.iter()).collect();
    let mut i = 0;
    while i < plan.len() {
        let args: Vec<&str> = plan[i].iter().map(String::as_str).collect();
        let (code, r, err) = swap(&dir, &args);
        // a new generation that misses a deadline in shadow is aborted by the gate (a
        // loaded machine's); tried again, twice in the run at most
        let missed = r["message"]
            .as_str()
            .is_some_and(|m| m.contains("deadline(s) in shadow"));
        if code != Some(0) && missed && retried < 2 {
            eprintln!("swap {args:?} aborted, tried again: {}", r["message"]);
            retried += 1;
            continue;
        }
        assert_eq!(code, Some(0), "{args:?}: {r}\n{err}");
        if args.contains(&"--python") {
            python_gens.push(r["new_generation"].as_u64().unwrap() as u32);
        }
        reports.push(r);
        i += 1;
    }
    std::thread::sleep(Duration::from_millis(500));
    // the Python generations' own words, read before the set ends
    let log = std::fs::read_to_string(dir.join("logs/controller.log")).unwrap();
    let seen = collector.finish();
    let (st, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(st.success());
    for g in &python_gens {
        assert!(
            log.contains(&format!("controller@{g} ready")),
            "generation {g} is the Python one: {log}"
        );
    }
    let first = reports[0]["switch_seq"].as_u64().unwrap();
    let last = reports.last().unwrap()["switch_seq"].as_u64().unwrap();
    // every valid pose from a second before the first switch to the last was answered by
    // exactly one transmitted command, Python's or Rust's, none missing between
    crate::util::assert_flown_once_between(&seen, first, last);
    // each switch is exact: the old generation up to the frame before, the new one from it
    for r in &reports {
        let (old, new, s) = (
            r["old_generation"].as_u64().unwrap() as u32,
            r["new_generation"].as_u64().unwrap() as u32,
            r["switch_seq"].as_u64().unwrap(),
        );
        assert_eq!(seen.emitted[&(s - 1)][0].generation, old, "{r}");
        assert_eq!(seen.emitted[&s][0].generation, new, "{r}");
    }
    // the Python generations flew: a third of a second or more each
    for g in &python_gens {
        let flown = seen
            .emitted
            .values()
            .filter(|a| a[0].generation == *g)
            .count();
        assert!(flown >= 10, "generation {g} (Python) flew {flown} frames");
    }
    assert_eq!(seen.failsafe, 0, "no failsafe over the swaps");
    assert!(seen.worst < 0.15, "the vehicle strayed {:.3} m", seen.worst);
}

/// A law in Python that misbehaves as `body` says, from its 15th pose on (after its start
/// and its take-over, in shadow).
fn bad_law(dir: &Path, name: &str, body: &str) -> PathBuf {
    let path = dir.join(format!("{name}.py"));
    let text = format!(
        "import math, sys, time\n\
         from dualcam.controller import Law, run\n\
         class Bad(Law):\n\
         \x20   n = 0\n\
         \x20   def step(self, est, sp, dt):\n\
         \x20       self.n += 1\n\
         \x20       if self.n > 15:\n\
         \x20           {body}\n\
         \x20       return [self.vehicle.g, 0.0, 0.0, 0.0]\n\
         sys.exit(run(Bad))\n"
    );
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_misbehaving_python_law_is_refused_by_name_and_the_rust_one_flies_on() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let (mut up, dir) = start_set(runs.path(), &hover_set(), "plant");
    let collector = Collector::start(ipc_of_run(&dir));
    crate::util::wait_for_hover(&ipc_of_run(&dir), Duration::from_secs(60));
    collector.watch.store(true, Ordering::Relaxed);
    // a divergence bound the hover's good laws keep (the bad ones must be caught for what
    // they do, not for differing from backstepping)
    let bound = "50,200,200,50";
    for (name, body, says) in [
        ("raises", "raise RuntimeError('a bug in the law')", "exited"),
        ("nan", "return [math.nan] * 4", "sent an invalid command"),
        ("hangs", "time.sleep(3600)", "stalled"),
        ("late", "time.sleep(0.12)", "|"),
    ] {
        let script = bad_law(runs.path(), name, body);
        let (code, r, err) = swap(
            &dir,
            &[
                "--python",
                script.to_str().unwrap(),
                "--max-divergence",
                bound,
                "--shadow-frames",
                "60",
            ],
        );
        assert_eq!(code, Some(1), "{name}: {r}\n{err}");
        assert_eq!(r["ok"], false, "{name}: {r}");
        let msg = r["message"].as_str().unwrap_or_default();
        // a law slower than the frames is found falling behind, or skipping poses
        let named = if says == "|" {
            msg.contains("stalled") || msg.contains("unanswered")
        } else {
            msg.contains(says)
        };
        assert!(
            named && msg.contains("generation 1 keeps flying"),
            "{name}: the abort names why ({says}): {msg}"
        );
        assert_eq!(r["switch_seq"], 0, "{name}: no switch happened: {r}");
    }
    // a raising law's traceback is in the controller's log, for its author
    let log = std::fs::read_to_string(dir.join("logs/controller.log")).unwrap();
    assert!(log.contains("RuntimeError: a bug in the law"), "{log}");
    std::thread::sleep(Duration::from_millis(300));
    let seen = collector.finish();
    let (st, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(st.success());
    // generation 1 flew every frame; nothing of the bad laws reached the vehicle
    for (q, a) in &seen.emitted {
        assert_eq!(a.len(), 1, "seq {q}");
        assert_eq!(a[0].generation, 1, "seq {q}");
    }
    let sent: Vec<u64> = seen.emitted.keys().copied().filter(|q| *q > 60).collect();
    assert_consecutive(&sent, "");
    assert_eq!(seen.failsafe, 0);
    assert!(seen.worst < 0.15, "the vehicle strayed {:.3} m", seen.worst);
}

#[test]
fn a_manifests_python_controller_is_checked_started_and_restarted() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let text = hover_set().replace(
        "binary = \"dualcam-controller\"\nargs = [\"--controller\", \"backstepping\", ",
        "binary = \"python\"\nrole = \"controller\"\nargs = [\"python/examples/pd.py\", ",
    );
    assert!(text.contains("role = \"controller\""), "{text}");
    // the dry run asks the Python controller for its ports, as any service's
    let manifest = runs.path().join("python.toml");
    std::fs::write(&manifest, &text).unwrap();
    let (ok, out, err) = crate::util::dry_run(&manifest);
    assert!(ok, "{out}\n{err}");
    // a Python service needs its role, and its script
    for (from, to, says) in [
        ("role = \"controller\"\n", "", "names the service it plays"),
        (
            "python/examples/pd.py",
            "python/examples/nosuch.py",
            "does not exist",
        ),
        (
            "role = \"controller\"",
            "role = \"camera\"",
            "is not a role",
        ),
    ] {
        let bad = runs.path().join("bad.toml");
        std::fs::write(&bad, text.replace(from, to)).unwrap();
        let (ok, out, err) = crate::util::dry_run(&bad);
        assert!(!ok && err.contains(says), "{from} → {to}: {out}\n{err}");
    }
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let ipc = ipc_of_run(&dir);
    crate::util::wait_for_hover(&ipc, Duration::from_secs(60));
    let pid = crate::util::pid_of(&dir, "controller").expect("the controller's pid");
    // SAFETY: kill with a pid of the set's own controller.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
    crate::util::wait_until(Duration::from_secs(20), "the restart", || {
        crate::util::ready_count(&dir, "controller") >= 2
    });
    // the restarted Python controller flies the hover again: 3 s of its own commands
    let new_pid = crate::util::pid_of(&dir, "controller").expect("the new pid");
    assert_ne!(new_pid, pid);
    crate::util::Beats::of_run(&dir).wait_produced(
        "controller@1",
        Some(new_pid),
        90,
        Duration::from_secs(30),
    );
    crate::util::wait_for_hover(&ipc, Duration::from_secs(60));
    let (st, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(st.success());
    let log = std::fs::read_to_string(dir.join("logs/controller.log")).unwrap();
    assert_eq!(
        log.matches("controller@1 ready").count(),
        2,
        "started and restarted: {log}"
    );
    // its summary line at the end: the mission's second step (the hover) being flown
    let summary = log
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .expect("the Python controller's summary");
    assert_eq!(summary["exit"], "terminated", "{summary}");
    assert_eq!(summary["mission_step"], 1, "{summary}");
    assert!(summary["commands"].as_u64().unwrap() >= 90, "{summary}");
}

#[test]
fn bench_python_measures_both_laws_in_one_run_and_misses_no_cycle() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(bin("dualcam"))
        .args([
            "bench",
            "python",
            "--phase-s",
            "2",
            "--swaps",
            "2",
            "--runs",
        ])
        .arg(runs.path())
        .current_dir(repo())
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    // both laws flew their phase (2 s at 30 Hz) and were measured; the ratios are reported
    // (a benchmark's figures, not judged here)
    for law in ["rust_pd", "python"] {
        let p = &v[law];
        assert!(p["frames"].as_u64().unwrap() >= 40, "{law}: {v}");
        for k in ["e2e_p50_us", "controller_p50_us", "cpu_share"] {
            let x = p[k].as_f64().unwrap_or(f64::NAN);
            assert!(x.is_finite() && x > 0.0, "{law}.{k}: {v}");
        }
    }
    assert!(stdout.contains("controller p50"), "{stdout}");
    assert_eq!(v["missed_cycles"], 0, "{v}");
    assert_eq!(v["transmitted_twice"], 0, "{v}");
    assert_eq!(v["failsafe_actuations"], 0, "{v}");
}

#[test]
fn a_python_pose_filter_sits_between_the_estimator_and_the_controller() {
    let _heavy = crate::util::heavy();
    let runs = tempfile::tempdir().unwrap();
    let controller = "args = [\"--controller\", \"backstepping\", ";
    let mut text = hover_set().replace(
        controller,
        "args = [\"--pose-topic\", \"pose/filtered\", \"--controller\", \"backstepping\", ",
    );
    assert!(text.contains("pose/filtered"), "{text}");
    text.push_str(
        "\n[[service]]\nname = \"filter\"\nbinary = \"python\"\nrole = \"service\"\n\
         args = [\"python/examples/pose_filter.py\", \"--alpha\", \"0.7\"]\nafter = [\"estimator\"]\n",
    );
    let manifest = runs.path().join("filtered.toml");
    std::fs::write(&manifest, &text).unwrap();
    // the graph: the controller's poses now come from the filter, which the dry run finds
    let (ok, out, err) = crate::util::dry_run(&manifest);
    assert!(ok, "{out}\n{err}");
    let wired = out
        .lines()
        .find(|l| l.trim_start().starts_with("pose/filtered "))
        .unwrap_or_default();
    assert!(wired.ends_with("filter -> controller"), "{out}");
    assert!(
        out.contains("python/examples/pose_filter.py --alpha 0.7"),
        "{out}"
    );
    let (mut up, dir) = start_set(runs.path(), &text, "filter");
    let collector = Collector::start(ipc_of_run(&dir));
    crate::util::wait_for_hover(&ipc_of_run(&dir), Duration::from_secs(60));
    collector.watch.store(true, Ordering::Relaxed);
    // a second filter joined by hand (the guide's --run) on a topic of its own, ended by
    // SIGTERM: its summary says what it forwarded
    let mut by_hand = dualcam_runtime::child::ChildGuard::spawn(
        "pose_filter.py",
        std::process::Command::new(python())
            .args(["python/examples/pose_filter.py", "--run"])
            .arg(&dir)
            .args(["--output", "pose/mine"])
            .current_dir(repo())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null()),
    )
    .unwrap();
    let mut stdout = by_hand.inner().unwrap().stdout.take().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let (status, killed) = by_hand.stop(Duration::from_secs(10)).unwrap();
    assert!(
        status.success() && !killed,
        "{status:?}, SIGKILLed: {killed}"
    );
    let mut line = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut line).unwrap();
    let mine: serde_json::Value = serde_json::from_str(line.trim()).unwrap_or_default();
    assert_eq!(mine["exit"], "terminated", "{line}");
    assert!(mine["forwarded"].as_u64().unwrap_or(0) > 30, "{mine}");
    let seen = collector.finish();
    let (st, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(st.success());
    let summary = |name: &str| {
        let log = std::fs::read_to_string(dir.join(format!("logs/{name}.log"))).unwrap();
        log.lines()
            .rev()
            .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .unwrap_or_else(|| panic!("no summary in {name}'s log: {log}"))
    };
    let filtered = summary("filter")["forwarded"].as_u64().unwrap();
    let commands = summary("controller")["commands"].as_u64().unwrap();
    // every command was made from a filtered pose: the controller read nothing else
    assert!(
        commands > 90 && commands <= filtered,
        "{commands} commands from {filtered} filtered poses"
    );
    // and it flew on them: the hover held, every frame transmitted once
    let sent: Vec<u64> = seen.emitted.keys().copied().collect();
    assert!(sent.len() > 80, "{} frames", sent.len());
    assert_consecutive(&sent[5..], "");
    assert!(seen.worst < 0.15, "the vehicle strayed {:.3} m", seen.worst);
}

/// The Python PD example and the library's mission executor, stepped on the estimates
/// `ests` (each [x, y, z, vx, vy, vz, roll, pitch, yaw, p, q, r], 1/30 s apart): per step
/// u1..u4, the mode, and the attitude set-point's (valid, roll, pitch, yaw rate).
fn python_flight(ests: &[[f64; 12]]) -> Vec<serde_json::Value> {
    let program = r#"
import importlib.util, json, sys
from dualcam import controller as c
spec = importlib.util.spec_from_file_location("pd", "python/examples/pd.py")
pd = importlib.util.module_from_spec(spec); spec.loader.exec_module(pd)
plan = c.load_plan("deploy/missions/hover.toml", None)
v = plan["vehicle"]
law = pd.Pd(c.Vehicle(**{k: v[k] for k in ("mass", "arm", "ix", "iy", "iz", "c", "g", "fmax", "lo", "hi")}))
f = c.Flight(plan, law)
out = []
for e in json.load(sys.stdin):
    est = c.Estimate(e[0:3], e[3:6], e[6:9], e[9:12], [0.0, 0.0, 0.0])
    u = f.step(est, 1.0 / 30.0)
    cmd = c.m.ControlCommand()
    c.attitude_setpoint(cmd, u, law.tilt_target(), est, f.sp)
    a = cmd.attitude
    out.append({"u": u, "mode": f.mode, "attitude": [a.valid, a.roll, a.pitch, a.yaw_rate]})
print(json.dumps(out))
"#;
    let mut child = std::process::Command::new(python())
        .args(["-c", program])
        .current_dir(repo())
        .env("DUALCAM_BIN_DIR", bin("dualcam").parent().unwrap())
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(serde_json::to_string(ests).unwrap().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_python_pd_and_executor_command_what_the_rust_ones_command() {
    use dualcam_controller::flight::Flight;
    use dualcam_controller::mission::Mission;
    use dualcam_controller::pd::{Pd, PdGains};
    use dualcam_model::QuadParams;
    use nalgebra::Vector3;
    // a take-off from the stand and a hover, with a drift, a wobble and a gust: every branch
    // of the PD (the tilt bound included) and the executor's take-off ramp, settling and
    // hover
    let ests: Vec<[f64; 12]> = (0..240)
        .map(|i| {
            let t = f64::from(i) / 30.0;
            let z = (0.8 + 0.1 * t).min(1.0);
            let x = 0.6 * (-t).exp() + 0.01 * (3.0 * t).sin();
            [
                x,
                -0.2 * (-t).exp(),
                z,
                // a gust's 10 frames at 2.5 m/s ask for more than the tilt bound
                -0.6 * (-t).exp() + if (100..110).contains(&i) { 2.5 } else { 0.0 },
                0.2 * (-t).exp(),
                if z < 1.0 { 0.1 } else { 0.0 },
                0.02 * (2.0 * t).sin(),
                -0.03 * (2.0 * t).cos(),
                0.1 * (0.5 * t).sin(),
                0.01,
                -0.02,
                0.005,
            ]
        })
        .collect();
    let python = python_flight(&ests);
    let p = QuadParams::PAPER;
    let mission = Mission::load(&repo().join("deploy/missions/hover.toml")).unwrap();
    let mut rust = Flight::new(p, mission, Box::new(Pd::new(p, PdGains::default())));
    let mut modes = std::collections::BTreeSet::new();
    let mut bounded = false;
    for (i, (e, py)) in ests.iter().zip(&python).enumerate() {
        let est = dualcam_model::estimate::Estimate {
            position: Vector3::new(e[0], e[1], e[2]),
            velocity: Vector3::new(e[3], e[4], e[5]),
            euler: Vector3::new(e[6], e[7], e[8]),
            euler_rates: Vector3::new(e[9], e[10], e[11]),
            disturbance: Vector3::zeros(),
        };
        let out = rust.step(&est, 1.0 / 30.0);
        let pu: Vec<f64> = py["u"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for (k, (a, b)) in pu.iter().zip(out.u).enumerate() {
            assert!(
                (a - b).abs() < 1e-9,
                "step {i}: u{} Python {a} against Rust {b}",
                k + 1
            );
        }
        assert_eq!(py["mode"], out.mode as u8, "step {i}");
        modes.insert(out.mode as u8);
        let a = &py["attitude"];
        assert_eq!(a[0], out.attitude.valid, "step {i}");
        for (j, r) in [out.attitude.roll, out.attitude.pitch, out.attitude.yaw_rate]
            .iter()
            .enumerate()
        {
            let v = a[j + 1].as_f64().unwrap();
            assert!(
                (v - r).abs() < 1e-9,
                "step {i}: attitude {j}: {v} against {r}"
            );
        }
        bounded |= (out.attitude.pitch.abs() - 20f64.to_radians()).abs() < 1e-12;
    }
    // the take-off and the hover were both flown, and the tilt bound was reached
    assert!(modes.contains(&1) && modes.contains(&2), "{modes:?}");
    assert!(bounded, "the tilt bound was never reached");
}
