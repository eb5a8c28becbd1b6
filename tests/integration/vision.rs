//! Cameras and trackers as processes: two simulated cameras on the plant's common trigger
//! and two trackers find the blobs where the camera model says; a recorded video plays
//! through the file source and `dualcam track`; bad sources and tables are refused clearly.

use std::collections::BTreeMap;
use std::io::Read;
use std::time::{Duration, Instant};

use dualcam_camera::model::{CameraId, Rig, body_pose};
use dualcam_camera::render::{BlobState, RenderConfig, Renderer};
use dualcam_camera::yuv::yuyv_to_rgb;
use dualcam_ipc::{BlobList, Trigger, names};
use dualcam_runtime::{Qos, open_publisher, open_subscriber};
use iceoryx2::prelude::*;
use opencv::prelude::*;

use crate::util::{TestWorld, circling_pose, dualcam_stdout, run_to_end, sim_table};

/// A 30 Hz VGA MJPG video writer at `path`.
fn mjpg_writer(path: &std::path::Path) -> opencv::videoio::VideoWriter {
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let vw = opencv::videoio::VideoWriter::new(
        path.to_str().unwrap(),
        fourcc,
        30.0,
        opencv::core::Size::new(640, 480),
        true,
    )
    .unwrap();
    assert!(vw.is_opened().unwrap());
    vw
}

/// A rendered YUYV frame as an owned BGR Mat, for OpenCV's writers.
fn bgr_mat(frame: &[u8]) -> opencv::core::Mat {
    let mut rgb = Vec::new();
    yuyv_to_rgb(frame, &mut rgb);
    let mut m = opencv::core::Mat::new_rows_cols_with_default(
        480,
        640,
        opencv::core::CV_8UC3,
        opencv::core::Scalar::all(0.0),
    )
    .unwrap();
    for (dst, c) in m
        .data_bytes_mut()
        .unwrap()
        .chunks_exact_mut(3)
        .zip(rgb.chunks_exact(3))
    {
        dst.copy_from_slice(&[c[2], c[1], c[0]]);
    }
    m
}

#[test]
fn two_cameras_on_one_trigger_and_two_trackers_find_every_blob() {
    let w = TestWorld::new("vision");
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let d = &w.ipc.deployment;
    let trig = open_publisher::<Trigger>(&node, d, names::TRIGGER, Qos::TRIGGER).unwrap();
    let ground =
        open_subscriber::<BlobList>(&node, d, names::BLOBS_GROUND, Qos::STREAM, None).unwrap();
    let onboard =
        open_subscriber::<BlobList>(&node, d, names::BLOBS_ONBOARD, Qos::STREAM, None).unwrap();
    let t = sim_table();
    let t = t.to_str().unwrap();
    let _tg = w.spawn(
        "tracker-ground",
        "dualcam-tracker",
        &["--camera", "ground", "--table", t],
    );
    let _to = w.spawn(
        "tracker-onboard",
        "dualcam-tracker",
        &["--camera", "onboard", "--table", t],
    );
    let _cg = w.spawn("camera-ground", "dualcam-camera", &["--camera", "ground"]);
    let _co = w.spawn("camera-onboard", "dualcam-camera", &["--camera", "onboard"]);

    let rig = Rig::default();
    let mut sent: BTreeMap<u64, Trigger> = BTreeMap::new();
    let mut got: BTreeMap<(u8, u64), BlobList> = BTreeMap::new();
    let start = Instant::now();
    let mut seq = 0u64;
    let mut next = Instant::now();
    // trigger at 30 Hz until 60 seqs have both lists, or 20 s
    while start.elapsed() < Duration::from_secs(20) {
        if Instant::now() >= next {
            let (p, ypr) = circling_pose(seq);
            let tr = Trigger {
                seq,
                capture_ns: dualcam_runtime::now_ns(),
                sim_time_ns: seq * 33_333_333,
                position: p,
                yaw_pitch_roll: ypr,
                ..Trigger::default()
            };
            trig.send_copy(tr).unwrap();
            sent.insert(seq, tr);
            seq += 1;
            next += Duration::from_millis(33);
        }
        for sub in [&ground, &onboard] {
            sub.drain(|l| {
                got.insert((l.camera, l.trace.seq), *l);
            });
        }
        let both = sent
            .keys()
            .filter(|s| got.contains_key(&(0, **s)) && got.contains_key(&(1, **s)))
            .count();
        if both >= 60 {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let both: Vec<u64> = sent
        .keys()
        .copied()
        .filter(|s| got.contains_key(&(0, *s)) && got.contains_key(&(1, *s)))
        .collect();
    assert!(
        both.len() >= 60,
        "only {} seqs have both blob lists\n{}",
        both.len(),
        w.logs()
    );
    let mut checked = 0;
    for s in &both {
        let tr = sent[s];
        let body = body_pose(tr.position, tr.yaw_pitch_roll);
        for cam in [CameraId::Ground, CameraId::Onboard] {
            let list = got[&(cam as u8, *s)];
            // the frame carries the trigger's instant; every stage stamp follows it
            assert_eq!(list.trace.capture_ns, tr.capture_ns);
            assert!(
                list.trace.publish_ns >= list.trace.capture_ns
                    && list.trace.tracked_ns >= list.trace.publish_ns
            );
            // the truth of this instant: render it here with the same model (noise aside)
            let mut r = Renderer::new(
                cam,
                rig.clone(),
                RenderConfig {
                    noise_std: 0.0,
                    ..RenderConfig::default()
                },
            );
            let mut frame = vec![0u8; r.frame_len()];
            let truth = r.render(&body, &mut frame);
            for t in truth.iter().filter(|t| t.state == BlobState::Visible) {
                let b = list
                    .blobs()
                    .iter()
                    .find(|b| b.class == t.class)
                    .unwrap_or_else(|| {
                        panic!(
                            "seq {s} {cam:?}: blob {} missing from {:?}",
                            t.number,
                            list.blobs()
                        )
                    });
                let err = ((f64::from(b.u) - t.u).powi(2) + (f64::from(b.v) - t.v).powi(2)).sqrt();
                assert!(
                    err < 0.5,
                    "seq {s} {cam:?} blob {}: {err:.2} px off",
                    t.number
                );
                checked += 1;
            }
            assert!(list.blobs().len() <= truth.len(), "nothing invented");
        }
    }
    assert!(checked >= 60 * 4, "only {checked} visible blobs checked");
}

#[test]
fn a_recorded_video_plays_through_the_file_camera_and_dualcam_track() {
    let w = TestWorld::new("video");
    // record 20 rendered frames with OpenCV's VideoWriter (lossless FFV1 if present, else MJPG)
    let rig = Rig::default();
    let mut r = Renderer::new(
        CameraId::Ground,
        rig,
        RenderConfig {
            noise_std: 0.0,
            ..RenderConfig::default()
        },
    );
    let mut frame = vec![0u8; r.frame_len()];
    let path = w.dir.path().join("clip.avi");
    let mut vw = mjpg_writer(&path);
    let mut truths = Vec::new();
    for i in 0..20u64 {
        let (p, ypr) = circling_pose(i * 5);
        truths.push(r.render(&body_pose(p, ypr), &mut frame));
        vw.write(&bgr_mat(&frame)).unwrap();
    }
    vw.release().unwrap();

    // dualcam track prints one line per frame with the blobs near the truth (MJPG is lossy)
    let out = dualcam_track(&path, "ground");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 20);
    for (line, truth) in lines.iter().zip(&truths) {
        for t in truth.iter().filter(|t| t.state == BlobState::Visible) {
            let b = line["blobs"]
                .as_array()
                .unwrap()
                .iter()
                .find(|b| b["class_index"] == t.class)
                .unwrap_or_else(|| {
                    panic!("frame {}: blob {} missing: {line}", line["frame"], t.number)
                });
            let (u, v) = (b["u"].as_f64().unwrap(), b["v"].as_f64().unwrap());
            assert!(
                ((u - t.u).powi(2) + (v - t.v).powi(2)).sqrt() < 1.0,
                "{line}"
            );
        }
    }

    // the file camera publishes every frame once and stops at the end; the tracker sees them
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let blobs = open_subscriber::<BlobList>(
        &node,
        &w.ipc.deployment,
        names::BLOBS_GROUND,
        Qos::STREAM,
        None,
    )
    .unwrap();
    let _tracker = w.spawn(
        "tracker",
        "dualcam-tracker",
        &[
            "--camera",
            "ground",
            "--table",
            sim_table().to_str().unwrap(),
        ],
    );
    w.wait_beating(&["tracker@ground"], Duration::from_secs(60));
    let src = format!("file:{}", path.display());
    let mut cam = w.spawn(
        "camera",
        "dualcam-camera",
        &["--camera", "ground", "--source", &src],
    );
    let mut cam_out = cam.inner().unwrap().stdout.take().unwrap();
    let mut seqs = Vec::new();
    w.wait(
        Duration::from_secs(10),
        "20 blob lists from the file",
        || {
            blobs.drain(|l| seqs.push(l.trace.seq));
            seqs.len() >= 20
        },
    );
    let status = cam
        .wait_timeout(Duration::from_secs(5))
        .expect("the camera ends with the file");
    assert!(status.success(), "{}", w.logs());
    let mut s = String::new();
    cam_out.read_to_string(&mut s).unwrap();
    let summary: serde_json::Value = serde_json::from_str(s.trim()).unwrap();
    assert_eq!(summary["published"], 20, "{summary}");
    assert_eq!(seqs, (0..20).collect::<Vec<u64>>());
}

#[test]
fn bad_sources_and_tables_are_refused_clearly() {
    let w = TestWorld::new("visionbad");
    let ipc = w.ipc.to_args();
    fn with<'a>(ipc: &'a [String], extra: &[&'a str]) -> Vec<&'a str> {
        let mut v: Vec<&str> = ipc.iter().map(String::as_str).collect();
        v.extend(extra);
        v
    }
    let (code, err) = run_to_end(
        "dualcam-camera",
        &with(
            &ipc,
            &["--camera", "ground", "--source", "v4l2:/dev/video99"],
        ),
    );
    assert_eq!(code, Some(1));
    assert!(
        err.contains("/dev/video99") && err.contains("does not exist"),
        "{err}"
    );
    // an image of another size than the rig's camera: refused, never published (found at
    // the first frame, after the node is up: its own world, so the check below holds)
    let w2 = TestWorld::new("visionsize");
    let ipc2 = w2.ipc.to_args();
    let small = w2.dir.path().join("small.png");
    let m = opencv::core::Mat::new_rows_cols_with_default(
        240,
        320,
        opencv::core::CV_8UC3,
        opencv::core::Scalar::all(90.0),
    )
    .unwrap();
    assert!(
        opencv::imgcodecs::imwrite(small.to_str().unwrap(), &m, &opencv::core::Vector::new())
            .unwrap()
    );
    let src = format!("file:{}", small.display());
    let (code, err) = run_to_end(
        "dualcam-camera",
        &with(&ipc2, &["--camera", "ground", "--source", &src]),
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("delivers 320x240") && err.contains("at 640x480"),
        "{err}"
    );
    let (code, err) = run_to_end(
        "dualcam-camera",
        &with(&ipc, &["--camera", "ground", "--source", "usb0"]),
    );
    assert_eq!(code, Some(2));
    assert!(err.contains("sim, v4l2:/dev/videoN or file:PATH"), "{err}");
    let (code, err) = run_to_end(
        "dualcam-camera",
        &with(&ipc, &["--camera", "ground", "--pose", "1,2,3"]),
    );
    assert_eq!(code, Some(2), "a bad value is a usage error: {err}");
    assert!(err.contains("six numbers"), "{err}");
    let bad = w.dir.path().join("bad.txt");
    std::fs::write(&bad, "dualcam-colortable 1\nclass red y=1-2 u=3\n").unwrap();
    let (code, err) = run_to_end(
        "dualcam-tracker",
        &with(
            &ipc,
            &["--camera", "ground", "--table", bad.to_str().unwrap()],
        ),
    );
    assert_eq!(code, Some(1));
    assert!(
        err.contains("bad.txt:2:") && err.contains("v= is missing"),
        "{err}"
    );
    assert!(
        w.shm().is_empty(),
        "refused starts leave nothing: {:?}",
        w.shm()
    );
}

#[test]
fn a_colour_table_is_built_from_labelled_image_rectangles() {
    let w = TestWorld::new("ctable");
    // an image of two blobs, written with OpenCV, labelled by rectangles inside them
    let mut r = Renderer::new(CameraId::Ground, Rig::default(), RenderConfig::default());
    let mut frame = vec![0u8; r.frame_len()];
    let truth = r.render(&body_pose([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]), &mut frame);
    let png = w.dir.path().join("blobs.png");
    let m = bgr_mat(&frame);
    assert!(
        opencv::imgcodecs::imwrite(png.to_str().unwrap(), &m, &opencv::core::Vector::new())
            .unwrap()
    );
    let rect = |n: u8| {
        let t = truth.iter().find(|t| t.number == n).unwrap();
        format!(
            "{}:{}:{},{},8,8",
            if n == 1 { "red" } else { "green" },
            png.display(),
            t.u as i32 - 4,
            t.v as i32 - 4
        )
    };
    let out = w.dir.path().join("table.txt");
    let (code, err) = run_to_end(
        "dualcam",
        &[
            "colortable",
            "--sample",
            &rect(1),
            "--sample",
            &rect(3),
            "-o",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(0), "{err}");
    let table = dualcam_tracker::table::ColorTable::load(&out).unwrap();
    assert_eq!(table.classes.len(), 2);
    let mut tracker = dualcam_tracker::cmvision::Tracker::new(table, Default::default());
    let found = tracker.track(&frame, 640, 480, 1280).unwrap();
    assert_eq!(
        found.iter().map(|b| b.class).collect::<Vec<_>>(),
        vec![0, 1],
        "{found:?}"
    );
    // a rectangle outside the image is refused with the spec named
    let (code, err) = run_to_end(
        "dualcam",
        &[
            "colortable",
            "--sample",
            &format!("red:{}:630,470,20,20", png.display()),
            "-o",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(1));
    assert!(err.contains("outside the 640x480 frame"), "{err}");
}

/// Runs `dualcam track INPUT --camera CAMERA` with the sim table; returns its stdout.
fn dualcam_track(input: &std::path::Path, camera: &str) -> String {
    let table = sim_table();
    dualcam_stdout(&[
        "track",
        input.to_str().unwrap(),
        "--camera",
        camera,
        "--table",
        table.to_str().unwrap(),
    ])
}

/// Writes a YUYV frame as a PNG through OpenCV.
fn write_png(frame: &[u8], path: &std::path::Path) {
    let m = bgr_mat(frame);
    assert!(
        opencv::imgcodecs::imwrite(path.to_str().unwrap(), &m, &opencv::core::Vector::new())
            .unwrap()
    );
}

#[test]
fn dualcam_track_and_dualcam_estimate_recover_a_pose_from_two_images() {
    let w = TestWorld::new("estimatecli");
    let (p, ypr) = ([0.25, 0.15, 1.25], [0.4, 0.05, -0.03]);
    let body = body_pose(p, ypr);
    let mut lines = String::new();
    for (cam, name) in [(CameraId::Ground, "ground"), (CameraId::Onboard, "onboard")] {
        let mut r = Renderer::new(cam, Rig::default(), RenderConfig::default());
        let mut frame = vec![0u8; r.frame_len()];
        r.render(&body, &mut frame);
        let png = w.dir.path().join(format!("{name}.png"));
        write_png(&frame, &png);
        lines += &dualcam_track(&png, name);
    }
    let input = w.dir.path().join("blobs.jsonl");
    std::fs::write(&input, &lines).unwrap();
    let out = dualcam_stdout(&["estimate", "--input", input.to_str().unwrap()]);
    let line: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(line["valid"], true, "{line}");
    assert_eq!(line["fallback"], false, "{line}");
    let pos: Vec<f64> = line["position_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for k in 0..3 {
        assert!((pos[k] - p[k]).abs() < 0.01, "{line}");
    }
    let ang: Vec<f64> = line["yaw_pitch_roll_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for k in 0..3 {
        assert!((ang[k] - ypr[k].to_degrees()).abs() < 1.0, "{line}");
    }
    // a malformed line is refused with its number
    std::fs::write(&input, format!("{lines}{{\"frame\": 1}}\n")).unwrap();
    let (code, err) = run_to_end("dualcam", &["estimate", "--input", input.to_str().unwrap()]);
    assert_eq!(code, Some(1));
    assert!(err.contains("blobs.jsonl:3"), "{err}");
}

/// A camera stalled while triggers keep coming (SIGSTOP, as a host that stops scheduling
/// it) renders every trigger still queued when it runs again, oldest first, like a
/// triggered sensor whose frames wait in its driver's queue; the triggers overwritten in
/// the queue are the only ones missing, and its summary counts both.
#[test]
fn a_stalled_camera_catches_up_on_its_queued_triggers_in_order() {
    let w = TestWorld::new("stall");
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let d = &w.ipc.deployment;
    let trig = open_publisher::<Trigger>(&node, d, names::TRIGGER, Qos::TRIGGER).unwrap();
    let frames = open_subscriber::<dualcam_ipc::Frame>(
        &node,
        d,
        names::frames(CameraId::Onboard),
        Qos::FRAMES,
        None,
    )
    .unwrap();
    let mut cam = w.spawn("camera", "dualcam-camera", &["--camera", "onboard"]);
    let mut cam_out = cam.inner().unwrap().stdout.take().unwrap();
    let mut seq = 0u64;
    let send = |seq: &mut u64| {
        let (p, ypr) = circling_pose(*seq);
        trig.send_copy(Trigger {
            seq: *seq,
            capture_ns: dualcam_runtime::now_ns(),
            sim_time_ns: *seq * 33_333_333,
            position: p,
            yaw_pitch_roll: ypr,
            ..Trigger::default()
        })
        .unwrap();
        *seq += 1;
    };
    let mut got: Vec<u64> = Vec::new();
    // until the camera answers: it is subscribed from then on
    w.wait(Duration::from_secs(10), "the camera's first frame", || {
        send(&mut seq);
        std::thread::sleep(Duration::from_millis(33));
        frames.drain(|f| got.push(f.trace.seq));
        !got.is_empty()
    });
    let first = seq;
    for _ in 0..5 {
        send(&mut seq);
        std::thread::sleep(Duration::from_millis(33));
    }
    w.wait(Duration::from_secs(5), "five frames in step", || {
        frames.drain(|f| got.push(f.trace.seq));
        got.last() == Some(&(first + 4))
    });
    // stall it for the queue's length and 3 more
    let depth = Qos::TRIGGER.buffer as u64;
    // SAFETY: signals to our own child process.
    assert_eq!(unsafe { libc::kill(cam.pid() as i32, libc::SIGSTOP) }, 0);
    std::thread::sleep(Duration::from_millis(100));
    let stalled = seq;
    for _ in 0..depth + 3 {
        send(&mut seq);
        std::thread::sleep(Duration::from_millis(10));
    }
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(cam.pid() as i32, libc::SIGCONT) }, 0);
    for _ in 0..4 {
        std::thread::sleep(Duration::from_millis(33));
        frames.drain(|f| got.push(f.trace.seq));
        send(&mut seq);
    }
    let last = seq - 1;
    w.wait(Duration::from_secs(5), "the frames after the stall", || {
        frames.drain(|f| got.push(f.trace.seq));
        got.last() == Some(&last)
    });
    cam.stop(Duration::from_secs(5)).expect("the camera stops");
    let mut s = String::new();
    cam_out.read_to_string(&mut s).unwrap();
    let summary: serde_json::Value = serde_json::from_str(s.trim()).unwrap();
    let after: Vec<u64> = got.iter().copied().filter(|&s| s >= first).collect();
    let want: Vec<u64> = (first..stalled).chain(stalled + 3..=last).collect();
    assert_eq!(
        after, want,
        "every queued trigger once, in order; only the 3 overwritten missing (all: {got:?}; {summary})"
    );
    assert_eq!(summary["triggers_overwritten"], 3, "{summary}");
    assert!(
        summary["caught_up"].as_u64().unwrap() >= depth - 1,
        "the queued triggers came in one wake: {summary}"
    );
}

/// Cameras' videos (`--source file:`), recorded by the set that tracks them and flies on,
/// and replayed through the same binaries at the recorded pace: the trackers make the same
/// blob lists bit for bit. (Free-running file cameras pair by their timing, which a replay
/// does not reproduce, so poses and commands are compared and reported, not required.)
#[test]
fn videos_from_file_cameras_are_recorded_and_replay_through_the_trackers_bit_exact() {
    let _heavy = crate::util::heavy();
    let w = TestWorld::new("videorec");
    let mut clips = Vec::new();
    for camera in [CameraId::Ground, CameraId::Onboard] {
        let mut r = Renderer::new(
            camera,
            Rig::default(),
            RenderConfig {
                noise_std: 0.0,
                ..RenderConfig::default()
            },
        );
        let mut frame = vec![0u8; r.frame_len()];
        let clip = w.dir.path().join(format!("{}.avi", camera.as_str()));
        let mut vw = mjpg_writer(&clip);
        for i in 0..60u64 {
            let (p, ypr) = circling_pose(i * 2);
            r.render(&body_pose(p, ypr), &mut frame);
            vw.write(&bgr_mat(&frame)).unwrap();
        }
        vw.release().unwrap();
        clips.push(clip);
    }
    let camera = |name: &str, clip: &std::path::Path, after: &str| {
        format!(
            r#"
[[service]]
name = "camera-{name}"
binary = "dualcam-camera"
args = ["--camera", "{name}", "--source", "file:{}", "--rig", "deploy/rigs/sim.toml"]
instance = "camera@{name}"
after = ["{after}"]
restart = "never"
ends-set = true
"#,
            clip.display()
        )
    };
    let tracker = |name: &str| {
        format!(
            r#"
[[service]]
name = "tracker-{name}"
binary = "dualcam-tracker"
args = ["--camera", "{name}", "--table", "deploy/colors/sim.txt", "--rig", "deploy/rigs/sim.toml"]
instance = "tracker@{name}"
after = ["estimator"]
"#
        )
    };
    let text = format!(
        r#"[deployment]
name = "video"

[[service]]
name = "transmitter"
binary = "dualcam-transmitter"
args = ["--config", "deploy/transmitter/sim.toml", "--rig", "deploy/rigs/sim.toml"]

[[service]]
name = "controller"
binary = "dualcam-controller"
args = ["--controller", "backstepping", "--mission", "deploy/missions/hover.toml", "--generation", "1", "--rig", "deploy/rigs/sim.toml"]
instance = "controller@1"
after = ["transmitter"]

[[service]]
name = "estimator"
binary = "dualcam-estimator"
args = ["--method", "two-camera", "--rig", "deploy/rigs/sim.toml"]
after = ["controller"]
{}{}{}{}"#,
        tracker("ground"),
        tracker("onboard"),
        camera("ground", &clips[0], "tracker-ground"),
        camera("onboard", &clips[1], "tracker-onboard"),
    );
    let manifest = w.dir.path().join("video.toml");
    std::fs::write(&manifest, text).unwrap();
    let runs = w.dir.path().join("runs");
    let (m, r) = (manifest.to_str().unwrap(), runs.to_str().unwrap());
    let out = crate::util::dualcam_in_repo(&[
        "up",
        m,
        "--record",
        "--compress",
        "lz4",
        "--runs",
        r,
        "--duration",
        "60",
    ]);
    assert!(
        out.contains("completed"),
        "the first camera at its end stops the run: {out}"
    );
    let run = std::path::PathBuf::from(std::fs::read_to_string(runs.join("latest")).unwrap());
    let file = run.join("recording.mcap");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("recording.json")).unwrap())
            .unwrap();
    for t in ["frames/ground", "frames/onboard"] {
        let n = summary["topics"][t]["images"].as_u64().unwrap();
        assert!(n >= 50, "{t}: {n} images: {summary}");
    }
    let out = crate::util::dualcam_in_repo(&[
        "replay",
        file.to_str().unwrap(),
        "--runs",
        r,
        "--rate",
        "1",
    ]);
    for t in ["blobs/ground ", "blobs/onboard "] {
        let line = out
            .lines()
            .find(|l| l.trim_start().starts_with(t))
            .unwrap_or_else(|| panic!("{t}: {out}"));
        assert!(line.contains("bit-exact"), "{line}\n{out}");
        assert!(!line.contains("compared     0"), "{line}");
    }
    assert!(out.contains("pose ") && out.contains("command "), "{out}");
}
