//! The transmitter process: exact generation switch, disarmed output, NaN rejection, the
//! watchdog failsafe and its recovery, serial frames on a pseudo-terminal that decode to the
//! mapped commands, a serial fault followed by reconnection, and bad configurations.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dualcam_controller::InputLimits;
use dualcam_ipc::{Actuation, ControlCommand, Trace, TransmitterPhase, TransmitterStatus, names};
use dualcam_plant::QuadParams;
use dualcam_runtime::{EventPublisher, EventSubscriber, Qos, open_publisher, open_subscriber};
use dualcam_transmitter::channels::ChannelMap;
use dualcam_transmitter::{crsf, msp};
use iceoryx2::prelude::*;
use serialport::SerialPort;

use crate::util::{TestWorld, run_to_end};

pub(crate) struct Ports {
    _node: Node<ipc::Service>,
    pub(crate) commands: EventPublisher<ControlCommand>,
    actuation: EventSubscriber<Actuation>,
    pub(crate) status: EventSubscriber<TransmitterStatus>,
}

pub(crate) fn ports(w: &TestWorld) -> Ports {
    let node = NodeBuilder::new()
        .config(&w.ipc.config().unwrap())
        .create::<ipc::Service>()
        .unwrap();
    let d = &w.ipc.deployment;
    Ports {
        commands: open_publisher(&node, d, names::COMMAND, Qos::MULTI).unwrap(),
        actuation: open_subscriber(&node, d, names::ACTUATION, Qos::STREAM, None).unwrap(),
        status: open_subscriber(&node, d, names::TRANSMITTER_STATUS, Qos::LATEST, None).unwrap(),
        _node: node,
    }
}

pub(crate) fn command(generation: u32, seq: u64, u: [f64; 4]) -> ControlCommand {
    let now = dualcam_runtime::now_ns();
    ControlCommand {
        trace: Trace {
            seq,
            capture_ns: now - 3_000_000,
            publish_ns: now - 2_500_000,
            tracked_ns: now - 2_000_000,
            estimated_ns: now - 1_000_000,
            controlled_ns: now,
            transmitted_ns: 0,
        },
        generation,
        valid: 1,
        u,
        ..Default::default()
    }
}

/// Reads the pty master on a thread (so the port never fills up and blocks the writer) and
/// splits what arrived into MSP frames on demand.
pub(crate) struct PtyReader {
    pub(crate) bytes: Arc<Mutex<Vec<u8>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PtyReader {
    pub(crate) fn new(mut master: serialport::TTYPort) -> Self {
        master.set_timeout(Duration::from_millis(20)).unwrap();
        let bytes = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (b, s) = (bytes.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut buf = [0u8; 1024];
            while !s.load(Ordering::Relaxed) {
                match master.read(&mut buf) {
                    Ok(k) => b.lock().unwrap().extend_from_slice(&buf[..k]),
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        });
        Self {
            bytes,
            stop,
            thread: Some(thread),
        }
    }

    /// The complete MSP frames received since the last call, and the count of bytes that
    /// belong to no valid frame.
    fn take_frames(&self) -> (Vec<Vec<u16>>, usize) {
        let mut bytes = self.bytes.lock().unwrap();
        let mut frames = Vec::new();
        let mut at = 0;
        let mut garbage = 0;
        while at < bytes.len() {
            match msp::decode(&bytes[at..]) {
                Ok((cmd, payload, n)) if cmd == msp::MSP_SET_RAW_RC => {
                    frames.push(msp::raw_rc_channels(&payload));
                    at += n;
                }
                // an incomplete frame at the end waits for its remaining bytes
                Err(msp::DecodeError::Truncated) => break,
                _ => {
                    garbage += 1;
                    at += 1;
                }
            }
        }
        bytes.drain(..at);
        (frames, garbage)
    }
}

impl Drop for PtyReader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A pty pair whose descriptors are not inherited by the children this test spawns (a child
/// holding the master open would keep the "device" alive after the test closes it).
pub(crate) fn pty_pair() -> (serialport::TTYPort, serialport::TTYPort) {
    use std::os::fd::AsRawFd;
    let (master, slave) = serialport::TTYPort::pair().expect("a pty pair");
    for fd in [master.as_raw_fd(), slave.as_raw_fd()] {
        // SAFETY: fcntl on descriptors this function owns; F_SETFD only changes the flag.
        let rc = unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
        assert_eq!(rc, 0, "setting FD_CLOEXEC on a pty");
    }
    (master, slave)
}

fn write_config(dir: &Path, port: &str) -> std::path::PathBuf {
    let path = dir.join("tx.toml");
    std::fs::write(
        &path,
        format!(
            "[arbiter]\nwatchdog-ms = 100\nhold-s = 0.5\n\n[[serial]]\nport = \"{port}\"\n\
             protocol = \"msp-v2\"\nrate-hz = 30\nmap = \"AETR1234\"\n"
        ),
    )
    .unwrap();
    path
}

#[test]
fn forwards_only_the_active_generation_switches_exactly_and_fails_safe() {
    let w = TestWorld::new("tx");
    let p = ports(&w);
    let (master, slave) = pty_pair();
    let cfg = write_config(w.dir.path(), &slave.name().unwrap());
    let pty = PtyReader::new(master);
    let hlog = w.dir.path().join("latency.hlog");
    let mut tx = w.spawn(
        "transmitter",
        "dualcam-transmitter",
        &[
            "--config",
            cfg.to_str().unwrap(),
            "--latency-log",
            hlog.to_str().unwrap(),
            "--latency-interval-s",
            "0.5",
        ],
    );
    let mut tx_out = tx.inner().unwrap().stdout.take().unwrap();
    w.wait(Duration::from_secs(10), "the transmitter's status", || {
        p.status.latest().is_some()
    });

    let gen1 = [9.81, 0.5, 0.0, 0.0];
    let gen2 = [9.81, -0.5, 0.0, 0.0];
    let ipc_args = w.ipc.to_args();
    let dualcam = |args: &[&str]| {
        let mut all: Vec<&str> = vec!["tx"];
        all.extend(ipc_args.iter().map(String::as_str));
        all.extend(args);
        run_to_end("dualcam", &all)
    };

    // disarmed: commands are tracked but only zero forces and disarmed channels go out
    for seq in 0..5 {
        p.commands.send_copy(command(1, seq, gen1)).unwrap();
        std::thread::sleep(Duration::from_millis(33));
    }
    std::thread::sleep(Duration::from_millis(100));
    let (frames, garbage) = pty.take_frames();
    assert_eq!(
        garbage, 0,
        "every byte on the wire belongs to a valid MSP v2 frame"
    );
    assert!(
        !frames.is_empty(),
        "frames reach the serial port\n{}",
        w.logs()
    );
    assert!(
        frames.iter().all(|f| f[2] == 1000 && f[4] == 1000),
        "disarmed: throttle and arm switch low: {frames:?}"
    );
    let mut disarmed = Vec::new();
    p.actuation.drain(|a| disarmed.push(*a));
    assert!(
        !disarmed.is_empty()
            && disarmed
                .iter()
                .all(|a| a.armed == 0 && a.forces == [0.0; 4]),
        "{disarmed:?}"
    );

    let (code, err) = dualcam(&["arm"]);
    assert_eq!(code, Some(0), "dualcam tx arm: {err}");
    // a switch in the past is refused, and the CLI says so
    let (code, err) = dualcam(&["switch", "--generation", "2", "--from-seq", "3"]);
    assert_ne!(code, Some(0));
    assert!(err.contains("refused"), "{err}");
    let (code, err) = dualcam(&["switch", "--generation", "2", "--from-seq", "40"]);
    assert_eq!(code, Some(0), "dualcam tx switch: {err}");

    // both generations answer every pose from seq 5 to 79; one command carries a NaN
    let mut nan_seq = None;
    let mut got: BTreeMap<u64, Vec<Actuation>> = BTreeMap::new();
    let collect = |got: &mut BTreeMap<u64, Vec<Actuation>>| {
        p.actuation.drain(|a| {
            if a.phase == TransmitterPhase::Forwarding as u8 {
                got.entry(a.trace.seq).or_default().push(*a);
            }
        });
    };
    for seq in 5..80u64 {
        let mut c1 = command(1, seq, gen1);
        if seq == 20 {
            c1.u[1] = f64::NAN;
            nan_seq = Some(seq);
        }
        p.commands.send_copy(c1).unwrap();
        p.commands.send_copy(command(2, seq, gen2)).unwrap();
        p.commands.send_copy(command(3, seq, [0.0; 4])).unwrap();
        std::thread::sleep(Duration::from_millis(33));
        collect(&mut got);
    }
    std::thread::sleep(Duration::from_millis(50));
    collect(&mut got);
    let (frames, garbage) = pty.take_frames();
    for seq in 5..80u64 {
        let Some(list) = got.get(&seq) else {
            if Some(seq) == nan_seq {
                continue;
            }
            panic!("no actuation for seq {seq}: {:?}\n{}", got.keys(), w.logs());
        };
        assert_eq!(list.len(), 1, "seq {seq} emitted once: {list:?}");
        let a = list[0];
        let want = if seq < 40 { (1, gen1) } else { (2, gen2) };
        assert_eq!(a.generation, want.0, "seq {seq}");
        assert!(
            (a.u[1] - want.1[1]).abs() < 1e-9,
            "seq {seq}: u {:?} is generation {}'s",
            a.u,
            want.0
        );
        assert_eq!(a.armed, 1);
        assert!(a.forces.iter().all(|f| *f > 0.0), "{:?}", a.forces);
        assert!(a.trace.transmitted_ns >= a.trace.controlled_ns);
    }
    assert!(!got.contains_key(&20), "the NaN command was not emitted");
    // the serial frames carry the mapped commands of generation 2 at the end
    assert_eq!(garbage, 0);
    let lim = InputLimits::eq32(&QuadParams::PAPER);
    let want = ChannelMap::parse("AETR1234")
        .unwrap()
        .channels(&gen2, &lim, true);
    assert_eq!(frames.last().unwrap(), &want, "the last serial frame");

    // commands stop: the watchdog engages within its time and the failsafe holds thrust
    let stop = Instant::now();
    let mut fs = None;
    w.wait(Duration::from_secs(2), "the failsafe", || {
        p.actuation.drain(|a| {
            if fs.is_none() && a.phase == TransmitterPhase::FailsafeHold as u8 {
                fs = Some((*a, stop.elapsed()));
            }
        });
        fs.is_some()
    });
    let (a, after) = fs.unwrap();
    assert!(
        (a.u[0] - 9.81).abs() < 0.5,
        "failsafe holds hover thrust: {a:?}"
    );
    assert!(
        after < Duration::from_millis(1000),
        "engaged after {after:?}"
    );
    // and it descends after hold_s
    w.wait(Duration::from_secs(3), "the failsafe descent", || {
        let mut seen = false;
        p.actuation
            .drain(|a| seen |= a.phase == TransmitterPhase::FailsafeDescend as u8);
        seen
    });
    // commands return, as a controller's do (a stream at 30 Hz): forwarding again. The check
    // runs while they flow: once they stop, forwarding lasts one watchdog period (100 ms),
    // which a poll on a loaded machine can miss
    let (mut seq, mut sent_at, mut widest) = (100u64, None::<Instant>, Duration::ZERO);
    w.wait(
        Duration::from_secs(3),
        "forwarding after the failsafe",
        || {
            p.commands.send_copy(command(2, seq, gen2)).unwrap();
            if let Some(t) = sent_at {
                widest = widest.max(t.elapsed());
            }
            sent_at = Some(Instant::now());
            seq += 1;
            std::thread::sleep(Duration::from_millis(23));
            p.status.latest().is_some_and(|s| {
                s.phase == TransmitterPhase::Forwarding as u8 && (100..seq).contains(&s.last_seq)
            })
        },
    );

    let (status, killed) = tx.stop(Duration::from_secs(5)).unwrap();
    assert!(status.success() && !killed, "{status}\n{}", w.logs());
    let mut out = String::new();
    tx_out.read_to_string(&mut out).unwrap();
    let summary: serde_json::Value = serde_json::from_str(out.trim()).expect(&out);
    eprintln!("transmitter summary: {summary}");
    assert_eq!(summary["dropped_invalid"], 1, "{summary}");
    // once, unless this thread itself fell silent for a watchdog period as the commands
    // returned (a loaded machine), which is a failsafe too
    let entries = summary["failsafe_entries"].as_u64().unwrap();
    if widest < Duration::from_millis(90) {
        assert_eq!(entries, 1, "{summary}");
    } else {
        assert!(entries >= 1, "{summary}");
    }
    assert_eq!(summary["active_generation"], 2, "{summary}");
    // gen 1 after the switch, gen 2 before it, and every gen 3 command: shadow
    assert_eq!(summary["shadow"], 40 + 35 + 75, "{summary}");
    let returned = seq - 100;
    assert_eq!(summary["forwarded"], 5 + 74 + returned, "{summary}");
    assert!(summary["latency_us"]["end-to-end"]["p50"].as_f64().unwrap() >= 3000.0);
    let hists = dualcam_runtime::latency::read_log(&hlog).unwrap();
    assert_eq!(
        hists["end-to-end"].len() as u64,
        79 + returned,
        "every forwarded command is in the log"
    );
    drop(slave);
}

/// CRSF frames on the wire (their sync byte, length and type; a CRC mismatch is garbage).
fn crsf_frames(bytes: &[u8]) -> (Vec<[u16; 16]>, usize) {
    let (mut frames, mut garbage, mut at) = (Vec::new(), 0, 0);
    while at + crsf::FRAME_LEN <= bytes.len() {
        match crsf::decode(&bytes[at..at + crsf::FRAME_LEN]) {
            Ok(ch) if bytes[at] == crsf::ADDRESS_FC => {
                frames.push(ch.map(crsf::us_from_ticks));
                at += crsf::FRAME_LEN;
            }
            _ => {
                garbage += 1;
                at += 1;
            }
        }
    }
    (frames, garbage)
}

/// CRSF at its configured 150 Hz, whatever the 30 Hz commands and the wake-ups do (one frame
/// per period slot: the old keep-alive, due a full period after the last write and checked
/// at a tick of one period, sent 102–109 frames/s); and the failsafe's cut disarms: the
/// arming channel goes low with the throttle, and stays low.
#[test]
fn crsf_keeps_its_rate_and_the_failsafe_cut_disarms() {
    let w = TestWorld::new("txcrsf");
    let p = ports(&w);
    let (master, slave) = pty_pair();
    let cfg = w.dir.path().join("crsf.toml");
    std::fs::write(
        &cfg,
        format!(
            "[arbiter]\nwatchdog-ms = 100\nhold-s = 0.2\nmax-descend-s = 0.3\n\n[[serial]]\n\
             port = \"{}\"\nprotocol = \"crsf\"\nrate-hz = 150\nmap = \"AETR1234\"\n",
            slave.name().unwrap()
        ),
    )
    .unwrap();
    let pty = PtyReader::new(master);
    let mut tx = w.spawn(
        "transmitter",
        "dualcam-transmitter",
        &["--config", cfg.to_str().unwrap(), "--armed"],
    );
    let mut tx_out = tx.inner().unwrap().stdout.take().unwrap();
    w.wait(Duration::from_secs(10), "the transmitter's status", || {
        p.status.latest().is_some()
    });
    // two seconds of flight at 30 Hz, then the commands stop: hold, descend, cut
    for seq in 0..60 {
        p.commands
            .send_copy(command(1, seq, [9.81, 0.0, 0.0, 0.0]))
            .unwrap();
        std::thread::sleep(Duration::from_millis(33));
    }
    let mut cut = None;
    w.wait(Duration::from_secs(5), "the cut", || {
        cut = p
            .status
            .latest()
            .filter(|s| s.phase == TransmitterPhase::FailsafeCut as u8);
        cut.is_some()
    });
    let st = cut.unwrap();
    assert_eq!(st.armed, 0, "the cut disarms: {st:?}");
    std::thread::sleep(Duration::from_millis(500));
    let (status, killed) = tx.stop(Duration::from_secs(5)).unwrap();
    assert!(status.success() && !killed, "{status}\n{}", w.logs());
    std::thread::sleep(Duration::from_millis(100));
    let mut out = String::new();
    tx_out.read_to_string(&mut out).unwrap();
    let summary: serde_json::Value = serde_json::from_str(out.trim()).expect(&out);
    let bytes = std::mem::take(&mut *pty.bytes.lock().unwrap());
    let (frames, garbage) = crsf_frames(&bytes);
    assert_eq!(garbage, 0, "every byte belongs to a CRSF frame");

    let r = &summary["serial_rates"][0];
    let n = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k}: {summary}"));
    eprintln!("CRSF output over the run: {r}");
    let slots = n("seconds") * 150.0;
    // one frame per slot: each slot sent its frame or is counted missed (a stalled host)
    assert!(
        ((n("frames") + n("missed")) - slots).abs() <= 0.01 * slots + 2.0,
        "frames and missed slots add up to the slots: {r}"
    );
    // a stalled host misses slots (counted above); the rate is never exceeded, and most
    // slots go out even beside the other tests
    assert!(n("missed") <= 0.10 * slots, "{r}");
    assert!(
        n("achieved_hz") >= 150.0 * 0.9 && n("achieved_hz") <= 150.0 * 1.01,
        "CRSF at its configured rate: {r}"
    );
    assert_eq!(
        frames.len() as f64,
        n("frames"),
        "every frame reached the wire whole"
    );

    // channel 5 (AUX1, the arming switch) high while flying, low with the throttle once cut
    let armed_at = frames
        .iter()
        .position(|f| f[4] > 1900)
        .expect("armed frames");
    let cut_at = frames
        .iter()
        .rposition(|f| f[4] > 1900)
        .expect("armed frames")
        + 1;
    assert!(
        armed_at < cut_at && cut_at < frames.len(),
        "{} frames",
        frames.len()
    );
    for f in &frames[cut_at..] {
        assert!(f[4] < 1100 && f[2] < 1100, "after the cut: {f:?}");
    }
    assert!(
        frames.len() - cut_at >= 40,
        "the disarmed values keep coming: {}",
        frames.len() - cut_at
    );
    drop(slave);
}

#[test]
fn a_serial_fault_is_survived_and_the_link_reconnects() {
    let w = TestWorld::new("txfault");
    let p = ports(&w);
    let link = w.dir.path().join("ttyLINK");
    let (master, slave) = pty_pair();
    std::os::unix::fs::symlink(slave.name().unwrap(), &link).unwrap();
    let pty = PtyReader::new(master);
    let cfg = write_config(w.dir.path(), link.to_str().unwrap());
    let mut tx = w.spawn(
        "transmitter",
        "dualcam-transmitter",
        &["--config", cfg.to_str().unwrap(), "--armed"],
    );
    w.wait(Duration::from_secs(10), "the transmitter's status", || {
        p.status.latest().is_some()
    });
    let mut seq = 0;
    let mut send = |n: u64| {
        for _ in 0..n {
            p.commands
                .send_copy(command(1, seq, [9.81, 0.0, 0.0, 0.0]))
                .unwrap();
            seq += 1;
            std::thread::sleep(Duration::from_millis(33));
        }
    };
    send(10);
    // the device goes away: writes fail with EIO
    drop(pty);
    drop(slave);
    send(10);
    w.wait(Duration::from_secs(5), "the fault in the status", || {
        p.status
            .latest()
            .is_some_and(|s| s.serial_faults >= 1 && s.serial_down == 1)
    });
    // a new device appears under the same name
    let (master2, slave2) = pty_pair();
    let pty2 = PtyReader::new(master2);
    std::fs::remove_file(&link).unwrap();
    std::os::unix::fs::symlink(slave2.name().unwrap(), &link).unwrap();
    let mut frames = Vec::new();
    let start = Instant::now();
    while frames.len() < 5 && start.elapsed() < Duration::from_secs(10) {
        send(3);
        frames.extend(pty2.take_frames().0);
    }
    assert!(
        frames.len() >= 5,
        "frames after the reconnect\n{}",
        w.logs()
    );
    assert!(
        frames.iter().all(|f| f[4] == 2000),
        "still armed: {frames:?}"
    );
    w.wait(Duration::from_secs(2), "the link up in the status", || {
        p.status.latest().is_some_and(|s| s.serial_down == 0)
    });
    let (status, killed) = tx.stop(Duration::from_secs(5)).unwrap();
    assert!(status.success() && !killed, "{status}\n{}", w.logs());
    let log = w.logs();
    assert!(
        log.contains("serial link fault") && log.contains("up again"),
        "{log}"
    );
    drop(slave2);
}

#[test]
fn bad_configurations_are_refused_with_the_file_and_key() {
    let w = TestWorld::new("txbad");
    let cases = [
        (
            "[[serial]]\nport = \"/dev/x\"\nprotocol = \"rs485\"\n",
            "unknown protocol",
        ),
        (
            "[[serial]]\nport = \"/dev/x\"\nprotocol = \"msp-v1\"\nmap = \"AETRR\"\n",
            "appears twice",
        ),
        (
            "[[serial]]\nport = \"/dev/x\"\nprotocol = \"msp-v1\"\nbaud = 12345\n",
            "baud = 12345",
        ),
        (
            "[[serial]]\nport = \"/dev/no-such-tty\"\nprotocol = \"crsf\"\n",
            "/dev/no-such-tty",
        ),
        ("[arbiter]\nwatchdog = 3\n", "unknown field"),
    ];
    let ipc = w.ipc.to_args();
    for (i, (text, want)) in cases.iter().enumerate() {
        let path = w.dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let mut args: Vec<&str> = ipc.iter().map(String::as_str).collect();
        args.extend(["--config", path.to_str().unwrap()]);
        let (code, err) = run_to_end("dualcam-transmitter", &args);
        // a config is checked as the argument is parsed (a usage error, 2); a port that
        // does not open fails the start (1)
        let expected = if want.starts_with("/dev/") { 1 } else { 2 };
        assert_eq!(code, Some(expected), "{text}: {err}");
        assert!(err.contains(want), "{text}: {err}");
        if i != 3 {
            assert!(
                err.contains(&format!("bad{i}.toml")),
                "names the file: {err}"
            );
        }
    }
    assert!(
        w.shm().is_empty(),
        "a refused start leaves nothing behind: {:?}",
        w.shm()
    );
}
