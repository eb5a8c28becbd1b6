//! `dualcam bench bridge`: the bridge's cross-host hop against raw Zenoh, and the two-host
//! set's end to end against the same set on one host (issue 20). Needs root: both run
//! between the two network namespaces of `deploy/two-host/netns.sh`.
//!
//! **The hop.** A blob list published into the vehicle's iceoryx2 world is carried by the
//! two bridges (vehicle → Zenoh over the veth pair → ground) and taken from the ground's
//! world; the hop is from the publish to the take, both by this process, so one clock reads
//! both ends (the bridges convert the trace's stamps, the send stamp rides in `sim_time_ns`,
//! which they leave alone). The baseline is a raw Zenoh publisher in the vehicle's
//! namespace and a subscriber in the ground's, with the same bytes (the bridge's header and
//! postcard payload), the same session settings ([`dualcam_bridge::zenoh_config`]) and the
//! same publisher options; its subscriber stamps the arrival in Zenoh's callback. The two
//! paths alternate, per rate, in every round.
//!
//! **The set.** `deploy/two-host/run.sh` flies the hover with the split set; then the same
//! manifest, its bridges and hosts taken out, flies on one host. End to end is the
//! ground's (capture to transmitted): the two-host figure includes the trigger's trip to the
//! vehicle and the on-board blob list's trip back.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use dualcam_bridge::wire::{self, Header, Kind};
use dualcam_ipc::BlobList;
use dualcam_runtime::child::ChildGuard;
use dualcam_runtime::latency::Percentiles;
use dualcam_runtime::{IpcArgs, Qos, cleanup, now_ns};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use zenoh::Wait;

/// Arguments of `dualcam bench bridge`.
#[derive(Debug, clap::Args)]
pub struct BenchBridgeArgs {
    /// Messages per second, comma-separated: each rate is a section of the report.
    #[arg(long, value_delimiter = ',', default_value = "30,500", value_parser = rate)]
    pub rates: Vec<f64>,
    /// Seconds per path per rate per round.
    #[arg(long, default_value_t = 10.0, value_parser = seconds)]
    pub seconds: f64,
    /// Rounds: each runs both paths at every rate, the order alternating.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=50))]
    pub rounds: u32,
    /// Seconds of the hover for the two-host set and for the one-host set (0: skip them).
    #[arg(long, default_value_t = 30.0)]
    pub set_seconds: f64,
    /// The split manifest the set comparison flies.
    #[arg(long, default_value = "deploy/two-host/sim.toml")]
    pub manifest: PathBuf,
    /// Write `report.md` and `report.json` here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The namespaces' prefix (netns.sh --prefix).
    #[arg(long, default_value = "dcbench")]
    pub prefix: String,
    /// Internal: a raw Zenoh end run inside a namespace (`raw-pub` or `raw-sub`).
    #[arg(long, hide = true)]
    pub role: Option<String>,
    /// Internal: the raw end's endpoint.
    #[arg(long, hide = true)]
    pub endpoint: Option<String>,
    /// Internal: the raw end's message count.
    #[arg(long, hide = true, default_value_t = 0)]
    pub count: u64,
    /// Internal: the raw end's rate.
    #[arg(long, hide = true, default_value_t = 30.0)]
    pub rate: f64,
    /// Internal: where the raw subscriber writes its samples.
    #[arg(long, hide = true)]
    pub samples: Option<PathBuf>,
}

fn rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (1.0..=20_000.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}`: a rate of 1 to 20000 messages per second")),
    }
}

fn seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.5..=3600.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}`: 0.5 to 3600 seconds")),
    }
}

/// Messages sent before the measured ones (connection, first allocation).
const WARMUP: u64 = 20;
/// The raw path's key.
const RAW_KEY: &str = "dualcam/bench/hop";
/// The Zenoh port of either path, on the vehicle's address.
const PORT: u16 = 7451;

/// The payload both paths carry: a blob list of four blobs, its send stamp in `sim_time_ns`.
fn payload(seq: u64, sent_ns: u64) -> BlobList {
    let mut b = BlobList {
        camera: 1,
        count: 4,
        sim_time_ns: sent_ns,
        ..Default::default()
    };
    b.trace = dualcam_ipc::Trace::new(seq, sent_ns);
    for (i, blob) in b.blobs.iter_mut().take(4).enumerate() {
        blob.u = 100.0 + i as f32;
        blob.v = 200.0 - i as f32;
        blob.area = 300 + i as u32;
    }
    b
}

/// One path's samples at one rate in one round.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Samples {
    /// Hop, ns, of every measured message that arrived.
    hop_ns: Vec<u64>,
    /// Measured messages sent.
    sent: u64,
    /// The Zenoh leg's p50 and p99, µs: for the bridge, from the vehicle bridge's put to the
    /// sample published into the ground's world (the ground bridge's `through_us`, warm-up
    /// included); for raw Zenoh, its hop.
    #[serde(default)]
    leg_us: (f64, f64),
    /// For the bridge: from its put to the ground bridge's Zenoh callback (the raw path's
    /// two points), p50 and p99, µs.
    #[serde(default)]
    arrival_us: (f64, f64),
}

fn netns(prefix: &str, args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("deploy/two-host/netns.sh")
        .args(args)
        .args(["--prefix", prefix])
        .output()
        .context("running deploy/two-host/netns.sh (run from the repository)")?;
    if !out.status.success() {
        bail!(
            "deploy/two-host/netns.sh {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

fn in_ns(prefix: &str, side: &str, program: &Path) -> Command {
    let mut c = Command::new("deploy/two-host/netns.sh");
    c.args(["exec", side, "--prefix", prefix, "--"])
        .arg(program);
    c
}

/// Sleeps until `deadline`. No spinning: on either path the sender's put comes from a
/// thread just woken (the bridge's is woken by its iceoryx2 event), and a spinning sender
/// would hold a core the others need.
fn sleep_until(deadline: Instant) {
    let now = Instant::now();
    if deadline > now {
        std::thread::sleep(deadline - now);
    }
}

/// How the bridges' link is secured on a path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Link {
    /// Mutual TLS over QUIC with keys of a CA made for the run (the default of every bridge).
    Quic,
    /// Plain TCP (`--insecure`), the same transport as the raw Zenoh baseline.
    Tcp,
}

/// The bridge path: two bridges in the namespaces, this process at both ends.
fn run_bridged(
    a: &BenchBridgeArgs,
    rate: f64,
    n: u64,
    tag: &str,
    link: Link,
) -> anyhow::Result<Samples> {
    let root = PathBuf::from(format!(
        "/tmp/dualcam-bbridge-{}-{tag}/",
        std::process::id()
    ));
    let vehicle = IpcArgs::isolated(&format!("bbv{tag}"), root.join("v/"));
    let ground = IpcArgs::isolated(&format!("bbg{tag}"), root.join("g/"));
    let result = bridged_in(a, rate, n, &vehicle, &ground, &root, link);
    cleanup::remove_deployment_files(&vehicle);
    cleanup::remove_deployment_files(&ground);
    let _ = std::fs::remove_dir_all(&root);
    result
}

fn bridged_in(
    a: &BenchBridgeArgs,
    rate: f64,
    n: u64,
    vehicle: &IpcArgs,
    ground: &IpcArgs,
    root: &Path,
    link: Link,
) -> anyhow::Result<Samples> {
    std::fs::create_dir_all(root)?;
    let bin = crate::util::sibling_binary("dualcam-bridge")?;
    let (endpoint, security) = match link {
        Link::Tcp => (
            format!("tcp/10.213.0.2:{PORT}"),
            [
                vec!["--insecure".to_string()],
                vec!["--insecure".to_string()],
            ],
        ),
        Link::Quic => {
            let ca = root.join("keys");
            dualcam_keys::init(&ca, "bench", 1)?;
            let key = |h: &str| -> anyhow::Result<Vec<String>> {
                let f = dualcam_keys::host(&ca, h, 1, &[])?;
                Ok(vec!["--keys".into(), f.dir.display().to_string()])
            };
            (
                format!("quic/10.213.0.2:{PORT}"),
                [key("vehicle")?, key("ground")?],
            )
        }
    };
    let spawn = |side: &str, ipc: &IpcArgs, args: &[&str]| {
        let log = std::fs::File::create(root.join(format!("bridge-{side}.log")))?;
        let out = std::fs::File::create(root.join(format!("bridge-{side}.out")))?;
        // both namespaces read this machine's clock: the hop is measured, not estimated
        ChildGuard::spawn(
            &format!("bridge@{side}"),
            in_ns(&a.prefix, side, &bin)
                .args(ipc.to_args())
                .args(["--link", "bench", "--max-age-ms", "60000", "--same-clock"])
                .args(&security[usize::from(side == "ground")])
                .args(args)
                .stdin(Stdio::null())
                .stdout(out)
                .stderr(log),
        )
        .map_err(|e| anyhow!("starting the {side} bridge: {e}"))
    };
    let mut vb = spawn(
        "vehicle",
        vehicle,
        &[
            "--host",
            "vehicle",
            "--peer",
            "ground",
            "--listen",
            &endpoint,
            "--send",
            "blobs:blobs/onboard",
        ],
    )?;
    let mut gb = spawn(
        "ground",
        ground,
        &[
            "--host",
            "ground",
            "--peer",
            "vehicle",
            "--connect",
            &endpoint,
            "--receive",
            "blobs:blobs/onboard",
        ],
    )?;
    let vnode = NodeBuilder::new()
        .config(&vehicle.config()?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("vehicle node: {e:?}"))?;
    let publisher = dualcam_runtime::open_publisher::<BlobList>(
        &vnode,
        &vehicle.deployment,
        "blobs/onboard",
        Qos::STREAM,
    )?;
    // the taker: its own thread, woken by the ground world's event
    let done = Arc::new(AtomicBool::new(false));
    let got: Arc<Mutex<Vec<(u64, u64)>>> = Arc::default();
    let taker = {
        let (ground, done, got) = (ground.clone(), done.clone(), got.clone());
        std::thread::spawn(move || -> anyhow::Result<()> {
            let node = NodeBuilder::new()
                .config(&ground.config()?)
                .create::<ipc::Service>()
                .map_err(|e| anyhow!("ground node: {e:?}"))?;
            let sub = dualcam_runtime::open_subscriber::<BlobList>(
                &node,
                &ground.deployment,
                "blobs/onboard",
                Qos::STREAM,
                None,
            )?;
            let listener = dualcam_runtime::Input::listener(&sub);
            while !done.load(Ordering::SeqCst) {
                let _ = listener.timed_wait(|_| {}, Duration::from_millis(50));
                let mut g = got.lock().map_err(|_| anyhow!("lock"))?;
                sub.drain(|b| g.push((b.trace.seq, now_ns().saturating_sub(b.sim_time_ns))));
            }
            Ok(())
        })
    };
    // warm up until the path carries: the bridges connect, the clock estimate exists
    let start = Instant::now();
    let mut seq = 0u64;
    loop {
        publisher.send_copy(payload(seq, now_ns()))?;
        seq += 1;
        std::thread::sleep(Duration::from_millis(20));
        if got.lock().map_or(0, |g| g.len()) as u64 >= 5 {
            break;
        }
        if start.elapsed() > Duration::from_secs(20) {
            done.store(true, Ordering::SeqCst);
            bail!(
                "the bridges carried nothing within 20 s (logs in {})",
                root.display()
            );
        }
    }
    let first = seq + WARMUP;
    for _ in 0..WARMUP {
        publisher.send_copy(payload(seq, now_ns()))?;
        seq += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    let period = Duration::from_secs_f64(1.0 / rate);
    let t0 = Instant::now();
    for i in 0..n {
        sleep_until(t0 + period * i as u32);
        publisher.send_copy(payload(first + i, now_ns()))?;
    }
    std::thread::sleep(Duration::from_millis(300));
    done.store(true, Ordering::SeqCst);
    taker.join().map_err(|_| anyhow!("the taker panicked"))??;
    vb.stop(Duration::from_secs(5));
    gb.stop(Duration::from_secs(5));
    let summary = dualcam_client::run::last_json_line(&root.join("bridge-ground.out"));
    let through = &summary["received"][0]["through_us"];
    let arrival = &summary["received"][0]["latency_us"];
    let (p50, p99) = (through["p50"].as_f64(), through["p99"].as_f64());
    let (Some(p50), Some(p99)) = (p50, p99) else {
        bail!(
            "the ground bridge's summary has no through_us: {summary} (logs in {})",
            root.display()
        );
    };
    let g = got.lock().map_err(|_| anyhow!("lock"))?;
    Ok(Samples {
        hop_ns: g
            .iter()
            .filter(|(s, _)| *s >= first && *s < first + n)
            .map(|(_, h)| *h)
            .collect(),
        sent: n,
        leg_us: (p50, p99),
        arrival_us: (
            arrival["p50"].as_f64().unwrap_or(f64::NAN),
            arrival["p99"].as_f64().unwrap_or(f64::NAN),
        ),
    })
}

/// The raw path: a Zenoh publisher in the vehicle's namespace, a subscriber in the ground's.
fn run_raw(a: &BenchBridgeArgs, rate: f64, n: u64) -> anyhow::Result<Samples> {
    let exe = std::env::current_exe()?;
    let file = std::env::temp_dir().join(format!("dualcam-bbraw-{}.json", std::process::id()));
    let _ = std::fs::remove_file(&file);
    let endpoint = format!("tcp/10.213.0.2:{PORT}");
    let role = |side: &str, role: &str| -> anyhow::Result<Command> {
        let log =
            std::env::temp_dir().join(format!("dualcam-bbraw-{}-{role}.log", std::process::id()));
        let mut c = in_ns(&a.prefix, side, &exe);
        c.args(["bench", "bridge", "--role", role, "--endpoint", &endpoint])
            .args(["--count", &n.to_string(), "--rate", &rate.to_string()])
            .stdin(Stdio::null())
            .stderr(std::fs::File::create(&log)?);
        Ok(c)
    };
    // the publisher listens (as the vehicle's bridge does), the subscriber connects
    let mut p = ChildGuard::spawn("raw-pub", role("vehicle", "raw-pub")?.stdout(Stdio::null()))
        .map_err(|e| anyhow!("starting the raw publisher: {e}"))?;
    let mut s = ChildGuard::spawn(
        "raw-sub",
        role("ground", "raw-sub")?
            .arg("--samples")
            .arg(&file)
            .stdout(Stdio::null()),
    )
    .map_err(|e| anyhow!("starting the raw subscriber: {e}"))?;
    let limit = Duration::from_secs_f64(n as f64 / rate + 40.0);
    let code = s.wait_timeout(limit);
    p.stop(Duration::from_secs(3));
    if !code.is_some_and(|c| c.success()) {
        bail!(
            "the raw subscriber ended with {code:?} (its log: {})",
            std::env::temp_dir()
                .join(format!("dualcam-bbraw-{}-raw-sub.log", std::process::id()))
                .display()
        );
    }
    for r in ["raw-pub", "raw-sub"] {
        let _ = std::fs::remove_file(
            std::env::temp_dir().join(format!("dualcam-bbraw-{}-{r}.log", std::process::id())),
        );
    }
    let text =
        std::fs::read_to_string(&file).with_context(|| format!("reading {}", file.display()))?;
    let _ = std::fs::remove_file(&file);
    let mut samples: Samples = serde_json::from_str(&text)?;
    let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    for &v in &samples.hop_ns {
        h.record(v.max(1))?;
    }
    let p = Percentiles::of(&h);
    samples.leg_us = (p.p50, p.p99);
    samples.arrival_us = samples.leg_us;
    Ok(samples)
}

/// `--role raw-pub`: waits for the subscriber, then sends the warm-up and `count` messages
/// at `rate`, then end markers.
fn raw_pub(a: &BenchBridgeArgs) -> anyhow::Result<()> {
    let endpoint = a.endpoint.clone().context("--endpoint")?;
    let session = zenoh::open(dualcam_bridge::zenoh_config(&[endpoint], &[])?)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
    let publisher = session
        .declare_publisher(RAW_KEY)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("declaring the publisher: {e}"))?;
    let send = |seq: u64| -> anyhow::Result<()> {
        let sent = now_ns();
        let h = Header {
            kind: Kind::Blobs,
            session: 1,
            seq,
            sent_ns: sent,
        };
        let bytes = wire::encode(&h, &payload(seq, sent))?;
        publisher.put(bytes).wait().map_err(|e| anyhow!("put: {e}"))
    };
    // the subscriber is there when its interest has reached us: send until it answers by
    // connecting, then give its declaration a moment
    let start = Instant::now();
    while session.info().peers_zid().wait().next().is_none() {
        if start.elapsed() > Duration::from_secs(20) {
            bail!("no subscriber connected within 20 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(500));
    for s in 0..WARMUP {
        send(s)?;
        std::thread::sleep(Duration::from_millis(5));
    }
    let period = Duration::from_secs_f64(1.0 / a.rate);
    let t0 = Instant::now();
    for i in 0..a.count {
        sleep_until(t0 + period * i as u32);
        send(WARMUP + i)?;
    }
    for _ in 0..20 {
        send(u64::MAX)?;
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = session.close().wait();
    Ok(())
}

/// `--role raw-sub`: stamps every arrival in Zenoh's callback until the end marker (or the
/// time the run can take), then writes the samples.
fn raw_sub(a: &BenchBridgeArgs) -> anyhow::Result<()> {
    let endpoint = a.endpoint.clone().context("--endpoint")?;
    let out = a.samples.clone().context("--samples")?;
    let session = zenoh::open(dualcam_bridge::zenoh_config(&[], &[endpoint])?)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
    let got: Arc<Mutex<Vec<(u64, u64)>>> = Arc::default();
    let ended = Arc::new(AtomicBool::new(false));
    let _sub = {
        let (got, ended) = (got.clone(), ended.clone());
        session
            .declare_subscriber(RAW_KEY)
            .callback(move |sample| {
                let at = now_ns();
                let bytes = sample.payload().to_bytes();
                if let Ok((h, b)) = wire::decode::<BlobList>(&bytes) {
                    if h.seq == u64::MAX {
                        ended.store(true, Ordering::SeqCst);
                    } else if let Ok(mut g) = got.lock() {
                        g.push((h.seq, at.saturating_sub(b.sim_time_ns)));
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow!("declaring the subscriber: {e}"))?
    };
    let limit = Instant::now() + Duration::from_secs_f64(a.count as f64 / a.rate + 30.0);
    while !ended.load(Ordering::SeqCst) && Instant::now() < limit {
        std::thread::sleep(Duration::from_millis(20));
    }
    let g = got.lock().map_err(|_| anyhow!("lock"))?;
    let samples = Samples {
        hop_ns: g
            .iter()
            .filter(|(s, _)| *s >= WARMUP && *s < WARMUP + a.count)
            .map(|(_, h)| *h)
            .collect(),
        sent: a.count,
        leg_us: (0.0, 0.0),
        arrival_us: (0.0, 0.0),
    };
    std::fs::write(&out, serde_json::to_string(&samples)?)?;
    drop(g);
    let _ = session.close().wait();
    Ok(())
}

/// One path's figures at one rate over every round.
#[derive(Debug, Clone, Serialize)]
struct PathReport {
    hop_us: Percentiles,
    sent: u64,
    lost: u64,
    /// Each round's p50, µs.
    round_p50_us: Vec<f64>,
    /// The Zenoh leg (see [`Samples::leg_us`]): each round's p50 and p99, µs, and their
    /// medians over the rounds.
    leg_round_us: Vec<(f64, f64)>,
    leg_p50_us: f64,
    leg_p99_us: f64,
    /// The same to the Zenoh callback (medians of the rounds' p50 and p99).
    arrival_p50_us: f64,
    arrival_p99_us: f64,
}

/// The median of `v` (the mean of the middle two for an even count; NaN when empty).
fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

fn path_report(rounds: &[Samples]) -> anyhow::Result<PathReport> {
    let mut all = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut round_p50_us = Vec::new();
    let (mut sent, mut got) = (0, 0);
    for r in rounds {
        let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
        for &v in &r.hop_ns {
            h.record(v.max(1))?;
            all.record(v.max(1))?;
        }
        round_p50_us.push(Percentiles::of(&h).p50);
        sent += r.sent;
        got += r.hop_ns.len() as u64;
    }
    let leg_round_us: Vec<(f64, f64)> = rounds.iter().map(|r| r.leg_us).collect();
    Ok(PathReport {
        hop_us: Percentiles::of(&all),
        sent,
        lost: sent.saturating_sub(got),
        round_p50_us,
        leg_p50_us: median(leg_round_us.iter().map(|l| l.0).collect()),
        leg_p99_us: median(leg_round_us.iter().map(|l| l.1).collect()),
        arrival_p50_us: median(rounds.iter().map(|r| r.arrival_us.0).collect()),
        arrival_p99_us: median(rounds.iter().map(|r| r.arrival_us.1).collect()),
        leg_round_us,
    })
}

/// One rate's section.
#[derive(Debug, Clone, Serialize)]
struct RateReport {
    rate_hz: f64,
    /// The bridges over plain TCP (`--insecure`): the raw baseline's transport.
    bridge: PathReport,
    /// The bridges over mutual TLS (QUIC), as they run by default.
    bridge_quic: PathReport,
    raw_zenoh: PathReport,
    /// QUIC against plain TCP, the bridges' own Zenoh leg (medians of the rounds), p50 and
    /// p99, and service to service.
    quic_leg_ratio_p50: f64,
    quic_leg_ratio_p99: f64,
    quic_ratio_p50: f64,
    quic_ratio_p99: f64,
    /// Through both iceoryx2 worlds (bridge) against raw Zenoh, at p50 and p99.
    ratio_p50: f64,
    ratio_p99: f64,
    /// The bridge's own Zenoh leg against raw Zenoh (medians of the rounds), p50 and p99.
    leg_ratio_p50: f64,
    leg_ratio_p99: f64,
}

/// A set's flight.
#[derive(Debug, Clone, Serialize)]
struct SetReport {
    e2e_us: serde_json::Value,
    tracking_error_cm_max: f64,
    frames_dropped: u64,
}

#[derive(Debug, Clone, Serialize)]
struct Report {
    command: String,
    machine: String,
    versions: String,
    rates: Vec<RateReport>,
    two_host: Option<SetReport>,
    one_host: Option<SetReport>,
}

/// The split manifest with its bridges and hosts taken out: the same set on one host.
fn one_host_manifest(text: &str) -> anyhow::Result<String> {
    let mut doc: toml_edit::DocumentMut = text.parse().context("parsing the manifest")?;
    let services = doc
        .get_mut("service")
        .and_then(|s| s.as_array_of_tables_mut())
        .context("the manifest has no [[service]]")?;
    let bridges: Vec<String> = services
        .iter()
        .filter(|s| s.get("binary").and_then(|b| b.as_str()) == Some("dualcam-bridge"))
        .filter_map(|s| s.get("name").and_then(|n| n.as_str()).map(str::to_string))
        .collect();
    services.retain(|s| s.get("binary").and_then(|b| b.as_str()) != Some("dualcam-bridge"));
    for s in services.iter_mut() {
        s.remove("host");
        if let Some(after) = s.get_mut("after").and_then(|a| a.as_array_mut()) {
            after.retain(|v| v.as_str().is_none_or(|n| !bridges.iter().any(|b| b == n)));
        }
    }
    Ok(doc.to_string())
}

fn set_report(summary: &Path) -> anyhow::Result<SetReport> {
    let text = std::fs::read_to_string(summary)
        .with_context(|| format!("reading {}", summary.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)?;
    if !v["failed"].is_null() {
        bail!("the set failed: {}", v["failed"]);
    }
    Ok(SetReport {
        e2e_us: v["latency_us"]["end-to-end"].clone(),
        tracking_error_cm_max: v["tracking_error_cm_max"].as_f64().unwrap_or(f64::NAN),
        frames_dropped: v["frames_dropped"].as_u64().unwrap_or(0),
    })
}

fn latest(runs: &Path) -> anyhow::Result<PathBuf> {
    let d = std::fs::read_to_string(runs.join("latest"))
        .with_context(|| format!("no run in {}", runs.display()))?;
    Ok(PathBuf::from(d.trim()).join("summary.json"))
}

fn fly_sets(a: &BenchBridgeArgs) -> anyhow::Result<(SetReport, SetReport)> {
    let dir = tempfile::Builder::new()
        .prefix("dualcam-bbsets")
        .tempdir()?;
    let secs = format!("{}", a.set_seconds);
    let exe = std::env::current_exe()?;
    eprintln!("flying the two-host set for {secs} s");
    let status = Command::new("deploy/two-host/run.sh")
        .args(["--duration", &secs, "--prefix", &a.prefix, "--keep"])
        .arg("--manifest")
        .arg(&a.manifest)
        .arg("--runs")
        .arg(dir.path().join("two"))
        .env("DUALCAM", &exe)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .status()?;
    if !status.success() {
        bail!(
            "deploy/two-host/run.sh failed ({status}); its output is in {}",
            dir.path().join("two").display()
        );
    }
    let two = set_report(&latest(&dir.path().join("two/ground"))?)?;
    eprintln!("flying the same set on one host for {secs} s");
    let text = std::fs::read_to_string(&a.manifest)
        .with_context(|| format!("reading {}", a.manifest.display()))?;
    let one = dir.path().join("one-host.toml");
    std::fs::write(&one, one_host_manifest(&text)?)?;
    let status = Command::new(&exe)
        .arg("up")
        .arg(&one)
        .args(["--duration", &secs, "--runs"])
        .arg(dir.path().join("one"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .status()?;
    if !status.success() {
        bail!("dualcam up of the one-host set failed ({status})");
    }
    let one = set_report(&latest(&dir.path().join("one"))?)?;
    Ok((two, one))
}

/// Runs `dualcam bench bridge`.
pub fn run(a: BenchBridgeArgs) -> anyhow::Result<()> {
    match a.role.as_deref() {
        Some("raw-pub") => return raw_pub(&a),
        Some("raw-sub") => return raw_sub(&a),
        Some(r) => bail!("--role {r}: internal, raw-pub or raw-sub"),
        None => {}
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        bail!("network namespaces need root: run it with sudo");
    }
    if !Path::new("deploy/two-host/netns.sh").is_file() {
        bail!("run it from the repository (deploy/two-host/netns.sh is not here)");
    }
    netns(&a.prefix, &["up"])?;
    let result = measure(&a);
    let _ = netns(&a.prefix, &["down"]);
    let report = result?;
    let md = markdown(&report);
    print!("{md}");
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out)?;
        std::fs::write(out.join("report.md"), &md)?;
        std::fs::write(
            out.join("report.json"),
            serde_json::to_string_pretty(&report)?,
        )?;
        eprintln!("wrote {}", out.join("report.md").display());
    }
    Ok(())
}

fn measure(a: &BenchBridgeArgs) -> anyhow::Result<Report> {
    let mut rates = Vec::new();
    for &rate in &a.rates {
        let n = (rate * a.seconds).round().max(10.0) as u64;
        let (mut bridged, mut quic, mut raw) = (Vec::new(), Vec::new(), Vec::new());
        for round in 0..a.rounds {
            // rotate which path goes first
            for k in 0..3 {
                let path = (k + round as usize) % 3;
                eprintln!(
                    "round {}/{}, {rate} Hz: {}",
                    round + 1,
                    a.rounds,
                    ["bridge (tcp)", "bridge (quic)", "raw Zenoh"][path]
                );
                let tag = format!("{round}{path}");
                match path {
                    0 => bridged.push(run_bridged(a, rate, n, &tag, Link::Tcp)?),
                    1 => quic.push(run_bridged(a, rate, n, &tag, Link::Quic)?),
                    _ => raw.push(run_raw(a, rate, n)?),
                }
            }
        }
        let (b, t, r) = (
            path_report(&bridged)?,
            path_report(&quic)?,
            path_report(&raw)?,
        );
        rates.push(RateReport {
            rate_hz: rate,
            quic_leg_ratio_p50: t.leg_p50_us / b.leg_p50_us,
            quic_leg_ratio_p99: t.leg_p99_us / b.leg_p99_us,
            quic_ratio_p50: t.hop_us.p50 / b.hop_us.p50,
            quic_ratio_p99: t.hop_us.p99 / b.hop_us.p99,
            bridge_quic: t,
            ratio_p50: b.hop_us.p50 / r.hop_us.p50,
            ratio_p99: b.hop_us.p99 / r.hop_us.p99,
            leg_ratio_p50: b.leg_p50_us / r.leg_p50_us,
            leg_ratio_p99: b.leg_p99_us / r.leg_p99_us,
            bridge: b,
            raw_zenoh: r,
        });
    }
    let (two_host, one_host) = if a.set_seconds > 0.0 {
        let (t, o) = fly_sets(a)?;
        (Some(t), Some(o))
    } else {
        (None, None)
    };
    Ok(Report {
        command: crate::util::command_line(),
        machine: crate::util::machine_description(),
        versions: crate::util::versions(),
        rates,
        two_host,
        one_host,
    })
}

fn markdown(r: &Report) -> String {
    let mut s = format!(
        "# The bridge's hop and the two-host set\n\nCommand: `{}`\n\nMachine: {}\n\nVersions: {}\n\n",
        r.command, r.machine, r.versions
    );
    s.push_str(
        "## The bridge's hop (µs)\n\n\
         From the vehicle bridge's put of a blob list to the sample published into the \
         ground's iceoryx2 world by the ground bridge (decoding, link accounting, stamp \
         conversion and publishing included), against a raw Zenoh publisher's put to its \
         subscriber's callback, same bytes, same session settings, between the same \
         namespaces. The medians of the rounds' p50 and p99 (each round's in brackets).\n\n\
         The bridge's arrival columns stop at its Zenoh callback, the raw path's two points.\n\n\
         | rate | path | p50 | p99 | arrival p50 | arrival p99 | rounds (p50/p99) |\n\
         | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for x in &r.rates {
        for (name, p) in [
            ("dualcam bridge (tcp)", &x.bridge),
            ("dualcam bridge (quic)", &x.bridge_quic),
            ("raw Zenoh (tcp)", &x.raw_zenoh),
        ] {
            s.push_str(&format!(
                "| {} Hz | {name} | {:.0} | {:.0} | {:.0} | {:.0} | {} |\n",
                x.rate_hz,
                p.leg_p50_us,
                p.leg_p99_us,
                p.arrival_p50_us,
                p.arrival_p99_us,
                p.leg_round_us
                    .iter()
                    .map(|(a, b)| format!("{a:.0}/{b:.0}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    s.push_str(
        "\nbridge over mutual TLS (QUIC) / bridge over plain TCP, same run (goal ≤ 1.10 at p50):\n\n",
    );
    for x in &r.rates {
        s.push_str(&format!(
            "- {} Hz: the bridges' leg p50 {:.2}×, p99 {:.2}×; service to service p50 {:.2}×, p99 {:.2}×\n",
            x.rate_hz, x.quic_leg_ratio_p50, x.quic_leg_ratio_p99, x.quic_ratio_p50, x.quic_ratio_p99
        ));
    }
    s.push_str("\nbridge (tcp) / raw Zenoh (goal ≤ 1.10 at p50):\n\n");
    for x in &r.rates {
        s.push_str(&format!(
            "- {} Hz: p50 {:.2}×, p99 {:.2}× (to its Zenoh callback: p50 {:.2}×, p99 {:.2}×)\n",
            x.rate_hz,
            x.leg_ratio_p50,
            x.leg_ratio_p99,
            x.bridge.arrival_p50_us / x.raw_zenoh.arrival_p50_us,
            x.bridge.arrival_p99_us / x.raw_zenoh.arrival_p99_us
        ));
    }
    s.push_str(
        "\nThe difference between the two columns is the publish into the ground's world: \
         the loan, the copy, the send and the notification that wakes the subscriber's \
         process, which on a machine of few cores can preempt the bridge's thread before \
         its stamp.\n",
    );
    s.push_str(
        "\n## Service to service (µs)\n\n\
         From a publish into the vehicle's iceoryx2 world to its take from the ground's, both \
         by the bench (one clock): the bridge's hop plus an iceoryx2 hop at each end, each \
         one a process's wake-up. Raw Zenoh's hop beside it, pooled over the rounds.\n\n\
         | rate | path | p50 | p90 | p99 | p99.9 | max | samples | lost | rounds' p50 |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for x in &r.rates {
        for (name, p) in [
            ("through the bridges (tcp)", &x.bridge),
            ("through the bridges (quic)", &x.bridge_quic),
            ("raw Zenoh (tcp)", &x.raw_zenoh),
        ] {
            let h = &p.hop_us;
            s.push_str(&format!(
                "| {} Hz | {name} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {} | {} | {} |\n",
                x.rate_hz,
                h.p50,
                h.p90,
                h.p99,
                h.p999,
                h.max,
                h.count,
                p.lost,
                p.round_p50_us
                    .iter()
                    .map(|v| format!("{v:.0}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    s.push('\n');
    for x in &r.rates {
        s.push_str(&format!(
            "- {} Hz: through the bridges / raw Zenoh p50 {:.2}×, p99 {:.2}×\n",
            x.rate_hz, x.ratio_p50, x.ratio_p99
        ));
    }
    if let (Some(t), Some(o)) = (&r.two_host, &r.one_host) {
        let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        s.push_str(
            "\n## The hover, end to end (capture → transmitted, the ground's clock, µs)\n\n\
             | set | p50 | p99 | max | samples | tracking error max, cm | frames dropped |\n\
             | --- | --- | --- | --- | --- | --- | --- |\n",
        );
        for (name, x) in [("two hosts", t), ("one host", o)] {
            s.push_str(&format!(
                "| {name} | {:.0} | {:.0} | {:.0} | {} | {:.2} | {} |\n",
                f(&x.e2e_us, "p50"),
                f(&x.e2e_us, "p99"),
                f(&x.e2e_us, "max"),
                x.e2e_us["count"],
                x.tracking_error_cm_max,
                x.frames_dropped
            ));
        }
        s.push_str(&format!(
            "\ntwo hosts / one host: p50 {:.2}×, p99 {:.2}×\n",
            f(&t.e2e_us, "p50") / f(&o.e2e_us, "p50"),
            f(&t.e2e_us, "p99") / f(&o.e2e_us, "p99")
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_one_host_manifest_drops_the_bridges_and_the_hosts() {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/two-host/sim.toml"),
        )
        .unwrap();
        let one = one_host_manifest(&text).unwrap();
        assert!(
            !one.contains("dualcam-bridge") && !one.contains("host = "),
            "{one}"
        );
        assert!(!one.contains("\"bridge-ground\""), "{one}");
        let doc: toml::Value = toml::from_str(&one).unwrap();
        let services = doc["service"].as_array().unwrap();
        assert_eq!(services.len(), 8);
        // the transmitter waited for the ground's bridge: now for nothing
        let tx = services
            .iter()
            .find(|s| s["name"].as_str() == Some("transmitter"))
            .unwrap();
        assert!(tx["after"].as_array().unwrap().is_empty());
    }

    #[test]
    fn reports_count_losses_and_rounds() {
        let r = path_report(&[
            Samples {
                hop_ns: vec![100_000, 200_000, 300_000],
                sent: 4,
                leg_us: (10.0, 20.0),
                arrival_us: (1.0, 2.0),
            },
            Samples {
                hop_ns: vec![400_000],
                sent: 1,
                leg_us: (30.0, 50.0),
                arrival_us: (3.0, 4.0),
            },
        ])
        .unwrap();
        assert_eq!((r.sent, r.lost, r.hop_us.count), (5, 1, 4));
        assert_eq!(r.round_p50_us.len(), 2);
        assert!((r.round_p50_us[1] - 400.0).abs() < 1.0);
        assert_eq!((r.leg_p50_us, r.leg_p99_us), (20.0, 35.0));
        assert!(median(vec![]).is_nan());
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert!(rate("0").is_err() && seconds("0.1").is_err());
    }
}
