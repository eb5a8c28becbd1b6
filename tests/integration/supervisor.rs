//! `dualcam up` on the default manifest: the set starts, flies, survives a `kill -9` of a
//! service (restarted and producing again), stops cleanly on SIGTERM and leaves nothing
//! behind; manifest errors start nothing.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dualcam_runtime::child::ChildGuard;

use crate::util::{bin, repo, run_to_end, start_set, wait_event};

fn pid_in_events(events: &str, what: &str, name: &str) -> Option<u32> {
    events
        .lines()
        .rfind(|l| l.contains(&format!("{what} {name} pid ")))
        .and_then(|l| l.split("pid ").nth(1))
        .and_then(|s| s.split_whitespace().next())
        .and_then(|p| p.parse().ok())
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
    // the run directory appears; wait until the plant (the last service) is ready
    let start = Instant::now();
    let run_dir = loop {
        if let Ok(p) = std::fs::read_to_string(runs.path().join("latest")) {
            let p = PathBuf::from(p);
            if std::fs::read_to_string(p.join("events.log"))
                .unwrap_or_default()
                .contains("ready plant")
            {
                break p;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the set did not come up"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_secs(6));
    let events = std::fs::read_to_string(run_dir.join("events.log")).unwrap();
    let pid = pid_in_events(&events, "start", "estimator").expect("the estimator's pid");
    // SAFETY: kill(2) on a pid of our own child's child.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
    let start = Instant::now();
    loop {
        let events = std::fs::read_to_string(run_dir.join("events.log")).unwrap();
        if events.contains("restart estimator") {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the estimator was not restarted:\n{events}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(3));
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
    std::thread::sleep(Duration::from_secs(2));
    let (status, killed) = up.stop(Duration::from_secs(20)).expect("dualcam up ends");
    let mut text = String::new();
    std::io::Read::read_to_string(&mut out, &mut text).unwrap();
    assert!(status.success() && !killed, "{status}\n{text}");
    assert!(
        text.contains("--- summary ---") && text.contains("run directory"),
        "{text}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["stopped_by"], "signal", "{summary}");
    // the default manifest holds the CPUs' wake-up latency at 0 µs while it runs (root here)
    let qos = &summary["cpu_dma_latency"];
    assert_eq!(qos["requested_us"], 0, "{summary}");
    assert_eq!(qos["held"], true, "{summary}");
    assert_eq!(qos["effective_us"], 0, "{summary}");
    assert!(
        std::fs::read_to_string(run_dir.join("events.log"))
            .unwrap()
            .contains("cpu wake-up latency held at 0 µs"),
        "the event log says so"
    );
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
    assert!(
        summary["poses_compared"].as_u64().unwrap() > 200,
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
    for name in ["plant", "estimator", "transmitter"] {
        if let Some(pid) = pid_in_events(
            &std::fs::read_to_string(run_dir.join("events.log")).unwrap(),
            "start",
            name,
        ) {
            // SAFETY: signal 0 only checks whether the process exists.
            assert_ne!(
                unsafe { libc::kill(pid as i32, 0) },
                0,
                "{name} (pid {pid}) still runs"
            );
        }
    }
}

#[test]
fn manifest_errors_start_nothing_and_the_hardware_manifest_checks() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[deployment]\nname = \"x\"\n[[service]]\nname = \"a\"\nbinary = \"dualcam-plant\"\nafter = [\"b\"]\n[[service]]\nname = \"b\"\nbinary = \"dualcam-plant\"\nafter = [\"a\"]\n").unwrap();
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
    let hw = repo().join("deploy/hardware.toml");
    let (code, err) = run_to_end("dualcam", &["up", hw.to_str().unwrap(), "--dry-run"]);
    assert_eq!(code, Some(0), "{err}");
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
    let mut up = ChildGuard::spawn(
        "up",
        Command::new(bin("dualcam"))
            .args(["up", manifest.to_str().unwrap(), "--runs", runs_arg])
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let start = Instant::now();
    while !std::fs::read_to_string(runs.path().join("latest"))
        .ok()
        .and_then(|p| std::fs::read_to_string(PathBuf::from(p).join("events.log")).ok())
        .is_some_and(|e| e.contains("ready plant"))
    {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the small set did not come up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let (code, err) = run_to_end("dualcam", &["stop", "--runs", runs_arg]);
    assert_eq!(code, Some(0), "{err}");
    let status = up
        .wait_timeout(Duration::from_secs(15))
        .expect("dualcam up ends after dualcam stop");
    assert!(status.success());
    let run_dir = PathBuf::from(std::fs::read_to_string(runs.path().join("latest")).unwrap());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap())
            .unwrap();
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
            truth.drain(|s| {
                let e =
                    (s.position[0].powi(2) + s.position[1].powi(2) + (s.position[2] - 1.0).powi(2))
                        .sqrt();
                *worst = worst.max(e);
            });
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    // climb to the hover first
    watch(Duration::from_secs(7), &mut 0.0);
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
        let events = std::fs::read_to_string(dir.join("events.log")).unwrap();
        let pid = pid_in_events(&events, "restart", name)
            .or_else(|| pid_in_events(&events, "start", name))
            .unwrap();
        // SAFETY: kill(2) on a process of the set.
        assert_eq!(
            unsafe { libc::kill(pid as i32, libc::SIGKILL) },
            0,
            "{name}"
        );
        wait_event(
            &dir,
            &format!("restart {name} pid"),
            Duration::from_secs(10),
        );
        watch(Duration::from_secs(2), &mut worst);
    }
    // leave the run's iceoryx2 world before the supervisor removes it
    drop(truth);
    drop(node);
    let (status, _) = up.stop(Duration::from_secs(20)).unwrap();
    assert!(status.success());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for name in services {
        let s = summary["services"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .unwrap();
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
    let text = "[deployment]\nname = \"hang\"\nheartbeat_deadline_ms = 400\n[[service]]\nname = \"transmitter\"\nbinary = \"dualcam-transmitter\"\n[[service]]\nname = \"plant\"\nbinary = \"dualcam-plant\"\nafter = [\"transmitter\"]\n";
    let (mut up, dir) = start_set(runs.path(), text, "plant");
    let pid = pid_in_events(
        &std::fs::read_to_string(dir.join("events.log")).unwrap(),
        "start",
        "transmitter",
    )
    .unwrap();
    // SAFETY: SIGSTOP to a process of the set: it stops beating
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGSTOP) }, 0);
    let events = wait_event(&dir, "restart transmitter pid", Duration::from_secs(10));
    assert!(events.contains("hung transmitter"), "{events}");
    // SAFETY: signal 0 checks the stopped process is gone (killed and reaped)
    assert_ne!(
        unsafe { libc::kill(pid as i32, 0) },
        0,
        "the hung process was not removed"
    );
    up.stop(Duration::from_secs(20)).unwrap();

    // a camera that ends after five frames, restarted always, twice at most: a crash loop
    let runs = tempfile::tempdir().unwrap();
    let text = "[deployment]\nname = \"loop\"\n[[service]]\nname = \"camera\"\nbinary = \"dualcam-camera\"\nargs = [\"--camera\", \"ground\", \"--trigger\", \"internal\", \"--frames\", \"5\"]\ninstance = \"camera@ground\"\nrestart = \"always\"\nmax_restarts = 2\nbackoff_ms = 50\n";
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
}

#[test]
fn another_user_cannot_command_the_transmitter_or_reach_the_control_service() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 || !std::path::Path::new("/usr/bin/setpriv").exists() {
        eprintln!("skipped: needs root and setpriv to run a process as another user (uid 65534)");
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
