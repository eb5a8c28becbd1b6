//! The one service shape as a user meets it: every binary declares its ports (`--ports`),
//! `dualcam up --dry-run` prints the process graph of a manifest and refuses a miswired one,
//! and a rig file is checked whole, its errors naming the file, line and key.

use std::process::Command;

use crate::util::{bin, dry_run, repo, run_to_end};

/// The dry run's graph line of `topic`.
fn graph_line(text: &str, topic: &str) -> String {
    text.lines()
        .find(|l| l.split_whitespace().next() == Some(topic))
        .unwrap_or_else(|| panic!("no line for {topic}:\n{text}"))
        .to_string()
}

#[test]
fn every_service_declares_its_ports_and_the_dry_run_prints_the_graph() {
    let out = Command::new(bin("dualcam-tracker"))
        .args(["--camera", "onboard", "--table"])
        .arg(crate::util::sim_table())
        .arg("--ports")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ports: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let topics: Vec<(&str, &str)> = ports
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["direction"].as_str().unwrap(),
                p["topic"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        topics,
        [
            ("subscribe", "frames/onboard"),
            ("publish", "blobs/onboard")
        ],
        "{ports}"
    );

    let (ok, text, err) = dry_run(&repo().join("deploy/sim.toml"));
    assert!(ok, "{err}");
    let line = |topic: &str| graph_line(&text, topic);
    assert!(
        line("frames/ground").ends_with("camera-ground -> tracker-ground"),
        "{text}"
    );
    assert!(
        line("trigger").ends_with("plant -> camera-ground, camera-onboard"),
        "{text}"
    );
    assert!(
        line("pose").ends_with("estimator -> transmitter, controller, supervisor"),
        "{text}"
    );
    assert!(
        line("transmitter/control").contains("supervisor -> transmitter"),
        "{text}"
    );
}

/// The pan/tilt set: the head reads the ground blobs and feeds the ground camera its
/// measured angles; its command topic is fed by `dualcam head`, not by a service.
#[test]
fn the_pan_tilt_set_is_wired_around_its_head() {
    let (ok, text, err) = dry_run(&repo().join("deploy/sim-pantilt.toml"));
    assert!(ok, "{err}");
    let line = |topic: &str| graph_line(&text, topic);
    assert!(
        line("head/state").ends_with("head -> camera-ground"),
        "{text}"
    );
    assert!(
        line("head/command").ends_with("(a dualcam command) -> head"),
        "{text}"
    );
    assert!(
        line("blobs/ground").ends_with("tracker-ground -> estimator, head"),
        "{text}"
    );
    // the run directory is named in the arguments, for both ends of the head's pty
    assert_eq!(text.matches("{run}/evi-d30").count(), 2, "{text}");
}

#[test]
fn a_miswired_manifest_is_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("deploy/sim.toml")).unwrap();
    // a second transmitter (say, for a second radio) that also drives the simulated link
    let two = format!(
        "{text}\n[[service]]\nname = \"transmitter-b\"\nbinary = \"dualcam-transmitter\"\n\
         args = [\"--config\", \"deploy/transmitter/sim.toml\", \"--instance\", \"transmitter-b\"]\n\
         instance = \"transmitter-b\"\n"
    );
    let path = dir.path().join("two.toml");
    std::fs::write(&path, two).unwrap();
    let (ok, _, err) = dry_run(&path);
    assert!(!ok);
    assert!(
        err.contains(
            "topic actuation: published by transmitter, transmitter-b but it admits one publisher"
        ),
        "{err}"
    );
    assert!(
        err.contains("topic transmitter/status: published by transmitter, transmitter-b"),
        "{err}"
    );

    // no estimator: the poses have no publisher
    let start = text.find("[[service]]\nname = \"estimator\"").unwrap();
    let end = start + text[start + 1..].find("[[service]]").unwrap() + 1;
    let mut none = text.clone();
    none.replace_range(start..end, "");
    let none = none.replace("after = [\"estimator\"]", "after = [\"controller\"]");
    let path = dir.path().join("none.toml");
    std::fs::write(&path, none).unwrap();
    let (ok, _, err) = dry_run(&path);
    assert!(!ok);
    assert!(
        err.contains("topic pose: subscribed by transmitter, controller but no service"),
        "{err}"
    );

    // arguments a binary refuses are found by the dry run too
    let bad = text.replace(
        "\"--method\", \"two-camera\"",
        "\"--method\", \"three-camera\"",
    );
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, bad).unwrap();
    let (ok, _, err) = dry_run(&path);
    assert!(!ok);
    assert!(
        err.contains("estimator:") && err.contains("three-camera"),
        "{err}"
    );
}

#[test]
fn a_bad_rig_is_refused_naming_the_file_line_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("deploy/rigs/sim.toml")).unwrap();
    let from = "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]";
    let line = text.lines().position(|l| l.starts_with(from)).unwrap() + 1;
    let path = dir.path().join("down.toml");
    // the ground camera turned to look down: it cannot see the vehicle
    std::fs::write(
        &path,
        text.replacen(from, "rotation = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]", 1),
    )
    .unwrap();
    let want = format!("{}:{line}: ground-camera.rotation: ", path.display());
    let p = path.to_str().unwrap();
    for (binary, args) in [
        ("dualcam-estimator", vec!["--rig", p]),
        ("dualcam-camera", vec!["--camera", "ground", "--rig", p]),
        ("dualcam-plant", vec!["--rig", p]),
        ("dualcam", vec!["estimate", "--rig", p]),
        ("dualcam", vec!["pose-compare", "--rig", p]),
    ] {
        let (code, err) = run_to_end(binary, &args);
        assert_eq!(code, Some(2), "{binary}: a usage error: {err}");
        assert!(err.contains(&want), "{binary}: {err}");
        assert!(err.contains("would not see the vehicle"), "{binary}: {err}");
    }
    // the old spelling of a key names the new one
    let path = dir.path().join("old.toml");
    std::fs::write(&path, text.replacen("pixel-format", "pixel_format", 1)).unwrap();
    let (code, err) = run_to_end(
        "dualcam-tracker",
        &[
            "--camera",
            "ground",
            "--table",
            "x",
            "--rig",
            path.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("write `pixel-format` for `pixel_format`"),
        "{err}"
    );
}

#[test]
fn the_running_sets_topics_can_be_listed_timed_and_echoed() {
    let runs = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(repo().join("deploy/sim.toml")).unwrap();
    let (mut up, dir) = crate::util::start_set(runs.path(), &text, "plant");
    let d = dir.to_str().unwrap();
    let topic = |args: &[&str]| -> (bool, String, String) {
        let out = Command::new(bin("dualcam"))
            .arg("topic")
            .args(args)
            .args(["--run", d])
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (ok, list, err) = topic(&["list"]);
    assert!(ok, "{err}");
    assert!(
        list.lines()
            .any(|l| l.contains("frames/onboard")
                && l.ends_with("camera-onboard -> tracker-onboard")),
        "{list}"
    );

    let (ok, hz, err) = topic(&["hz", "pose", "--duration", "3"]);
    assert!(ok, "{err}");
    let last = hz.lines().last().unwrap_or_default().to_string();
    let rate: f64 = last
        .split("average rate ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|r| r.parse().ok())
        .unwrap_or_else(|| panic!("no rate in {hz:?}"));
    assert!((15.0..=45.0).contains(&rate), "the 30 Hz poses: {last}");

    let (ok, echo, err) = topic(&["echo", "frames/onboard", "--count", "2"]);
    assert!(ok, "{err}");
    let lines: Vec<&str> = echo.lines().collect();
    assert_eq!(lines.len(), 2, "{echo}");
    for l in &lines {
        assert!(
            l.starts_with("Frame { camera: 1") && l.contains("640x480"),
            "{l}"
        );
        assert!(
            l.len() < 400,
            "a header and statistics, not the pixels: {l}"
        );
    }

    // --json: one object a line, for jq; a frame as its header, trace and luma
    let (ok, echo, err) = topic(&["echo", "frames/onboard", "--count", "2", "--json"]);
    assert!(ok, "{err}");
    let lines: Vec<serde_json::Value> = echo
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    assert_eq!(lines.len(), 2, "{echo}");
    for v in &lines {
        assert_eq!(v["camera"], 1, "{v}");
        assert_eq!(v["width"], 640, "{v}");
        assert!(v["trace"]["seq"].as_u64().is_some(), "{v}");
        assert!(v["luma"]["mean"].as_f64().unwrap() > 0.0, "{v}");
    }
    let (ok, echo, err) = topic(&["echo", "pose", "--count", "1", "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(echo.trim()).expect("a pose as JSON");
    assert_eq!(v["position"].as_array().map(Vec::len), Some(3), "{v}");

    let (ok, _, err) = topic(&["echo", "poses"]);
    assert!(!ok);
    assert!(
        err.contains("no topic \"poses\"") && err.contains("pose,"),
        "{err}"
    );

    // an observer that outlives its set: it says so, ends, and leaves nothing of the world
    let mut observer = Command::new(bin("dualcam"))
        .args(["topic", "hz", "pose", "--run", d])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let (status, _) = up.stop(std::time::Duration::from_secs(30)).unwrap();
    assert!(
        status.success(),
        "the set ran on with the extra subscribers"
    );
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let ended = loop {
        if let Some(s) = observer.try_wait().unwrap() {
            break s;
        }
        if std::time::Instant::now() > deadline {
            let _ = observer.kill();
            panic!("dualcam topic hz ran on 10 s after its set stopped");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let mut said = String::new();
    std::io::Read::read_to_string(observer.stderr.as_mut().unwrap(), &mut said).unwrap();
    assert!(
        ended.success() && said.contains("the set stopped"),
        "{said}"
    );
    assert!(
        !said.contains("[W]") && !said.contains("[E]"),
        "iceoryx2's warnings instead of one line: {said}"
    );
    let root = crate::util::ipc_of_run(&dir).iox_root;
    assert!(
        !root.exists(),
        "the observer left the set's root {}",
        root.display()
    );
    // a stopped set has no topics to ask
    let (ok, _, err) = topic(&["list"]);
    assert!(!ok);
    assert!(err.contains("not running"), "{err}");
}

#[test]
fn no_crate_holds_a_fifth_of_the_code_nor_a_library_api_a_string_error() {
    let out = Command::new("python3")
        .arg(repo().join("deploy/house.py"))
        .arg("--check")
        .output()
        .expect("python3 runs deploy/house.py");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // every crate of the workspace is a row, the command line's among them
    assert!(
        text.contains("| dualcam | ") && text.contains("| dualcam-supervisor | "),
        "{text}"
    );
    let count = text
        .lines()
        .find(|l| l.contains("returning `Result<_, String>`"))
        .and_then(|l| l.rsplit(": ").next())
        .map(|n| n.trim_end_matches('.').to_string());
    assert_eq!(
        count.as_deref(),
        Some("0"),
        "a public library function returns Result<_, String>: give it a typed error (docs/CONTRIBUTING.md)\n{text}"
    );
}
