//! Watching a live set: `dualcam up --top` under tmux (keys sent, the screen captured), the
//! run's iceoryx2 configuration read back, and the live view probed with a WebSocket client
//! (`dualcam bench view`: channels, schemas, rates and the loop's latency with a client).

use std::process::{Command, Stdio};
use std::time::Duration;

use dualcam_supervisor::events::Event;

use crate::util::{bin, dualcam_in, events_of, heavy, repo, wait_until};

/// A tmux session, killed when dropped.
struct Tmux(String);

impl Tmux {
    fn start(name: &str, w: u16, h: u16, cmd: &str) -> Self {
        let ok = Command::new("tmux")
            .args([
                "new-session",
                "-d",
                "-s",
                name,
                "-x",
                &w.to_string(),
                "-y",
                &h.to_string(),
                cmd,
            ])
            .status()
            .expect("tmux (deploy/setup.sh installs it)")
            .success();
        assert!(ok, "tmux new-session failed");
        Self(name.to_string())
    }

    fn screen(&self) -> String {
        let out = Command::new("tmux")
            .args(["capture-pane", "-p", "-t", &self.0])
            .output()
            .expect("tmux capture-pane");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn keys(&self, keys: &str) {
        assert!(
            Command::new("tmux")
                .args(["send-keys", "-t", &self.0, keys])
                .status()
                .unwrap()
                .success()
        );
    }

    fn resize(&self, w: u16, h: u16) {
        let _ = Command::new("tmux")
            .args([
                "resize-window",
                "-t",
                &self.0,
                "-x",
                &w.to_string(),
                "-y",
                &h.to_string(),
            ])
            .status();
    }

    /// Waits until the screen holds every one of `want`; the last screen on failure.
    fn wait_for(&self, want: &[&str], timeout: Duration) -> String {
        self.wait_screen(&format!("{want:?}"), timeout, |s| {
            want.iter().all(|w| s.contains(w))
        })
    }

    /// Waits until `cond` holds of the screen; `what` and the last screen on failure.
    fn wait_screen(&self, what: &str, timeout: Duration, cond: impl Fn(&str) -> bool) -> String {
        let mut last = String::new();
        let start = std::time::Instant::now();
        while start.elapsed() < timeout {
            last = self.screen();
            if cond(&last) {
                return last;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        panic!("the screen never showed {what}; it shows:\n{last}");
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["kill-session", "-t", &self.0])
            .stderr(Stdio::null())
            .status();
    }
}

#[test]
fn top_watches_a_live_set_restarts_a_service_survives_a_small_terminal_and_stops_the_set() {
    let _heavy = heavy();
    let runs = tempfile::tempdir().unwrap();
    let session = format!("dualcam-top-{}", std::process::id());
    let cmd = format!(
        "cd {} && {} up --top --duration 300 --runs {}; echo TOP-EXIT=$?; sleep 600",
        repo().display(),
        bin("dualcam").display(),
        runs.path().display()
    );
    let t = Tmux::start(&session, 120, 42, &cmd);
    // every service up, the loop measured, the flight and the events panes filled
    let s = t.wait_screen(
        "a flying set with its latency",
        Duration::from_secs(90),
        |s| {
            [
                "all 8 services up",
                "set-point",
                "flying generation 1",
                "capture-publish",
                "mode ",
            ]
            .iter()
            .all(|w| s.contains(w))
                && !s.contains("end-to-end p50 0 µs")
        },
    );
    for name in [
        "transmitter",
        "controller",
        "estimator",
        "tracker-ground",
        "tracker-onboard",
        "camera-ground",
        "camera-onboard",
        "plant",
    ] {
        assert!(s.contains(name), "{name} missing:\n{s}");
    }
    let dir =
        std::path::PathBuf::from(std::fs::read_to_string(runs.path().join("latest")).unwrap());

    // the run's iceoryx2 configuration finds the set's services
    {
        use iceoryx2::prelude::*;
        let path = dir.join("config/iceoryx2.toml");
        let fp = FilePath::new(path.to_str().unwrap().as_bytes()).unwrap();
        let cfg =
            iceoryx2::config::Config::from_file(&fp).expect("the run's iceoryx2.toml reads back");
        let mut names = Vec::new();
        ipc::Service::list(&cfg, |s| {
            names.push(s.static_details.name().to_string());
            CallbackProgression::Continue
        })
        .unwrap();
        assert!(
            names.iter().any(|n| n.ends_with("/pose")),
            "the set's services are not found through {}: {names:?}",
            path.display()
        );
    }

    // restart tracker-ground: select it (4th row), r, and confirm
    for _ in 0..3 {
        t.keys("Down");
    }
    t.keys("r");
    t.wait_for(&["restart tracker-ground? y/n"], Duration::from_secs(10));
    t.keys("y");
    wait_until(Duration::from_secs(30), "tracker-ground restarted", || {
        events_of(&dir).iter().any(
            |e| matches!(e, Event::RestartRequested { service } if service == "tracker-ground"),
        ) && crate::util::ready_count(&dir, "tracker-ground") >= 2
    });

    // a small terminal: the table stays, nothing breaks; a tiny one says what it needs
    t.resize(60, 14);
    t.wait_for(&["transmitter", "services"], Duration::from_secs(10));
    t.resize(30, 6);
    t.wait_for(&["needs 40x8"], Duration::from_secs(10));
    t.resize(120, 42);
    t.wait_for(&["capture-publish"], Duration::from_secs(10));

    // stop the set from top: it asks, the set stops under it, top says so
    t.keys("x");
    t.wait_for(&["stop the whole set? y/n"], Duration::from_secs(10));
    t.keys("y");
    t.wait_for(&["SET STOPPED"], Duration::from_secs(60));
    t.keys("q");
    let s = t.wait_for(&["TOP-EXIT="], Duration::from_secs(60));
    assert!(s.contains("stopped by dualcam stop"), "{s}");
    assert!(s.contains("TOP-EXIT=0"), "{s}");
    drop(t);
    let ipc = crate::util::ipc_of_run(&dir);
    assert!(
        dualcam_runtime::cleanup::shm_files(ipc.prefix()).is_empty(),
        "shared memory left behind"
    );
    // top's own node outlived the set: the private root goes once top has left
    assert!(
        !ipc.iox_root.exists(),
        "the run's iceoryx2 root {} is left behind",
        ipc.iox_root.display()
    );
}

#[test]
fn the_live_view_serves_the_recorder_schemas_at_rate_and_leaves_the_loop_alone() {
    let _heavy = heavy();
    let runs = tempfile::tempdir().unwrap();
    let r = crate::util::bench_view_report(runs.path(), None, 4);
    let ch = &r["probe"]["channels"];
    let want = [
        (
            "/frames/ground",
            "protobuf",
            "foxglove.RawImage",
            "protobuf",
        ),
        (
            "/frames/onboard",
            "protobuf",
            "foxglove.RawImage",
            "protobuf",
        ),
        (
            "/blobs/ground/annotations",
            "protobuf",
            "foxglove.ImageAnnotations",
            "protobuf",
        ),
        (
            "/blobs/onboard/annotations",
            "protobuf",
            "foxglove.ImageAnnotations",
            "protobuf",
        ),
        (
            "/pose/transform",
            "protobuf",
            "foxglove.FrameTransform",
            "protobuf",
        ),
        (
            "/plant/transform",
            "protobuf",
            "foxglove.FrameTransform",
            "protobuf",
        ),
        ("/pose", "json", "dualcam.PoseEstimate", "jsonschema"),
        ("/command", "json", "dualcam.ControlCommand", "jsonschema"),
        ("/actuation", "json", "dualcam.Actuation", "jsonschema"),
        ("/latency", "json", "dualcam.LatencySample", "jsonschema"),
    ];
    for (topic, enc, schema, schema_enc) in want {
        let c = &ch[topic];
        assert_eq!(c["encoding"], enc, "{topic}: {c}");
        assert_eq!(c["schema_name"], schema, "{topic}: {c}");
        assert_eq!(c["schema_encoding"], schema_enc, "{topic}: {c}");
        assert!(
            c["schema_bytes"].as_u64().unwrap() > 50,
            "{topic}: no schema: {c}"
        );
        assert_eq!(c["undecodable"], 0, "{topic}: {c}");
        assert!(
            c["messages"].as_u64().unwrap() > 0,
            "{topic}: nothing came: {c}"
        );
    }
    let hz = |t: &str| ch[t]["hz"].as_f64().unwrap();
    assert!(hz("/pose") >= 25.0, "pose at {} Hz", hz("/pose"));
    assert!(
        hz("/pose/transform") >= 25.0,
        "pose transform at {} Hz",
        hz("/pose/transform")
    );
    for t in ["/frames/ground", "/frames/onboard"] {
        assert!(hz(t) >= 5.0, "{t} at {} Hz", hz(t));
        assert_eq!(ch[t]["image"], "320x240 rgb8", "{t}");
    }
    // every topic the shipped Foxglove layout names is served (a message path's topic is
    // what comes before its first `.`)
    let named = crate::util::layout_topics();
    for t in &named {
        assert!(
            ch.get(t.as_str()).is_some(),
            "the layout names {t}, which the view does not serve"
        );
    }
    // the ratio of the loop's medians with a client and without is the benchmark's figure
    // (docs/benchmarks.md), measured in phases seconds long: reported here, not judged (a
    // shared machine moves it more than a client does)
    let ratio = r["p50_ratio"].as_f64().unwrap();
    assert!(ratio.is_finite() && ratio > 0.0, "{}", r["phases"]);
    eprintln!("end-to-end p50 ×{ratio:.3} with a client attached");
    for p in r["phases"].as_array().unwrap() {
        assert!(
            p["e2e"]["count"].as_u64().unwrap() >= 60,
            "a phase without samples: {p}"
        );
    }
}

#[test]
fn long_commands_show_progress_on_a_terminal_and_nothing_on_a_pipe() {
    // the terminal's run keeps a core busy until the bar is seen: never beside a set
    let _heavy = heavy();
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().to_str().unwrap();
    // on a pipe: the report, and no bar (no carriage returns, no escapes, no "left")
    let o = Command::new(bin("dualcam"))
        .args([
            "pose-compare",
            "--steps",
            "20",
            "--repeats",
            "2",
            "--out",
            dir,
        ])
        .current_dir(repo())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !err.contains('\r') && !err.contains('\x1b') && !err.contains(" left"),
        "a bar on a pipe: {err:?}"
    );
    // on a terminal: the bar with the time left, while it runs
    let session = format!("dualcam-progress-{}", std::process::id());
    let cmd = format!(
        "cd {} && {} pose-compare --steps 4000 --repeats 20 --out {dir}; sleep 60",
        repo().display(),
        bin("dualcam").display()
    );
    let t = Tmux::start(&session, 120, 10, &cmd);
    let s = t.wait_for(
        &["pose-compare [", "elapsed,", "left"],
        Duration::from_secs(60),
    );
    assert!(s.contains("/"), "{s}");
}

#[test]
fn the_live_view_takes_the_older_foxglove_client_and_the_sdk_s_on_one_port() {
    let node_modules = repo().join("target/npm/node_modules");
    if !node_modules.join("@foxglove/ws-protocol").is_dir() {
        crate::util::skip(&format!(
            "{} has no @foxglove/ws-protocol; deploy/setup.sh installs it",
            node_modules.display()
        ));
        return;
    }
    let runs = tempfile::tempdir().unwrap();
    let mut up = dualcam_runtime::child::ChildGuard::spawn(
        "up --view",
        Command::new(bin("dualcam"))
            .args(["up", "--view", "127.0.0.1:0", "--runs"])
            .arg(runs.path())
            .current_dir(repo())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )
    .unwrap();
    let dir = crate::util::wait_for_run(runs.path(), Duration::from_secs(60));
    crate::util::wait_event(&dir, Duration::from_secs(60), "viewer ready", |e| {
        crate::util::is_ready(e, "viewer")
    });
    let view: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("viewer.json")).unwrap()).unwrap();
    let url = view["url"].as_str().unwrap().to_string();
    // the npm client of the older protocol, as older Lichtblick releases connect
    let out = Command::new("node")
        .arg(repo().join("tests/integration/foxglove_client.js"))
        .args([url.as_str(), "/pose", "20"])
        .env("NODE_PATH", &node_modules)
        .stdin(Stdio::null())
        .output()
        .expect("node (deploy/setup.sh installs it)");
    let said = String::from_utf8_lossy(&out.stdout);
    let seen: serde_json::Value = serde_json::from_str(said.trim())
        .unwrap_or_else(|e| panic!("{e}: {said}{}", String::from_utf8_lossy(&out.stderr)));
    assert!(out.status.success(), "{seen}");
    assert_eq!(seen["protocol"], "foxglove.websocket.v1", "{seen}");
    assert_eq!(seen["server"], "dualcam", "{seen}");
    assert!(
        seen["channels"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c == "/frames/ground"),
        "{seen}"
    );
    assert!(seen["messages"].as_u64().unwrap() >= 3, "{seen}");
    assert_eq!(
        seen["first"]["position"].as_array().map(Vec::len),
        Some(3),
        "a pose as the exact message: {seen}"
    );
    // and the SDK's own subprotocol on the same port
    let (ok, probe, err) = dualcam_in(&[
        "view",
        "probe",
        "--seconds",
        "1",
        "--json",
        "--run",
        dir.to_str().unwrap(),
    ]);
    assert!(ok, "{probe}{err}");
    let p: serde_json::Value = serde_json::from_str(probe.trim()).unwrap();
    assert_eq!(p["subprotocol"], "foxglove.sdk.v1", "{p}");
    assert!(
        p["channels"]["/pose"]["messages"].as_u64().unwrap() > 0,
        "{p}"
    );
    let (status, _) = up.stop(Duration::from_secs(30)).unwrap();
    assert!(status.success());
    let v = crate::util::service_summary(&dir, "viewer");
    assert_eq!(v["clients_legacy"], 1, "{v}");
    assert!(v["clients_sdk"].as_u64().unwrap() >= 1, "{v}");
    assert_eq!(v["clients_failed"], 0, "{v}");
}
