//! The live set made real (`deploy/sim-real.toml`): the cameras' and the plant's realism of
//! `deploy/rigs/sim-real.toml` at work in the running services, and the paper's Fig. 16
//! hold flown and measured.

use crate::util::{dualcam_in, heavy, recorded_run, repo, run_summary, service_summary};

#[test]
fn the_real_sim_set_flies_the_fig16_hold_with_the_errors_of_real_cameras() {
    let _heavy = heavy();
    let runs = tempfile::tempdir().unwrap();
    let (run, out) = recorded_run(runs.path(), "deploy/sim-real.toml", 62);
    let summary = run_summary(&run);
    // the vehicle came down by the mission's landing, and the summary says so
    assert!(
        summary["vehicle_down"]
            .as_str()
            .is_some_and(|c| c.starts_with("landed")),
        "{summary}"
    );
    // the mission (take off, hold 40 s, land) flown to its end
    let controller = service_summary(&run, "controller");
    assert_eq!(controller["mission_done"], true, "{controller}\n{out}");
    // the estimate is off by the calibration errors and the light: about a centimetre, not
    // the 0.02 cm of the perfect cameras, and not lost
    let err_cm = summary["tracking_error_cm_mean"].as_f64().unwrap();
    assert!(
        err_cm > 0.3 && err_cm < 5.0,
        "pose error {err_cm} cm\n{summary}"
    );
    assert!(
        summary["poses_compared"].as_u64().unwrap() > 800,
        "{summary}"
    );
    for camera in ["camera-ground", "camera-onboard"] {
        let s = service_summary(&run, camera);
        let real = &s["realism"];
        let (published, lost, delivered) = (
            s["published"].as_u64().unwrap(),
            real["lost"].as_u64().unwrap(),
            real["delivered"].as_u64().unwrap(),
        );
        // every frame rendered was lost (1 %) or delivered, but for the few on their way at
        // the end
        assert!(lost > 0 && lost < published / 20, "{s}");
        assert!(published - lost - delivered <= 3, "{s}");
        // delivered after the rig's 35 ± 5 ms (and the render's own time)
        let mean = real["delivery_ms"]["mean"].as_f64().unwrap();
        assert!(mean > 34.0 && mean < 50.0, "delivery {mean} ms: {s}");
        // the exposure loop and the white balance at work
        assert!(real["exposure_gain"].as_f64().unwrap() > 0.0, "{s}");
    }
    // the hold as the paper measured it: where the vehicle truly was while hovering
    let (ok, text, err) = dualcam_in(&[
        "inspect",
        "--json",
        run.join("recording.mcap").to_str().unwrap(),
    ]);
    assert!(ok, "{text}{err}");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let hold = &v["hold"];
    assert!(hold["samples"].as_u64().unwrap() > 600, "{hold}");
    assert!(hold["seconds"].as_f64().unwrap() > 35.0, "{hold}");
    let z = hold["z_cm"]["mean"].as_f64().unwrap();
    // the set-point is 1.2 m; the tether's weight would hold it below (108 cm flown on
    // vision alone), but the fusing estimator measures the pull and the controller carries it
    assert!(z > 117.0 && z < 123.0, "{hold}");
    let est = service_summary(&run, "estimator");
    let fusion = &est["fusion"];
    assert!(fusion["filter"]["applied"].as_u64().unwrap() > 700, "{est}");
    assert_eq!(fusion["vision_only"], 0, "{est}");
    // the rig's lost frames (1 %) set off the watchdog about once in 8 s on vision alone
    // (7 or so in this flight); fused, the poses ride them out. One is the stop's: the
    // controller stops before the transmitter, whose watchdog then engages; a loaded
    // machine's 100 ms stall of the whole loop may add one or two more
    let tx = service_summary(&run, "transmitter");
    assert!(tx["failsafe_entries"].as_u64().unwrap() <= 3, "{tx}");
    for axis in ["x_cm", "y_cm"] {
        let (m, sd) = (
            hold[axis]["mean"].as_f64().unwrap(),
            hold[axis]["std"].as_f64().unwrap(),
        );
        // off by tens of centimetres at most, and never still: the gusts, the noise and the
        // delay keep it moving
        assert!(m.abs() < 40.0 && sd > 0.3 && sd < 20.0, "{axis}: {hold}");
    }
    assert!(repo().join("deploy/rigs/sim-real.toml").is_file());
}
