//! `dualcam up` on the default manifest: the set starts with no false hang, flies, survives a
//! `kill -9` of a service (restarted and producing again), stops cleanly on SIGTERM and
//! leaves nothing behind; manifest errors start nothing; a killed supervisor takes its set
//! down safely; systemd hears READY, WATCHDOG and STOPPING.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dualcam_runtime::child::ChildGuard;
use dualcam_supervisor::events::{Event, RestartReason};

use crate::util::{
    Beats, bin, events_of, pid_of, repo, run_to_end, start_set, wait_event, wait_for_run,
    wait_until,
};

use dualcam_runtime::proc::exists as alive;

fn hung_events(events: &[Event]) -> Vec<&Event> {
    events
        .iter()
        .filter(|e| matches!(e, Event::Hung { .. }))
        .collect()
}

fn restarted(name: &str) -> impl Fn(&Event) -> bool + '_ {
    move |e| matches!(e, Event::Restart { service, .. } if service == name)
}

#[test]
fn dualcam_up_flies_the_sim_set_restarts_a_killed_service_and_cleans_up() {
    let runs = tempfile::tempdir().unwrap();
    let mut up = ChildGuard::spawn(
        "up",
        Command::new(bin("dualcam"))
            .args([
                "up",
                "deploy/sim.toml",
                "--runs",
                runs.path().to_str().unwrap(),
            ])
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let mut out = up.inner().unwrap().stdout.take().unwrap();
    // the run directory appears; wait until every service is up
    let run_dir = wait_for_run(runs.path(), Duration::from_secs(60));
    let events = wait_event(&run_dir, Duration::from_secs(60), "set ready", |e| {
        matches!(e, Event::SetReady { .. })
    });
    // the bug this guards: healthy services replaced right after a slow start
    assert!(hung_events(&events).is_empty(), "{events:?}");
    let mut beats = Beats::of_run(&run_dir);
    // flying: the transmitter forwards commands for a few seconds of frames
    beats.wait_produced("transmitter", None, 90, Duration::from_secs(30));
    let pid = pid_of(&run_dir, "estimator").expect("the estimator's pid");
    // SAFETY: kill(2) on a pid of our own child's child.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
    wait_event(
        &run_dir,
        Duration::from_secs(20),
        "estimator restarted",
        restarted("estimator"),
    );
    let new_pid = pid_of(&run_dir, "estimator").unwrap();
    assert_ne!(new_pid, pid);
    // the new estimator produces poses
    beats.wait_produced("estimator", Some(new_pid), 60, Duration::from_secs(30));
    drop(beats);
    // dualcam status: every service up, the estimator restarted once
    let runs_arg = runs.path().to_str().unwrap();
    let out_status = Command::new(bin("dualcam"))
        .args(["status", "--runs", runs_arg])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out_status.stdout).into_owned();
    assert!(
        out_status.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out_status.stderr)
    );
    assert_eq!(
        text.lines()
            .filter(|l| l.split_whitespace().nth(3) == Some("up"))
            .count(),
        8,
        "{text}"
    );
    let est_line = text.lines().find(|l| l.starts_with("estimator")).unwrap();
    assert_eq!(est_line.split_whitespace().nth(4), Some("1"), "{text}");
    // dualcam restart: a named service is replaced; an unknown name is refused
    let (code, err) = run_to_end(
        "dualcam",
        &["restart", "camera-onboard", "--runs", runs_arg],
    );
    assert_eq!(code, Some(0), "{err}");
    let (code, err) = run_to_end("dualcam", &["restart", "nope", "--runs", runs_arg]);
    assert_eq!(code, Some(1));
    assert!(err.contains("no service \"nope\""), "{err}");
    wait_event(
        &run_dir,
        Duration::from_secs(20),
        "camera-onboard restarted on request",
        |e| matches!(e, Event::Restart { service, reason: RestartReason::Requested, .. } if service == "camera-onboard"),
    );
    let (status, killed) = up.stop(Duration::from_secs(20)).expect("dualcam up ends");
    let mut text = String::new();
    std::io::Read::read_to_string(&mut out, &mut text).unwrap();
    assert!(status.success() && !killed, "{status}\n{text}");
    assert!(
        text.contains("--- summary ---") && text.contains("run directory"),
        "{text}"
    );
    let summary = crate::util::run_summary(&run_dir);
    assert_eq!(summary["stopped_by"], "signal", "{summary}");
    // the default manifest holds the CPUs' wake-up latency at 0 µs while it runs (root here)
    let qos = &summary["cpu_dma_latency"];
    assert_eq!(qos["requested_us"], 0, "{summary}");
    assert_eq!(qos["held"], true, "{summary}");
    assert_eq!(qos["effective_us"], 0, "{summary}");
    let events = events_of(&run_dir);
    assert!(
        events.iter().any(|e| matches!(
            e,
            Event::CpuLatency {
                requested_us: 0,
                held: true,
                ..
            }
        )),
        "the event log says so: {events:?}"
    );
    // no false hang in the whole run, and every service has its start-up time
    assert!(hung_events(&events).is_empty(), "{events:?}");
    for s in summary["services"].as_array().unwrap() {
        assert_eq!(s["hangs"], 0, "{summary}");
        assert!(
            s["ready_ms"].as_f64().is_some_and(|ms| ms > 0.0),
            "{summary}"
        );
    }
    let est = summary["services"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == "estimator")
        .unwrap();
    assert_eq!(est["restarts"], 1, "{summary}");
    assert!(
        est["produced"].as_u64().unwrap() > 50,
        "the new estimator produces: {summary}"
    );
    // the transmitter forwarded 90 commands before the kill and the new estimator made 60
    // poses after: the poses compared with the truth are at least most of those
    assert!(
        summary["poses_compared"].as_u64().unwrap() > 120,
        "{summary}"
    );
    assert!(
        summary["tracking_error_cm_max"].as_f64().unwrap() < 2.0,
        "{summary}"
    );
    assert!(run_dir.join("latency.hlog").is_file() && run_dir.join("logs/plant.log").is_file());
    // dualcam latency reads the interval log back: every stage, and a plot
    let lat = Command::new(bin("dualcam"))
        .args(["latency", run_dir.to_str().unwrap()])
        .output()
        .unwrap();
    let lat_text = String::from_utf8_lossy(&lat.stdout);
    assert!(
        lat.status.success(),
        "{lat_text}{}",
        String::from_utf8_lossy(&lat.stderr)
    );
    for stage in dualcam_runtime::latency::STAGES {
        assert!(lat_text.contains(stage), "{stage} missing from\n{lat_text}");
    }
    assert!(run_dir.join("latency.png").is_file());
    // nothing left: no process of the set, no shared memory of its prefix
    let ipc = crate::util::ipc_of_run(&run_dir);
    assert!(
        dualcam_runtime::cleanup::shm_files(&ipc.iox_prefix).is_empty(),
        "shared memory left behind"
    );
    assert!(!ipc.iox_root.exists(), "the iceoryx2 root is left behind");
    for e in &events {
        if let Event::Start { service, pid } | Event::Restart { service, pid, .. } = e {
            assert!(!alive(*pid), "{service} (pid {pid}) still runs");
        }
    }
}

#[test]
fn manifest_errors_start_nothing_and_a_repository_manifest_checks() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[deployment]\nname = \"x\"\n[[service]]\nname = \"a\"\nbinary = \"dualcam-plant\"\ninstance = \"plant\"\nafter = [\"b\"]\n[[service]]\nname = \"b\"\nbinary = \"dualcam-transmitter\"\ninstance = \"transmitter\"\nafter = [\"a\"]\n").unwrap();
    let (code, err) = run_to_end(
        "dualcam",
        &[
            "up",
            bad.to_str().unwrap(),
            "--runs",
            dir.path().to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(1));
    assert!(err.contains("bad.toml") && err.contains("cycle"), "{err}");
    assert!(!dir.path().join("latest").exists(), "nothing was started");
    std::fs::write(
        &bad,
        "[deployment]\nname = \"x\"\n[[service]]\nname = \"a\"\nbinary = \"dualcam-nothing\"\n",
    )
    .unwrap();
    let (code, err) = run_to_end("dualcam", &["up", bad.to_str().unwrap(), "--dry-run"]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("service \"a\": binary") && err.contains("dualcam-nothing"),
        "{err}"
    );
    // the dry run asks each binary for its ports with the manifest's arguments, whose paths
    // are relative to where `dualcam up` runs: the repository (deploy/hardware.toml needs the
    // user's own rig and table: `realcam` makes them and runs its dry run)
    let (ok, _, err) = crate::util::dry_run(&repo().join("deploy/sim-real.toml"));
    assert!(ok, "{err}");
}

#[test]
fn dualcam_stop_ends_a_running_set() {
    let runs = tempfile::tempdir().unwrap();
    let manifest = runs.path().join("small.toml");
    std::fs::write(
        &manifest,
        "[deployment]\nname = \"small\"\n[[service]]\nname = \"transmitter\"\nbinary = \"dualcam-transmitter\"\n[[service]]\nname = \"plant\"\nbinary = \"dualcam-plant\"\nafter = [\"transmitter\"]\n",
    )
    .unwrap();
    let runs_arg = runs.path().to_str().unwrap();
    let text = std::fs::read_to_string(&manifest).unwrap();
    let (mut up, _) = start_set(runs.path(), &text, "plant");
    let (code, err) = run_to_end("dualcam", &["stop", "--runs", runs_arg]);
    assert_eq!(code, Some(0), "{err}");
    let status = up
        .wait_timeout(Duration::from_secs(15))
        .expect("dualcam up ends after dualcam stop");
    assert!(status.success());
    let run_dir = PathBuf::from(std::fs::read_to_string(runs.path().join("latest")).unwrap());
    let summary = crate::util::run_summary(&run_dir);
    assert_eq!(summary["stopped_by"], "dualcam stop", "{summary}");
}

#[test]
fn every_service_killed_in_turn_is_restarted_and_the_vehicle_stays_near_its_hover() {
    use dualcam_ipc::PlantState;
    use dualcam_runtime::{Qos, open_subscriber};
    use iceoryx2::prelude::*;
    let runs = tempfile::tempdir().unwrap();
    // the default set, flying the hover mission
    let text = std::fs::read_to_string(repo().join("deploy/sim.toml"))
        .unwrap()
        .replace("deploy/missions/sim.toml", "deploy/missions/hover.toml");
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let args = crate::util::ipc_of_run(&dir);
    let node = NodeBuilder::new()
        .config(&args.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let truth = open_subscriber::<PlantState>(
        &node,
        &args.deployment,
        dualcam_ipc::names::PLANT,
        Qos::STREAM,
        None,
    )
    .unwrap();
    let mut worst: f64 = 0.0;
    let watch = |d: Duration, worst: &mut f64| {
        let start = Instant::now();
        while start.elapsed() < d {
            truth.drain(|s| *worst = worst.max(crate::util::hover_error(s)));
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    // climb to the hover first
    crate::util::wait_for_hover(&args, Duration::from_secs(60));
    // the plant is the simulated world (restart = never); every other service is killed
    let services = [
        "transmitter",
        "controller",
        "estimator",
        "tracker-ground",
        "tracker-onboard",
        "camera-ground",
        "camera-onboard",
    ];
    for name in services {
        let pid = pid_of(&dir, name).unwrap();
        // SAFETY: kill(2) on a process of the set.
        assert_eq!(
            unsafe { libc::kill(pid as i32, libc::SIGKILL) },
            0,
            "{name}"
        );
        let before = crate::util::ready_count(&dir, name);
        // restarted, and its new process up again (a heartbeat)
        wait_until(Duration::from_secs(20), &format!("{name} up again"), || {
            crate::util::ready_count(&dir, name) > before
        });
        // the vehicle watched over the gap and a second after
        watch(Duration::from_secs(1), &mut worst);
    }
    // leave the run's iceoryx2 world before the supervisor removes it
    drop(truth);
    drop(node);
    let (status, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(status.success());
    let summary = crate::util::run_summary(&dir);
    assert!(hung_events(&events_of(&dir)).is_empty(), "no false hang");
    for name in services {
        let s = crate::util::service_report(&summary, name);
        assert_eq!(s["restarts"], 1, "{name}: {summary}");
        assert!(
            s["cycles"].as_u64().unwrap() > 0,
            "{name} runs again: {summary}"
        );
    }
    // the frames the killed cameras never made are counted
    let lost = summary["frames_lost"].as_u64().unwrap();
    assert!(lost > 0 && lost < 300, "frames lost {lost}: {summary}");
    // the bound: the transmitter's failsafe holds hover thrust over each gap
    assert!(
        worst < 0.15,
        "the vehicle strayed {worst:.3} m from its hover\n{summary}"
    );
}

#[test]
fn a_hung_service_is_replaced_and_a_crash_loop_stops_the_set() {
    let runs = tempfile::tempdir().unwrap();
    let text = "[deployment]\nname = \"hang\"\nheartbeat-deadline-ms = 400\n[[service]]\nname = \"transmitter\"\nbinary = \"dualcam-transmitter\"\n[[service]]\nname = \"plant\"\nbinary = \"dualcam-plant\"\nafter = [\"transmitter\"]\n";
    let (mut up, dir) = start_set(runs.path(), text, "plant");
    let pid = pid_of(&dir, "transmitter").unwrap();
    // SAFETY: SIGSTOP to a process of the set: it stops beating
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGSTOP) }, 0);
    let events = wait_event(
        &dir,
        Duration::from_secs(20),
        "transmitter restarted",
        restarted("transmitter"),
    );
    let hung = hung_events(&events);
    assert_eq!(hung.len(), 1, "{events:?}");
    // not before its deadline: the last heartbeat was at most 100 ms before the SIGSTOP
    assert!(
        matches!(hung[0], Event::Hung { service, pid: p, silent_ms, deadline_ms: 400, starting: false }
            if service == "transmitter" && *p == pid && *silent_ms >= 400),
        "{hung:?}"
    );
    assert!(
        events.iter().any(|e| matches!(e, Event::Restart { service, reason: RestartReason::Hung, .. } if service == "transmitter")),
        "{events:?}"
    );
    // SAFETY: signal 0 checks the stopped process is gone (killed and reaped)
    assert!(!alive(pid), "the hung process was not removed");
    up.stop(Duration::from_secs(20)).unwrap();

    // a camera that ends after five frames, restarted always, twice at most: a crash loop
    let runs = tempfile::tempdir().unwrap();
    let text = "[deployment]\nname = \"loop\"\n[[service]]\nname = \"camera\"\nbinary = \"dualcam-camera\"\nargs = [\"--camera\", \"ground\", \"--trigger\", \"internal\", \"--frames\", \"5\"]\ninstance = \"camera@ground\"\nrestart = \"always\"\nmax-restarts = 2\nbackoff-ms = 50\n";
    std::fs::write(runs.path().join("loop.toml"), text).unwrap();
    let out = Command::new(bin("dualcam"))
        .args([
            "up",
            runs.path().join("loop.toml").to_str().unwrap(),
            "--runs",
            runs.path().to_str().unwrap(),
        ])
        .current_dir(repo())
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("camera reached its 2 restarts"), "{err}");
    let dir = PathBuf::from(std::fs::read_to_string(runs.path().join("latest")).unwrap());
    let ipc = crate::util::ipc_of_run(&dir);
    assert!(dualcam_runtime::cleanup::shm_files(&ipc.iox_prefix).is_empty());
    // a set that gave up on its restart budget leaves no iceoryx2 root either
    assert!(
        !ipc.iox_root.exists(),
        "{} left behind",
        ipc.iox_root.display()
    );
}

#[test]
fn another_user_cannot_command_the_transmitter_or_reach_the_control_service() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 || !std::path::Path::new("/usr/bin/setpriv").exists() {
        crate::util::skip("needs root and setpriv to run a process as another user (uid 65534)");
        return;
    }
    let runs = tempfile::tempdir().unwrap();
    let text = "[deployment]\nname = \"sec\"\n[[service]]\nname = \"transmitter\"\nbinary = \"dualcam-transmitter\"\n";
    let (mut up, dir) = start_set(runs.path(), text, "transmitter");
    let ipc = crate::util::ipc_of_run(&dir);
    let (root, prefix) = (ipc.iox_root.to_str().unwrap(), ipc.iox_prefix.as_str());
    // the shared memory and the iceoryx2 root are the owner's alone
    for f in dualcam_runtime::cleanup::shm_files(prefix) {
        let mode = std::os::unix::fs::PermissionsExt::mode(
            &std::fs::metadata(format!("/dev/shm/{f}"))
                .unwrap()
                .permissions(),
        );
        assert_eq!(mode & 0o077, 0, "/dev/shm/{f} is open to others: {mode:o}");
    }
    // as nobody: arming through the control channel fails
    let as_nobody = |args: &[&str]| {
        Command::new("/usr/bin/setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups", "--"])
            .arg(bin("dualcam"))
            .args(args)
            .env("HOME", "/tmp")
            .output()
            .unwrap()
    };
    let out = as_nobody(&[
        "tx",
        "--deployment",
        "sec",
        "--iox-root",
        root,
        "--iox-prefix",
        prefix,
        "--timeout-s",
        "1",
        "arm",
    ]);
    assert!(
        !out.status.success(),
        "another user armed the vehicle: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    // and the owner sees it still disarmed
    let own = Command::new(bin("dualcam"))
        .args([
            "tx",
            "--deployment",
            "sec",
            "--iox-root",
            root,
            "--iox-prefix",
            prefix,
            "status",
        ])
        .output()
        .unwrap();
    let status: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&own.stdout).trim()).unwrap();
    assert_eq!(status["armed"], false, "{status}");
    up.stop(Duration::from_secs(20)).unwrap();
}

/// The sim set flying the hover, with a transmitter whose failsafe descent is short (so that
/// an orphaned transmitter's failsafe runs to its end quickly); the config goes into `dir`.
fn hover_set_with_short_failsafe(dir: &std::path::Path) -> String {
    let tx = dir.join("transmitter.toml");
    std::fs::write(
        &tx,
        std::fs::read_to_string(repo().join("deploy/transmitter/sim.toml"))
            .unwrap()
            .replace("max-descend-s = 10.0", "max-descend-s = 1.0"),
    )
    .unwrap();
    std::fs::read_to_string(repo().join("deploy/sim.toml"))
        .unwrap()
        .replace("deploy/missions/sim.toml", "deploy/missions/hover.toml")
        .replace("deploy/transmitter/sim.toml", tx.to_str().unwrap())
}

/// The last JSON line of a service's log: its summary.
fn summary_line(dir: &std::path::Path, service: &str) -> serde_json::Value {
    let log = std::fs::read_to_string(dir.join(format!("logs/{service}.log"))).unwrap();
    log.lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no summary in the {service} log:\n{log}"))
}

#[test]
fn a_killed_supervisor_takes_its_set_down_safely_and_the_next_up_starts_clean() {
    let runs = tempfile::tempdir().unwrap();
    let text = hover_set_with_short_failsafe(runs.path());
    let (mut up, dir) = start_set(runs.path(), &text, "plant");
    let mut beats = Beats::of_run(&dir);
    // flying: the transmitter forwards the controller's commands
    beats.wait_produced("transmitter", None, 60, Duration::from_secs(30));
    drop(beats);
    let pids: Vec<(String, u32)> = events_of(&dir)
        .iter()
        .filter_map(|e| match e {
            Event::Start { service, pid } => Some((service.clone(), *pid)),
            _ => None,
        })
        .collect();
    assert_eq!(pids.len(), 8);
    let pid_of_service = |n: &str| pids.iter().find(|(s, _)| s == n).unwrap().1;
    up.signal(libc::SIGKILL);
    assert!(up.wait_timeout(Duration::from_secs(10)).is_some());
    // the controller is killed with it: nothing commands the vehicle unsupervised
    let controller = pid_of_service("controller");
    wait_until(Duration::from_secs(5), "the controller to die", || {
        !alive(controller)
    });
    // every other process ends too; the transmitter last, after its failsafe
    for (name, pid) in &pids {
        wait_until(
            Duration::from_secs(30),
            &format!("{name} (pid {pid}) to end"),
            || !alive(*pid),
        );
    }
    let tx = summary_line(&dir, "transmitter");
    assert_eq!(tx["exit"], "orphaned: failsafe flown", "{tx}");
    assert!(tx["failsafe_entries"].as_u64().unwrap() >= 1, "{tx}");
    assert!(tx["failsafe_frames"].as_u64().unwrap() > 0, "{tx}");
    assert!(tx["forwarded"].as_u64().unwrap() >= 60, "{tx}");
    // the killed run's files are still there ...
    let ipc = crate::util::ipc_of_run(&dir);
    assert!(!dir.join("summary.json").exists());
    // ... until the next dualcam up on the same runs directory starts: it removes them and
    // runs normally
    let small = runs.path().join("small.toml");
    std::fs::write(
        &small,
        "[deployment]\nname = \"small\"\n[[service]]\nname = \"transmitter\"\nbinary = \"dualcam-transmitter\"\n",
    )
    .unwrap();
    let out = Command::new(bin("dualcam"))
        .args([
            "up",
            small.to_str().unwrap(),
            "--duration",
            "1",
            "--runs",
            runs.path().to_str().unwrap(),
        ])
        .current_dir(repo())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let next = PathBuf::from(std::fs::read_to_string(runs.path().join("latest")).unwrap());
    let events = events_of(&next);
    let killed_run = dir.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        events
            .iter()
            .any(|e| matches!(e, Event::CleanedStaleRun { run, .. } if *run == killed_run)),
        "{events:?}"
    );
    assert!(
        dualcam_runtime::cleanup::shm_files(&ipc.iox_prefix).is_empty(),
        "the killed run's shared memory is left"
    );
    assert!(
        !ipc.iox_root.exists(),
        "the killed run's iceoryx2 root is left"
    );
}

#[test]
fn dualcam_up_tells_systemd_ready_watchdog_and_stopping_and_keeps_the_socket_from_its_children() {
    use std::os::unix::net::UnixDatagram;
    let runs = tempfile::tempdir().unwrap();
    let socket_path = runs.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let manifest = runs.path().join("small.toml");
    std::fs::write(
        &manifest,
        "[deployment]\nname = \"sdn\"\n[[service]]\nname = \"transmitter\"\nbinary = \"dualcam-transmitter\"\n[[service]]\nname = \"plant\"\nbinary = \"dualcam-plant\"\nafter = [\"transmitter\"]\n",
    )
    .unwrap();
    // as systemd does it: WATCHDOG_PID names the main process (the shell execs dualcam)
    let mut up = ChildGuard::spawn(
        "up",
        Command::new("/bin/sh")
            .args([
                "-c",
                "WATCHDOG_PID=$$ exec \"$0\" up \"$1\" --runs \"$2\"",
                bin("dualcam").to_str().unwrap(),
                manifest.to_str().unwrap(),
                runs.path().to_str().unwrap(),
            ])
            .env("NOTIFY_SOCKET", &socket_path)
            .env("WATCHDOG_USEC", "400000")
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let mut got: Vec<String> = Vec::new();
    let read = |got: &mut Vec<String>| {
        let mut buf = [0u8; 512];
        if let Ok(n) = socket.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
    };
    // READY=1, then watchdog pings (every 200 ms: half of WATCHDOG_USEC)
    let start = Instant::now();
    while got.iter().filter(|m| m.contains("WATCHDOG=1")).count() < 3
        || !got.iter().any(|m| m.contains("READY=1"))
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "notifications so far: {got:?}"
        );
        read(&mut got);
    }
    let ready = got.iter().position(|m| m.contains("READY=1")).unwrap();
    assert!(got[ready].contains("STATUS=2 services up"), "{got:?}");
    // READY comes once every service is up
    let dir = wait_for_run(runs.path(), Duration::from_secs(5));
    let events = events_of(&dir);
    assert!(
        events
            .iter()
            .any(|e| matches!(e, Event::SetReady { services: 2, .. })),
        "{events:?}"
    );
    // the children never see the supervisor's socket or watchdog
    for service in ["transmitter", "plant"] {
        let pid = pid_of(&dir, service).unwrap();
        let env = std::fs::read(format!("/proc/{pid}/environ")).unwrap();
        let env = String::from_utf8_lossy(&env);
        assert!(
            !env.contains("NOTIFY_SOCKET") && !env.contains("WATCHDOG_USEC"),
            "{service}: {env}"
        );
        assert!(env.contains(&format!("DUALCAM_SUPERVISOR_PID={}", up.pid())));
    }
    up.signal(libc::SIGTERM);
    let start = Instant::now();
    while !got.iter().any(|m| m.contains("STOPPING=1")) {
        assert!(start.elapsed() < Duration::from_secs(30), "{got:?}");
        read(&mut got);
    }
    let status = up
        .wait_timeout(Duration::from_secs(30))
        .expect("dualcam up ends");
    assert!(status.success());
    // and the shipped unit passes systemd's own check, pointed at this build
    if std::path::Path::new("/usr/bin/systemd-analyze").exists() {
        let unit = std::fs::read_to_string(repo().join("deploy/systemd/dualcam.service"))
            .unwrap()
            .replace(
                "/opt/dualcam/target/release/dualcam",
                bin("dualcam").to_str().unwrap(),
            )
            .replace(
                "/opt/dualcam",
                repo().canonicalize().unwrap().to_str().unwrap(),
            )
            .replace("User=dualcam", "User=root")
            .replace("Group=dualcam", "Group=root");
        let path = runs.path().join("dualcam.service");
        std::fs::write(&path, unit).unwrap();
        let out = Command::new("/usr/bin/systemd-analyze")
            .arg("verify")
            .arg(&path)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "systemd-analyze verify: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    } else {
        eprintln!("systemd-analyze is not installed: the unit file is not verified");
    }
}
