//! One stage of `dualcam bench peers`' synthetic pipeline as a dora-rs node.
//!
//! `dualcam bench peers` writes the dataflow and starts it with `dora run`; each node reads
//! its stage and the run's settings from the environment (`DUALCAM_PEERS_*`, see
//! [`RunSpec::from_env`]). The stamps, the work and the report are the same code the
//! iceoryx2 stages run (the `dualcam-peers` crate); only the message path is dora's:
//! `send_output_raw` writes the frame in place into dora's shared memory, and a node reads
//! what it receives through the Arrow array dora hands it, without a copy.

use std::time::Duration;

use anyhow::{Context, anyhow};
use dora_node_api::dora_core::config::DataId;
use dora_node_api::{DoraNode, Event, EventStream, MetadataParameters};
use dualcam_peers::{
    END, FRAME_BYTES, HEAD_BYTES, Head, Pace, RunSpec, SMALL_BYTES, STAGES, Schedule, Stage,
    mark_ready, now_ns, pin, precise_timers, sleep_until, write_report,
};

/// Each stage's output, by stage.
const OUTPUTS: [&str; STAGES] = ["frame", "blobs", "pose", "command", "done"];

fn main() -> anyhow::Result<()> {
    let spec = RunSpec::from_env(|k| std::env::var(k).ok())
        .map_err(|e| anyhow!("{e} (this node is started by `dualcam bench peers`)"))?;
    if let Some(core) = spec.core {
        pin(core).map_err(anyhow::Error::msg)?;
    }
    let (mut node, mut events) = DoraNode::init_from_env()
        .map_err(|e| anyhow!("{e}"))
        .context("connecting to the dora daemon")?;
    mark_ready(&spec.dir, spec.stage).with_context(|| {
        format!(
            "marking stage {} ready in {}",
            spec.stage,
            spec.dir.display()
        )
    })?;
    let mut stage = Stage::new(spec.stage, spec.work);
    if spec.stage == 0 {
        camera(&spec, &mut stage, &mut node, &mut events)?;
    } else {
        relay(&spec, &mut stage, &mut node, &mut events)?;
    }
    write_report(&spec.dir, &stage.report())
        .with_context(|| format!("writing the report into {}", spec.dir.display()))?;
    Ok(())
}

fn output(stage: usize) -> DataId {
    DataId::from(OUTPUTS[stage].to_owned())
}

/// Sends `head` (stamped now) on this stage's output: the frame for the camera, a small
/// message for the others.
fn send(stage: &mut Stage, node: &mut DoraNode, mut head: Head) -> anyhow::Result<()> {
    let len = if stage.stage == 0 {
        HEAD_BYTES + FRAME_BYTES
    } else {
        SMALL_BYTES
    };
    let id = output(stage.stage);
    node.send_output_raw(id, MetadataParameters::default(), len, |buf| {
        if stage.stage == 0 && head.seq != END {
            stage.camera_pixels(&mut buf[HEAD_BYTES..], head.seq);
        }
        stage.sent(&mut head);
        head.write_bytes(buf);
    })
    .map_err(|e| anyhow!("{e}"))
    .with_context(|| format!("sending {}", OUTPUTS[stage.stage]))
}

fn camera(
    spec: &RunSpec,
    stage: &mut Stage,
    node: &mut DoraNode,
    events: &mut EventStream,
) -> anyhow::Result<()> {
    precise_timers();
    sleep_until(now_ns() + (spec.settle_s * 1e9) as u64);
    let mut schedule = Schedule::new(spec.pace, now_ns(), spec.duration_s);
    while let Some(due) = schedule.next_due(now_ns()) {
        if let Pace::Rate(_) = spec.pace {
            sleep_until(due);
        }
        let seq = schedule.take();
        let head = Head::new(seq, due);
        send(stage, node, head)?;
        if spec.pace == Pace::Unthrottled && !await_done(events, seq)? {
            stage.lost += 1;
        }
    }
    send(stage, node, Head::new(END, now_ns()))?;
    Ok(())
}

/// Waits for the last stage's `done` of message `seq`: false when it did not come within a
/// second (lost), an error when the dataflow stops.
fn await_done(events: &mut EventStream, seq: u64) -> anyhow::Result<bool> {
    let give_up = now_ns() + 1_000_000_000;
    loop {
        let left = give_up.saturating_sub(now_ns());
        if left == 0 {
            return Ok(false);
        }
        match events.recv_timeout(Duration::from_nanos(left)) {
            Some(Event::Input { data, .. }) => {
                let bytes: &[u8] = (&data).try_into().map_err(|e| anyhow!("done: {e}"))?;
                if Head::read_bytes(bytes).is_some_and(|h| h.seq == seq) {
                    return Ok(true);
                }
            }
            Some(Event::Stop(_)) | None => return Err(anyhow!("the dataflow stopped")),
            Some(_) => {}
        }
    }
}

fn relay(
    spec: &RunSpec,
    stage: &mut Stage,
    node: &mut DoraNode,
    events: &mut EventStream,
) -> anyhow::Result<()> {
    while let Some(event) = events.recv() {
        let data = match event {
            Event::Input { data, .. } => data,
            Event::Stop(_) => break,
            _ => continue,
        };
        let Ok(bytes) = <&[u8]>::try_from(&data) else {
            stage.lost += 1;
            continue;
        };
        let Some(head) = Head::read_bytes(bytes) else {
            stage.lost += 1;
            continue;
        };
        let pixels = (stage.stage == 1).then(|| &bytes[HEAD_BYTES..]);
        let end = head.seq == END;
        let out = stage.on_input(head, pixels);
        // the last stage answers the camera when it waits for it (unthrottled)
        let reply = if stage.stage + 1 == STAGES {
            (spec.pace == Pace::Unthrottled && !end).then_some(head)
        } else {
            out
        };
        if let Some(h) = reply {
            send(stage, node, h)?;
        }
        if end {
            break;
        }
    }
    Ok(())
}
