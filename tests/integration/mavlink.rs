//! MAVLink out, read by pymavlink (PyPI), not by our code: RC_CHANNELS_OVERRIDE over UDP to a
//! stand-in ArduPilot that answers (arming by MAV_CMD_COMPONENT_ARM_DISARM through the arm
//! sequence, its heartbeat, attitude, battery and RC read back into `dualcam tx status`, the
//! failsafe's cut disarming it), and SET_ATTITUDE_TARGET on a pseudo-terminal.

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use dualcam_ipc::{AttitudeSetpoint, TransmitterPhase};
use serialport::SerialPort;

use crate::transmitter::{Ports, PtyReader, command, ports, pty_pair};
use crate::util::{TestWorld, dualcam_stdout, heavy, python, repo};

fn peer_script() -> String {
    repo()
        .join("tests/integration/mavlink_peer.py")
        .to_string_lossy()
        .into_owned()
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text:?}"))
}

/// Stops the transmitter and returns its summary.
fn stop(
    mut tx: dualcam_runtime::child::ChildGuard,
    out: &mut impl Read,
    w: &TestWorld,
) -> serde_json::Value {
    let (status, killed) = tx.stop(Duration::from_secs(5)).unwrap();
    assert!(status.success() && !killed, "{status}\n{}", w.logs());
    let mut text = String::new();
    out.read_to_string(&mut text).unwrap();
    json(&text)
}

/// Starts an armed transmitter on `cfg` and waits for its status; its stdout is the summary.
fn start(
    w: &TestWorld,
    p: &Ports,
    cfg: &std::path::Path,
) -> (
    dualcam_runtime::child::ChildGuard,
    std::process::ChildStdout,
) {
    let mut tx = w.spawn(
        "transmitter",
        "dualcam-transmitter",
        &["--config", cfg.to_str().unwrap(), "--armed"],
    );
    let out = tx.inner().unwrap().stdout.take().unwrap();
    w.wait(Duration::from_secs(15), "the transmitter's status", || {
        p.status.latest().is_some()
    });
    (tx, out)
}

fn send_commands(p: &Ports, seqs: std::ops::Range<u64>, u: [f64; 4], att: AttitudeSetpoint) {
    for seq in seqs {
        let mut c = command(1, seq, u);
        c.attitude = att;
        p.commands.send_copy(c).unwrap();
        std::thread::sleep(Duration::from_millis(33));
    }
}

#[test]
fn rc_override_over_udp_arms_reads_back_and_the_cut_disarms_as_pymavlink_sees_it() {
    // it judges timing (frames per second, the arm and the cut within their windows); the
    // full suites that ran it beside the pan/tilt flight saw that flight's watchdog trip
    let _heavy = heavy();
    let w = TestWorld::new("mavrc");
    let p = ports(&w);
    let mut peer = dualcam_runtime::child::ChildGuard::spawn(
        "the pymavlink peer",
        Command::new(python())
            .args([peer_script().as_str(), "serve", "12"])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit()),
    )
    .unwrap();
    let mut peer_out = BufReader::new(peer.inner().unwrap().stdout.take().unwrap());
    let mut port = String::new();
    peer_out.read_line(&mut port).unwrap();
    let port: u16 = port.trim().parse().expect("the peer prints its port");

    let cfg = w.dir.path().join("mavlink.toml");
    std::fs::write(
        &cfg,
        format!(
            "[arbiter]\nwatchdog-ms = 100\nhold-s = 0.3\nmax-descend-s = 0.3\n\n[sim-link]\n\
             enabled = false\n\n[[serial]]\nport = \"udp:127.0.0.1:{port}\"\n\
             protocol = \"mavlink-rc\"\nrate-hz = 50\nmap = \"AETR1234\"\narming = \"fc-status\"\n"
        ),
    )
    .unwrap();
    let (tx, mut tx_out) = start(&w, &p, &cfg);

    // the arm sequence: the stand-in reports itself ready (standby), the switch goes on, the
    // arm command goes out, the heartbeat comes back armed; then the commands fly
    let ipc_args = w.ipc.to_args();
    let tx_status = || {
        let mut all: Vec<&str> = vec!["tx"];
        all.extend(ipc_args.iter().map(String::as_str));
        all.push("status");
        json(&dualcam_stdout(&all))
    };
    let hover = [9.81 * 1.05, 0.0, 0.0, 0.0];
    let start = Instant::now();
    let mut seq = 0;
    let fc = loop {
        send_commands(&p, seq..seq + 15, hover, AttitudeSetpoint::default());
        seq += 15;
        let st = tx_status();
        let fc = st["flight_controller"].clone();
        if fc["armed"] == true {
            break fc;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the stand-in never armed: {st}\n{}",
            w.logs()
        );
    };
    eprintln!("flight_controller: {fc}");
    assert_eq!(fc["source"], "mavlink", "{fc}");
    assert_eq!(fc["link_up"], true, "{fc}");
    assert_eq!(fc["autopilot"], "ARDUPILOTMEGA", "{fc}");
    assert_eq!(fc["custom_mode"], 4, "{fc}");
    assert_eq!(fc["battery_v"], 12.6, "{fc}");
    assert_eq!(fc["battery_remaining_pct"], 87, "{fc}");
    let yaw = fc["attitude_deg"][2].as_f64().unwrap();
    assert!((yaw - 1.25f64.to_degrees()).abs() < 0.01, "{fc}");

    // two seconds of flight: the read-back RC echoes our override, armed and throttle up
    send_commands(&p, seq..seq + 60, hover, AttitudeSetpoint::default());
    let fc = tx_status()["flight_controller"].clone();
    let rc: Vec<u64> = fc["rc"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(rc.len(), 8, "{fc}");
    assert!(rc[4] == 2000 && rc[2] > 1100, "armed, throttle up: {rc:?}");
    assert_eq!(fc["system_status"], "ACTIVE", "{fc}");

    // the commands stop: hold, descend, cut, and the cut disarms the autopilot
    let mut cut = None;
    w.wait(Duration::from_secs(5), "the cut", || {
        cut = p
            .status
            .latest()
            .filter(|s| s.phase == TransmitterPhase::FailsafeCut as u8);
        cut.is_some()
    });
    let start = Instant::now();
    loop {
        let fc = tx_status()["flight_controller"].clone();
        if fc["armed"] == false {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "still armed: {fc}"
        );
    }
    let summary = stop(tx, &mut tx_out, &w);
    let m = &summary["mavlink"][0];
    eprintln!("transmitter's MAVLink output: {m}");
    assert!(m["heartbeats_sent"].as_u64().unwrap() >= 3, "{m}");
    assert!(m["peer_heartbeats"].as_u64().unwrap() >= 20, "{m}");
    assert_eq!(m["arm_commands"], 2, "one arm, one disarm: {m}");
    assert_eq!(m["peer_armed"], false, "{m}");

    // what pymavlink decoded
    let mut text = String::new();
    peer_out.read_to_string(&mut text).unwrap();
    drop(peer);
    let got = json(&text);
    eprintln!("pymavlink decoded: {got}");
    assert_eq!(got["bad_data"], 0, "every byte decodes: {got}");
    assert_eq!(got["seq_gaps"], 0, "one sequence, nothing lost: {got}");
    assert_eq!(got["senders"], serde_json::json!([[255, 190]]), "{got}");
    assert_eq!(got["targets"], serde_json::json!([[1, 1]]), "{got}");
    assert_eq!(got["arm_commands"], serde_json::json!([1.0, 0.0]), "{got}");
    let n = |k: &str| got["counts"][k].as_u64().unwrap_or(0);
    assert!(n("HEARTBEAT") >= 3, "{got}");
    assert!(n("RC_CHANNELS_OVERRIDE") >= 150, "{got}");
    assert!(got["overrides_armed"].as_u64().unwrap() >= 60, "{got}");
    assert_eq!(got["heartbeat"]["type"], 18, "an onboard controller: {got}");
    let last = &got["last_override"];
    assert!(
        last[4].as_u64().unwrap() < 1100 && last[2].as_u64().unwrap() < 1100,
        "the last override is disarmed, throttle low: {last}"
    );
    assert_eq!(
        last[8], 0,
        "channels beyond the map are not overridden: {last}"
    );
}

#[test]
fn attitude_targets_on_a_serial_port_decode_with_pymavlink() {
    // it judges timing (frames per second, the arm and the cut within their windows); the
    // full suites that ran it beside the pan/tilt flight saw that flight's watchdog trip
    let _heavy = heavy();
    let w = TestWorld::new("mavatt");
    let p = ports(&w);
    let (master, slave) = pty_pair();
    let cfg = w.dir.path().join("mavatt.toml");
    std::fs::write(
        &cfg,
        format!(
            "[sim-link]\nenabled = false\n\n[[serial]]\nport = \"{}\"\nprotocol = \"mavlink-attitude\"\n\
             rate-hz = 50\nhover-thrust = 0.4\ntarget-system = 7\n",
            slave.name().unwrap()
        ),
    )
    .unwrap();
    let pty = PtyReader::new(master);
    let (tx, mut tx_out) = start(&w, &p, &cfg);
    let att = AttitudeSetpoint {
        valid: 1,
        thrust: 9.81,
        roll: 0.1,
        pitch: 0.2,
        yaw_rate: 0.3,
        body_rates: [0.0; 3],
    };
    send_commands(&p, 0..75, [9.81, 0.0, 0.0, 0.0], att);
    let summary = stop(tx, &mut tx_out, &w);
    std::thread::sleep(Duration::from_millis(100));
    let bytes = std::mem::take(&mut *pty.bytes.lock().unwrap());
    let file = w.dir.path().join("wire.bin");
    std::fs::write(&file, &bytes).unwrap();
    let out = Command::new(python())
        .args([peer_script().as_str(), "parse", file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = json(&String::from_utf8_lossy(&out.stdout));
    eprintln!("pymavlink decoded: {got}");
    assert_eq!(got["bad_data"], 0, "{got}");
    assert_eq!(got["seq_gaps"], 0, "{got}");
    assert_eq!(got["targets"], serde_json::json!([[7, 1]]), "{got}");
    let n = |k: &str| got["counts"][k].as_u64().unwrap_or(0);
    let sent = summary["mavlink"][0]["setpoints_sent"].as_u64().unwrap();
    assert_eq!(
        n("SET_ATTITUDE_TARGET"),
        sent,
        "every set-point reached the wire whole"
    );
    assert!(sent >= 100, "50 Hz for 2.5 s: {summary}");
    assert!(n("HEARTBEAT") >= 2, "{got}");
    // no autopilot answers on this wire: the arm command is tried three times, no more
    assert_eq!(
        got["arm_commands"],
        serde_json::json!([1.0, 1.0, 1.0]),
        "{got}"
    );
    let a = &got["last_attitude"];
    let q: Vec<f64> = a["q"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (w0, x, y, z) = (q[0], q[1], q[2], q[3]);
    let roll = (2.0 * (w0 * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w0 * y - z * x)).asin();
    assert!((roll - 0.1).abs() < 1e-4, "roll as it is: {a}");
    assert!(
        (pitch + 0.2).abs() < 1e-4,
        "our nose-down pitch is NED pitch negative: {a}"
    );
    assert!(
        (a["body_yaw_rate"].as_f64().unwrap() + 0.3).abs() < 1e-4,
        "{a}"
    );
    assert!(
        (a["thrust"].as_f64().unwrap() - 0.4).abs() < 0.01,
        "hover thrust at u1 = g: {a}"
    );
    drop(slave);
}
