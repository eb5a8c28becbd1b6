//! `dualcam tx`: the transmitter's control channel from the command line: arm, disarm,
//! schedule a generation switch, show the status. Each request carries an id and the command
//! waits until the transmitter's status acknowledges it (or says it refused it).

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use dualcam_ipc::{
    ControlOp, FcStatus, TransmitterControl, TransmitterPhase, TransmitterStatus, names,
};
use dualcam_runtime::{
    EventPublisher, EventSubscriber, IpcArgs, Qos, open_publisher, open_subscriber,
};
use iceoryx2::prelude::*;

/// Arguments of `dualcam tx`.
#[derive(Debug, Args)]
pub struct TxArgs {
    #[command(flatten)]
    pub ipc: IpcArgs,
    /// Talk to the transmitter of this `dualcam up` run (its `ipc.json` names its iceoryx2
    /// world), instead of --deployment and --iox-*.
    #[arg(long)]
    pub run: Option<std::path::PathBuf>,
    /// How long to wait for the transmitter's answer, s.
    #[arg(long, default_value_t = 3.0, value_parser = dualcam_runtime::args::parse_seconds)]
    pub timeout_s: f64,
    #[command(subcommand)]
    pub op: TxOp,
}

/// What to ask the transmitter.
#[derive(Debug, Subcommand)]
pub enum TxOp {
    /// Print the transmitter's status as JSON.
    Status,
    /// Arm the vehicle.
    Arm,
    /// Disarm: only disarmed channel values are emitted.
    Disarm,
    /// Forward GENERATION's commands from frame FROM_SEQ on.
    Switch {
        /// The generation to make active.
        #[arg(long)]
        generation: u32,
        /// The first frame seq whose command comes from that generation.
        #[arg(long)]
        from_seq: u64,
    },
}

/// A connection to the transmitter's control and status services.
pub struct TxClient {
    _node: Node<ipc::Service>,
    control: EventPublisher<TransmitterControl>,
    status: EventSubscriber<TransmitterStatus>,
    last: Option<TransmitterStatus>,
    fc: EventSubscriber<FcStatus>,
}

impl TxClient {
    /// Opens both services of `ipc`'s deployment.
    pub fn connect(ipc: &IpcArgs) -> anyhow::Result<Self> {
        let node = NodeBuilder::new()
            .config(&ipc.config()?)
            .create::<ipc::Service>()
            .map_err(|e| anyhow::anyhow!("creating an iceoryx2 node: {e:?}"))?;
        let control = open_publisher(
            &node,
            &ipc.deployment,
            names::TRANSMITTER_CONTROL,
            Qos::MULTI,
        )?;
        let status = open_subscriber(
            &node,
            &ipc.deployment,
            names::TRANSMITTER_STATUS,
            Qos::LATEST,
            None,
        )?;
        let fc = open_subscriber(&node, &ipc.deployment, names::FC_STATUS, Qos::LATEST, None)?;
        Ok(Self {
            _node: node,
            control,
            status,
            last: None,
            fc,
        })
    }

    /// The newest status within `timeout`.
    pub fn status(&mut self, timeout: Duration) -> anyhow::Result<TransmitterStatus> {
        let start = Instant::now();
        loop {
            if let Some(s) = self.status.latest() {
                self.last = Some(s);
            }
            if let Some(s) = self.last {
                return Ok(s);
            }
            if start.elapsed() > timeout {
                bail!(
                    "no status from the transmitter within {timeout:?}: is it running in this deployment?"
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The flight controller's firmware as `dualcam-fc` read it back (it publishes at
    /// 20 Hz), when a firmware runs in the set: waits up to `timeout` for a reading.
    pub fn flight_controller(&self, timeout: Duration) -> Option<FcStatus> {
        let start = Instant::now();
        loop {
            if let Some(s) = self.fc.latest() {
                return Some(s);
            }
            if start.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends a request and waits until the status acknowledges it.
    pub fn request(
        &mut self,
        op: ControlOp,
        generation: u32,
        from_seq: u64,
        timeout: Duration,
    ) -> anyhow::Result<TransmitterStatus> {
        let request_id =
            (u64::from(std::process::id()) << 32) | u64::from(rand::random::<u32>() | 1);
        let msg = TransmitterControl {
            request_id,
            op: op as u8,
            generation,
            from_seq,
        };
        let start = Instant::now();
        // the transmitter may not have connected to the control service yet: resend until
        // the answer comes
        let mut next_send = start;
        loop {
            if Instant::now() >= next_send {
                self.control.send_copy(msg)?;
                next_send = Instant::now() + Duration::from_millis(250);
            }
            let mut answer = None;
            self.status.drain(|s| {
                if s.last_request_id == request_id {
                    answer = Some(*s);
                }
            });
            if let Some(s) = answer {
                if s.last_request_refused == 1 {
                    bail!(
                        "the transmitter refused {op:?} (generation {generation}, from seq {from_seq}); its log says why"
                    );
                }
                return Ok(s);
            }
            if start.elapsed() > timeout {
                bail!(
                    "the transmitter did not acknowledge {op:?} within {timeout:?}: is it running in this deployment?"
                );
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Status as JSON.
pub fn status_json(s: &TransmitterStatus) -> serde_json::Value {
    serde_json::json!({
        "armed": s.armed == 1,
        "phase": format!("{:?}", TransmitterPhase::from_u8(s.phase)),
        "active_generation": s.active_generation,
        "pending_generation": (s.pending_generation != 0).then_some(s.pending_generation),
        "pending_from_seq": (s.pending_generation != 0).then_some(s.pending_from_seq),
        "last_seq": s.last_seq,
        "forwarded": s.forwarded,
        "shadow": s.shadow,
        "dropped_invalid": s.dropped_invalid,
        "stale": s.stale,
        "failsafe_entries": s.failsafe_entries,
        "serial_written": s.serial_written,
        "serial_faults": s.serial_faults,
        "serial_down": s.serial_down,
    })
}

/// The firmware's read-back as JSON.
pub fn fc_json(s: &FcStatus) -> serde_json::Value {
    let n = usize::from(s.rc_count).min(s.rc.len());
    let mut out = serde_json::json!({
        "link_up": s.link_up == 1,
        "armed": s.armed == 1,
        "failsafe": s.failsafe == 1,
        "rc": &s.rc[..n],
        "attitude_deg": s.attitude.map(f64::to_degrees),
    });
    let more = if s.source == dualcam_transmitter::mav::SOURCE_MAVLINK {
        use dualcam_transmitter::mav;
        serde_json::json!({
            "source": "mavlink",
            "system_status": mav::state_name(s.system_status),
            "autopilot": mav::autopilot_name(s.autopilot),
            "vehicle_type": s.vehicle_type,
            "custom_mode": s.custom_mode,
            "battery_v": s.battery_v.is_finite().then_some(s.battery_v),
            "battery_remaining_pct": (s.battery_remaining >= 0).then_some(s.battery_remaining),
            "messages": s.replies,
        })
    } else {
        serde_json::json!({
            "source": "msp",
            "arming_disabled_by": dualcam_fc::service::arming_flags(s.arming_disable_flags),
            "motors": s.motors,
            "replies": s.replies,
        })
    };
    if let (Some(o), serde_json::Value::Object(m)) = (out.as_object_mut(), more) {
        o.extend(m);
    }
    out
}

/// Runs `dualcam tx`.
pub fn run(args: TxArgs) -> anyhow::Result<()> {
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        bail!(
            "--timeout-s {}: must be a positive number of seconds",
            args.timeout_s
        );
    }
    let timeout = Duration::from_secs_f64(args.timeout_s);
    let ipc = match &args.run {
        Some(dir) => {
            dualcam_client::run::run_info(&dualcam_client::run::RunArg {
                run: Some(dir.clone()),
                runs: dir.clone(),
            })?
            .ipc
        }
        None => args.ipc.clone(),
    };
    let mut client = TxClient::connect(&ipc).context("connecting to the transmitter")?;
    let status = match args.op {
        TxOp::Status => client.status(timeout)?,
        TxOp::Arm => client.request(ControlOp::Arm, 0, 0, timeout)?,
        TxOp::Disarm => client.request(ControlOp::Disarm, 0, 0, timeout)?,
        TxOp::Switch {
            generation,
            from_seq,
        } => client.request(ControlOp::SwitchAt, generation, from_seq, timeout)?,
    };
    let mut out = status_json(&status);
    // a firmware in the loop (dualcam-fc): what it reads and does, beside what was sent
    out["flight_controller"] = client
        .flight_controller(timeout.min(Duration::from_millis(500)))
        .map_or(serde_json::Value::Null, |f| fc_json(&f));
    println!("{out}");
    Ok(())
}
