//! Recording and replay: a 10 s recorded run read back with the `mcap` crate and with the
//! `mcap` package of PyPI, its counts against the recorder's summary, its replay through
//! the real processes bit for bit, and damaged files.
//!
//! One recorded run serves every check of the first test (the heavy set-up runs once).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util::{bin, dry_run, dualcam_in as dualcam, python, repo};

/// Per channel: messages, MCAP sequences, (schema name, schema encoding).
type ReadBack = (
    BTreeMap<String, u64>,
    BTreeMap<String, Vec<u32>>,
    BTreeMap<String, (String, String)>,
);

/// Messages per channel, and the MCAP sequences per channel, read with the `mcap` crate.
fn read_back(file: &Path) -> ReadBack {
    let bytes = std::fs::read(file).unwrap();
    let mut counts = BTreeMap::new();
    let mut seqs: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    let mut schemas = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("a readable MCAP file") {
        let m = m.expect("every message reads");
        let topic = m.channel.topic.clone();
        *counts.entry(topic.clone()).or_insert(0) += 1;
        seqs.entry(topic.clone()).or_default().push(m.sequence);
        let s = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        schemas.insert(topic, (s.name.clone(), s.encoding.clone()));
    }
    (counts, seqs, schemas)
}

#[test]
fn a_recorded_run_reads_back_replays_bit_exact_and_damage_is_reported() {
    let _heavy = crate::util::heavy();
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    let runs_s = runs.to_str().unwrap();
    // lz4: the cheapest compression (zstd is read back by the unit tests), so that the tests
    // running beside this one keep their CPU
    let (ok, out, err) = dualcam(&[
        "up",
        "--record",
        "--compress",
        "lz4",
        "--duration",
        "10",
        "--runs",
        runs_s,
    ]);
    assert!(ok, "dualcam up --record failed:\n{out}\n{err}");
    assert!(out.contains("recording "), "{out}");
    let run = PathBuf::from(std::fs::read_to_string(runs.join("latest")).unwrap());
    let file = run.join("recording.mcap");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("recording.json")).unwrap())
            .unwrap();

    // the mcap crate: per topic the count the recorder says it wrote; seq contiguous
    let (counts, seqs, schemas) = read_back(&file);
    let topics = summary["topics"].as_object().unwrap();
    for t in [
        "trigger",
        "frames/ground",
        "frames/onboard",
        "blobs/ground",
        "blobs/onboard",
        "pose",
        "command",
        "plant",
        "heartbeat",
        "actuation",
        "controller/state",
        "transmitter/status",
    ] {
        let c = &topics[t];
        let channel = dualcam_record::topics::channel(t);
        assert_eq!(
            counts.get(&channel).copied().unwrap_or(0),
            c["recorded"].as_u64().unwrap(),
            "{t}: the file against the recorder's count"
        );
        assert!(c["recorded"].as_u64().unwrap() > 0, "{t} was recorded");
    }
    for t in [
        "trigger",
        "plant",
        "frames/ground",
        "frames/onboard",
        "blobs/ground",
        "blobs/onboard",
    ] {
        let s = &seqs[&dualcam_record::topics::channel(t)];
        let gaps: u64 = s
            .windows(2)
            .map(|w| u64::from(w[1].saturating_sub(w[0]).saturating_sub(1)))
            .sum();
        assert!(
            gaps <= topics[t]["missed"].as_u64().unwrap(),
            "{t}: {gaps} seqs missing from the file, the recorder counted {} missed",
            topics[t]["missed"]
        );
        if topics[t]["missed"] == 0 {
            assert_eq!(gaps, 0, "{t}: seq contiguous");
        }
        assert!(s.len() >= 200, "{t}: {} messages in 10 s at 30 Hz", s.len());
    }
    // every image at --frames all (the default) but those the recorder counts as missed (a
    // busy machine), with Foxglove's schemas
    for cam in ["ground", "onboard"] {
        let c = &topics[&format!("frames/{cam}")];
        let images = counts.get(&format!("/frames/{cam}")).copied().unwrap_or(0);
        assert_eq!(images, c["images"].as_u64().unwrap(), "{cam}: {c}");
        assert_eq!(
            images + c["images_missed"].as_u64().unwrap(),
            counts[&format!("/frames/{cam}/header")],
            "{cam}: every header has its image or a counted miss"
        );
    }
    let images_complete = ["ground", "onboard"]
        .iter()
        .all(|cam| topics[&format!("frames/{cam}")]["images_missed"] == 0);
    assert_eq!(
        schemas["/frames/ground"],
        ("foxglove.RawImage".into(), "protobuf".into())
    );
    assert_eq!(
        schemas["/blobs/ground/annotations"].0,
        "foxglove.ImageAnnotations"
    );
    assert_eq!(schemas["/pose/transform"].0, "foxglove.FrameTransform");
    assert_eq!(
        schemas["/pose"],
        ("dualcam.PoseEstimate".into(), "jsonschema".into())
    );
    assert!(counts.get("/supervisor/events").copied().unwrap_or(0) > 5);
    // the shipped Foxglove layout opens on the recording as on the live view: every topic
    // it names is a channel of the file, with messages
    for t in crate::util::layout_topics() {
        assert!(
            counts.get(t.as_str()).copied().unwrap_or(0) > 0,
            "the layout names {t}, which the recording does not hold (channels: {:?})",
            counts.keys().collect::<Vec<_>>()
        );
    }
    // attachments: the manifest and the files its arguments name
    let rec = dualcam_record::read::Recording::open(&file).unwrap();
    let extras = rec.extras();
    for name in [
        "manifest.toml",
        "deploy/rigs/sim.toml",
        "deploy/colors/sim.txt",
        "deploy/missions/sim.toml",
    ] {
        let got = extras
            .attachment(name)
            .unwrap_or_else(|| panic!("{name} attached"));
        if name != "manifest.toml" {
            assert_eq!(got, std::fs::read(repo().join(name)).unwrap(), "{name}");
        }
    }
    let scan = rec.scan();
    // heartbeats are counted by each process that beats (Heartbeat@2): per instance and pid
    // the seqs rise from 1, and their gaps are what the recorder counted as missed
    let mut beats: BTreeMap<(String, u32), Vec<u64>> = BTreeMap::new();
    for m in scan.messages.iter().filter(|m| m.channel == "/heartbeat") {
        let h: dualcam_ipc::Heartbeat = m.decode().unwrap();
        let name = dualcam_ipc::name_str(&h.instance);
        beats.entry((name, h.pid)).or_default().push(h.seq);
    }
    assert!(beats.len() >= 8, "heartbeats of {} processes", beats.len());
    let mut beat_gaps = 0;
    for (who, s) in &beats {
        assert!(s[0] >= 1, "{who:?}: heartbeats counted from 1 ({s:?})");
        assert!(s.windows(2).all(|w| w[1] > w[0]), "{who:?}: {s:?}");
        beat_gaps += s.windows(2).map(|w| w[1] - w[0] - 1).sum::<u64>();
    }
    // the file lacks what never arrived (the recorder's seq gaps) and what its queue could
    // not take: no fewer than the first, no more than both (a tally keyed by the topic alone
    // counted the processes' interleaving as gaps)
    let hb = &topics["heartbeat"];
    let (seq_gaps, hb_missed) = (
        hb["seq_gaps"].as_u64().unwrap(),
        hb["missed"].as_u64().unwrap(),
    );
    assert!(
        seq_gaps <= beat_gaps && beat_gaps <= hb_missed,
        "{beat_gaps} heartbeats missing from the file; the recorder counted {seq_gaps} never \
         arrived and {hb_missed} missed in all"
    );
    // a decoded RawImage is the frame as captured: its size and the header's
    let img = scan
        .messages
        .iter()
        .find(|m| m.channel == "/frames/onboard")
        .unwrap()
        .raw_image()
        .unwrap();
    assert_eq!(
        (img.width, img.height, img.encoding.as_str()),
        (640, 480, "yuyv")
    );
    assert_eq!(img.data.len(), 640 * 480 * 2);

    // the PyPI mcap package reads the same file and counts the same
    let script = r#"
import json, sys
from mcap.reader import make_reader
counts, pose = {}, None
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    for schema, channel, message in r.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.topic == "/pose" and pose is None:
            pose = json.loads(message.data)
    names = sorted(a.name for a in r.iter_attachments())
print(json.dumps({"counts": counts, "pose": pose, "attachments": names}))
"#;
    let out = Command::new(python())
        .args(["-c", script, file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for (ch, n) in &counts {
        assert_eq!(
            py["counts"][ch].as_u64(),
            Some(*n),
            "python's count of {ch}"
        );
    }
    assert_eq!(py["pose"]["position"].as_array().map(Vec::len), Some(3));
    assert!(
        py["attachments"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a == "manifest.toml")
    );

    // inspect agrees, exports and plots
    let (ok, out, err) = dualcam(&["inspect", file.to_str().unwrap(), "--json"]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["finished"], true);
    assert_eq!(v["messages"].as_u64(), Some(counts.values().sum::<u64>()));
    let exports = tmp.path().join("exports");
    let (ok, out, err) = dualcam(&[
        "inspect",
        file.to_str().unwrap(),
        "--export",
        "csv",
        "--plot",
        "--out",
        exports.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(!out.contains("MISMATCH"), "{out}");
    let poses = std::fs::read_to_string(exports.join("recording-poses.csv")).unwrap();
    assert_eq!(poses.lines().count() as u64, counts["/pose"] + 1);
    assert!(
        std::fs::metadata(exports.join("recording-flight.png"))
            .unwrap()
            .len()
            > 10_000
    );

    // the replay through the real trackers, estimator, controller, transmitter: bit-exact
    // (from the blob lists when a busy machine cost the recording images)
    let replace = if images_complete {
        "cameras"
    } else {
        "trackers"
    };
    let (ok, out, err) = dualcam(&[
        "replay",
        file.to_str().unwrap(),
        "--runs",
        runs_s,
        "--replace",
        replace,
    ]);
    assert!(ok, "dualcam replay failed:\n{out}\n{err}");
    assert!(out.contains("bit for bit"), "{out}");
    let replay_run = PathBuf::from(std::fs::read_to_string(runs.join("latest")).unwrap());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(replay_run.join("replay.json")).unwrap())
            .unwrap();
    assert_eq!(report["bit_exact"], true);
    for c in report["topics"].as_array().unwrap() {
        assert_eq!(c["compared"], c["recorded"], "{c}");
        assert_eq!(c["identical"], c["compared"], "{c}");
        assert!(c["compared"].as_u64().unwrap() >= 200, "{c}");
    }

    // damage: a truncated file says how much is readable; a corrupt one where it broke
    let bytes = std::fs::read(&file).unwrap();
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let (ok, out, err) = dualcam(&["inspect", cut.to_str().unwrap()]);
    assert!(!ok, "a truncated file is an error");
    assert!(out.contains("NOT finished"), "{out}");
    assert!(
        err.contains("damaged") && err.contains("messages were readable"),
        "{err}"
    );
    let readable_of = |err: &str| -> u64 {
        err.split(" messages were readable")
            .next()
            .and_then(|s| s.split_whitespace().last())
            .and_then(|n| n.parse().ok())
            .unwrap_or(0)
    };
    let readable = readable_of(&err);
    let total: u64 = counts.values().sum();
    assert!(
        readable > total / 3 && readable < total,
        "{readable} of {total} readable from 60% of the file: {err}"
    );
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    for b in &mut bad[mid..mid + 4096] {
        *b = 0x5a;
    }
    let corrupt = tmp.path().join("corrupt.mcap");
    std::fs::write(&corrupt, &bad).unwrap();
    let (ok, _, err) = dualcam(&["inspect", corrupt.to_str().unwrap()]);
    assert!(!ok && err.contains("damaged"), "{err}");
    // MCAP's chunks are independent: the damaged one is skipped, said, and the rest read
    let readable = readable_of(&err);
    assert!(
        err.contains("skipped") && readable as f64 > 0.75 * total as f64 && readable < total,
        "{readable} of {total} read past 4 KiB of damage in the middle: {err}"
    );
    // --recover: a finished file of every intact message, which reads clean
    let fixed = tmp.path().join("fixed.mcap");
    let (ok, out, err) = dualcam(&[
        "inspect",
        corrupt.to_str().unwrap(),
        "--recover",
        fixed.to_str().unwrap(),
    ]);
    assert!(ok && out.contains("skipped bytes"), "{out}{err}");
    let (ok, out, err) = dualcam(&["inspect", fixed.to_str().unwrap(), "--json"]);
    assert!(ok, "the recovered file reads clean: {out}{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let recovered: u64 = v["channels"]
        .as_object()
        .unwrap()
        .values()
        .map(|c| c["count"].as_u64().unwrap())
        .sum();
    assert_eq!(recovered, readable, "{out}");
    let (ok, _, err) = dualcam(&[
        "inspect",
        corrupt.to_str().unwrap(),
        "--recover",
        fixed.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("exists"), "never over a file: {err}");
    let not = tmp.path().join("not.mcap");
    std::fs::write(&not, b"hello").unwrap();
    let (ok, _, err) = dualcam(&["inspect", not.to_str().unwrap()]);
    assert!(!ok && err.contains("not an MCAP recording"), "{err}");
}

#[test]
fn the_recorder_is_part_of_the_plan_and_bad_record_settings_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    // --record adds the recorder, first, subscribing the set's topics
    let (ok, out, err) = dualcam(&["up", "--dry-run", "--record", "--frames", "every:3"]);
    assert!(ok, "{err}");
    assert!(out.contains(" 1. recorder"), "{out}");
    assert!(out.contains("--frames every:3"), "{out}");
    // --ring: the recorder with its ring and the ring's defaults; not with --record, and
    // --frames alone has nothing to apply to
    let (ok, out, err) = dualcam(&["up", "--dry-run", "--ring", "5"]);
    assert!(ok, "{err}");
    assert!(
        out.contains("--frames every:3 --compress lz4") && out.contains("--ring 5"),
        "{out}"
    );
    let (ok, _, err) = dualcam(&["up", "--dry-run", "--ring", "5", "--record"]);
    assert!(!ok && err.contains("cannot be used with"), "{err}");
    let (ok, _, err) = dualcam(&["up", "--dry-run", "--frames", "none"]);
    assert!(!ok && err.contains("add --record"), "{err}");
    // [record] in a manifest does the same; a bad value names its key and line
    let text = std::fs::read_to_string(repo().join("deploy/sim.toml")).unwrap();
    let good = tmp.path().join("rec.toml");
    std::fs::write(
        &good,
        format!("{text}\n[record]\nframes = \"none\"\ncompress = \"lz4\"\n"),
    )
    .unwrap();
    let (ok, out, err) = dry_run(&good);
    assert!(ok, "{err}");
    assert!(out.contains("--frames none --compress lz4"), "{out}");
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, format!("{text}\n[record]\nframes = \"every:0\"\n")).unwrap();
    let (ok, _, err) = dry_run(&bad);
    assert!(!ok);
    assert!(
        err.contains("record.frames") && err.contains("every:N"),
        "{err}"
    );
    let lines = text.lines().count();
    assert!(
        err.contains(&format!(":{}:", lines + 3)),
        "the line of the key: {err}"
    );
    // the recorder never overwrites a recording, and refuses a bad policy as a usage error
    let existing = tmp.path().join("x.mcap");
    std::fs::write(&existing, b"keep me").unwrap();
    let out = Command::new(bin("dualcam-recorder"))
        .args(["--out", existing.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("never overwritten"));
    assert_eq!(std::fs::read(&existing).unwrap(), b"keep me");
    let out = Command::new(bin("dualcam-recorder"))
        .args(["--frames", "some", "--out", "/nonexistent/x.mcap"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("every:N"));
    // a replay of a file that is not there names it
    let (ok, _, err) = dualcam(&["replay", "/nonexistent.mcap"]);
    assert!(!ok && err.contains("/nonexistent.mcap"), "{err}");
}

#[test]
fn the_ring_keeps_the_seconds_around_a_restart_and_a_save_by_hand() {
    let _heavy = crate::util::heavy();
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    let runs_s = runs.to_str().unwrap();
    let mut up = dualcam_runtime::child::ChildGuard::spawn(
        "up --ring",
        Command::new(bin("dualcam"))
            .args(["up", "--ring", "3", "--duration", "40", "--runs", runs_s])
            .current_dir(repo())
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null()),
    )
    .unwrap();
    let dir = crate::util::wait_for_run(&runs, std::time::Duration::from_secs(60));
    crate::util::wait_for_hover(
        &crate::util::ipc_of_run(&dir),
        std::time::Duration::from_secs(60),
    );
    let d = dir.to_str().unwrap();
    // a restart is a trigger: its file comes its after-time later
    let (ok, out, err) = dualcam(&["restart", "estimator", "--run", d]);
    assert!(ok, "{out}{err}");
    let saved = |n: usize| {
        crate::util::events_of(&dir)
            .into_iter()
            .filter_map(|e| match e {
                dualcam_supervisor::events::Event::RingSaved {
                    file,
                    trigger,
                    joined,
                    ..
                } => Some((file, trigger, joined)),
                _ => None,
            })
            .nth(n)
    };
    crate::util::wait_until(
        std::time::Duration::from_secs(20),
        "the restart's file",
        || saved(0).is_some(),
    );
    // by hand, with nothing pending: a file of its own, named by the reason
    let (ok, out, err) = dualcam(&[
        "record", "save", "--reason", "by-hand", "--wait", "20", "--run", d,
    ]);
    assert!(ok && out.contains("ring-002-by-hand.mcap"), "{out}{err}");
    // the plant frozen for 0.75 s (under its 1 s heartbeat deadline: no hang, no restart):
    // the stages it drives starve, a burst of deadline misses, a trigger (the transmitter's
    // failsafe, with no command for as long, may come first: the burst then joins its save)
    let plant = crate::util::pid_of(&dir, "plant").expect("the plant's pid");
    // SAFETY: signals to a process of the set this test started.
    assert_eq!(unsafe { libc::kill(plant as i32, libc::SIGSTOP) }, 0);
    std::thread::sleep(std::time::Duration::from_millis(750));
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(plant as i32, libc::SIGCONT) }, 0);
    crate::util::wait_until(
        std::time::Duration::from_secs(20),
        "the deadline-miss burst's file",
        || saved(2).is_some(),
    );
    let (status, _) = up.stop(std::time::Duration::from_secs(30)).unwrap();
    assert!(status.success());
    // the restart's file: on a loaded machine the transmitter's failsafe (no command while
    // the estimator restarts) may be read first, and the restart then joins its save
    let first = saved(0).unwrap();
    assert!(
        std::iter::once(&first.1)
            .chain(&first.2)
            .any(|t| t == "restart-estimator"),
        "{first:?}"
    );
    assert_eq!(saved(1).unwrap().1, "by-hand");
    let third = saved(2).unwrap();
    assert!(
        std::iter::once(&third.1)
            .chain(&third.2)
            .any(|t| t.starts_with("deadline-misses-")),
        "{third:?}"
    );
    assert!(third.0.contains("ring-003-"), "{third:?}");
    // the planned stop's landing is no trigger; on a loaded machine (one core kept busy) the
    // load may make a later burst of deadline misses, or a failsafe, a real trigger of its own
    let later: Vec<_> = (3..).map_while(&saved).collect();
    assert!(
        later.iter().all(|(_, trigger, joined)| {
            std::iter::once(trigger)
                .chain(joined)
                .all(|t| t.starts_with("deadline-misses-") || t == "failsafe")
        }),
        "the planned stop's landing is no trigger: saves after the third: {later:?}"
    );
    let ring: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("ring.json")).unwrap()).unwrap();
    for (i, s) in ring["ring"]["saves"].as_array().unwrap().iter().enumerate() {
        // the seconds before (the ring was full by then) and after the trigger; a later save
        // of the load's own may be cut short by the set's stop, and is only read
        assert!(s["before_s"].as_f64().unwrap() > 2.5, "{s}");
        if i < 3 {
            assert!(s["after_s"].as_f64().unwrap() > 2.5, "{s}");
        }
        let file = s["file"].as_str().unwrap();
        let (ok, out, err) = dualcam(&["inspect", file, "--json"]);
        assert!(ok, "{file} reads clean: {err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        for ch in ["/pose", "/command", "/frames/ground", "/plant"] {
            assert!(
                v["channels"][ch]["count"].as_u64().unwrap_or(0) > 30,
                "{file} {ch}: {}",
                v["channels"][ch]
            );
        }
    }
    assert!(
        !dir.join("recording.mcap").exists(),
        "a ring writes no whole recording"
    );
    // a set without a ring says so
    std::fs::create_dir_all(tmp.path().join("plain")).unwrap();
    let (mut plain, pdir) = crate::util::start_set(
        &tmp.path().join("plain"),
        &std::fs::read_to_string(repo().join("deploy/sim.toml")).unwrap(),
        "plant",
    );
    let (ok, _, err) = dualcam(&["record", "save", "--run", pdir.to_str().unwrap()]);
    assert!(!ok && err.contains("dualcam up --ring"), "{err}");
    plain.stop(std::time::Duration::from_secs(30)).unwrap();
}
