//! The parts of `dualcam-bridge` that others use too: the wire format ([`wire`]) and the
//! Zenoh configuration both the bridge and `dualcam bench bridge`'s raw Zenoh baseline open
//! their sessions with, so that the two are compared on the same transport settings.

pub mod security;
pub mod wire;

use anyhow::anyhow;

/// A Zenoh peer that listens on `listen` and connects to `connect` (a connect retries every
/// 100-500 ms until the peer is there), with no discovery beyond those endpoints and no
/// shared-memory transport.
pub fn zenoh_config(listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "listen/endpoints", serde_json::to_string(listen)?)?;
    // a peer that comes back is found again quickly (Zenoh's default backs off to 4 s)
    let connect: Vec<String> = connect
        .iter()
        .map(|e| {
            if e.contains('#') {
                e.clone()
            } else {
                format!("{e}#retry_period_init_ms=100;retry_period_max_ms=500")
            }
        })
        .collect();
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(&connect)?,
    )?;
    // nothing beyond the endpoints given: no multicast or gossip discovery
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "scouting/gossip/enabled", "false".into())?;
    // across hosts there is no memory to share; left on, Zenoh makes a segment in /dev/shm
    // that outlives a killed bridge
    set(&mut c, "transport/shared_memory/enabled", "false".into())?;
    Ok(c)
}
