//! The paper's §6 plan, live (`deploy/sim-marsupial.toml`): the ground camera rides the robot
//! (`dualcam-robot`), and the set takes off from its platform, follows it and lands on it
//! while it drives at 0.3 m/s; the recording holds the robot and replays bit for bit.

use crate::util::{dualcam_in, heavy, recorded_run, run_summary, service_summary};

#[test]
fn the_live_set_lands_on_the_robot_driving_at_a_third_of_a_metre_a_second() {
    let _heavy = heavy();
    let runs = tempfile::tempdir().unwrap();
    // take-off, 25 s following, the land-on (about 31 s in), and 10 s resting on the robot
    let runs_arg = runs.path().to_str().unwrap();
    let (run, out) = recorded_run(runs.path(), "deploy/sim-marsupial.toml", 42);
    crate::util::assert_restarts(&run, &[]);
    let controller = service_summary(&run, "controller");
    assert_eq!(controller["mission_done"], true, "{controller}\n{out}");

    // the robot drove its route, and saw the vehicle come down on its platform while it
    // drove: within 5 cm of the centre, slower than 0.3 m/s, motors stopped
    let robot = service_summary(&run, "robot");
    assert_eq!(robot["landed_on_platform"], true, "{robot}\n{out}");
    let v = &robot["vehicle"];
    let td = &v["touchdown"];
    let offset = v["offset_m"].as_f64().unwrap();
    assert!(
        offset < 0.05,
        "{offset} m off the platform's centre: {robot}"
    );
    let speed = td["speed_m_s"].as_f64().unwrap();
    assert!(
        speed > 0.0 && speed < 0.3,
        "touchdown at {speed} m/s: {robot}"
    );
    let driving = td["surface_speed_m_s"].as_f64().unwrap();
    assert!(
        (0.25..0.35).contains(&driving),
        "the platform moved at {driving} m/s at the touchdown: {robot}"
    );
    assert!(robot["distance_m"].as_f64().unwrap() > 8.0, "{robot}");
    // its odometry drifted (the wheels slip), and the estimator took the odometry
    assert!(
        robot["odometry_drift_m"].as_f64().unwrap() > 0.01,
        "{robot}"
    );
    let est = service_summary(&run, "estimator");
    let states = robot["states"].as_u64().unwrap();
    assert!(
        est["rover_states"].as_u64().unwrap() > states * 9 / 10,
        "{est}\n{robot}"
    );
    // the supervisor compares the poses (in the robot's frame) with the truth seen from the
    // robot: centimetres, not the metres the robot drove
    let summary = run_summary(&run);
    let err_cm = summary["tracking_error_cm_mean"].as_f64().unwrap();
    assert!(err_cm < 5.0, "pose error {err_cm} cm\n{summary}");
    assert!(
        summary["vehicle_down"]
            .as_str()
            .is_some_and(|c| c.starts_with("landed")),
        "{summary}"
    );

    // the recording holds the robot (its states, its frames, its platform) and replays the
    // controller bit for bit on the recorded poses
    let rec = run.join("recording.mcap");
    let (ok, text, err) = dualcam_in(&["inspect", "--json", rec.to_str().unwrap()]);
    assert!(ok, "{text}{err}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let ch = &v["channels"];
    let n = |c: &str| ch[c]["count"].as_u64().unwrap_or(0);
    assert!(n("/rover") > 8000, "{}", ch["/rover"]);
    assert!(
        n("/rover/transform") >= 2 * n("/rover"),
        "{}",
        ch["/rover/transform"]
    );
    assert!(n("/rover/scene") > 300, "{}", ch["/rover/scene"]);
    let (ok, text, err) = dualcam_in(&[
        "replay",
        rec.to_str().unwrap(),
        "--replace",
        "estimator",
        "--runs",
        runs_arg,
    ]);
    assert!(ok && text.contains("bit for bit"), "{text}{err}");
    // the blobs would need the robot's states interleaved, as the IMU's: refused, said why
    let (ok, text, err) = dualcam_in(&["replay", rec.to_str().unwrap(), "--runs", runs_arg]);
    assert!(!ok && err.contains("--replace estimator"), "{text}{err}");
}

#[test]
fn the_live_view_shows_the_robot_its_two_frames_and_its_platform() {
    let _heavy = heavy();
    let runs = tempfile::tempdir().unwrap();
    let r = crate::util::bench_view_report(runs.path(), Some("deploy/sim-marsupial.toml"), 4);
    let ch = &r["probe"]["channels"];
    for (topic, schema) in [
        ("/rover", "dualcam.RoverState"),
        ("/rover/transform", "foxglove.FrameTransform"),
        ("/rover/scene", "foxglove.SceneUpdate"),
    ] {
        let c = &ch[topic];
        assert_eq!(c["schema_name"], schema, "{topic}: {c}");
        assert_eq!(c["undecodable"], 0, "{topic}: {c}");
    }
    // the robot's state at the plant's 240 Hz, two frames (truth and odometry) of each, and
    // the platform's scene at 10 Hz
    let hz = |t: &str| ch[t]["hz"].as_f64().unwrap_or(0.0);
    assert!(hz("/rover") > 150.0, "{}", ch["/rover"]);
    assert!(
        hz("/rover/transform") > 1.8 * hz("/rover"),
        "{}",
        ch["/rover/transform"]
    );
    assert!(
        (5.0..15.0).contains(&hz("/rover/scene")),
        "{}",
        ch["/rover/scene"]
    );
}
