//! The link's security (issue 42): what a bridge's Zenoh session is opened with, and the
//! accounting of what it refused.
//!
//! - **Mutual TLS, over QUIC.** Both ends present a certificate of the deployment's CA
//!   ([`dualcam_keys`]); a peer without one, or with one of another CA, fails the handshake.
//!   The link is Zenoh's QUIC link (TLS 1.3 inside QUIC, quinn's separate send and receive
//!   streams), never its TLS-over-TCP link: that one reads and writes one rustls stream from
//!   two tasks at once (eclipse-zenoh/zenoh#2557), and a stranger's knocks were seen to abort
//!   the vehicle's bridge through it.
//!   The listener asks for the client's certificate (`enable_mtls`). The server's name is not
//!   matched against the address connected to (hosts change addresses; the certificate is
//!   bound to a host's *name*): who the peer is, is its certificate's common name, and the
//!   access control grants that name, and no other, what its half of the set may do.
//! - **Access control from the split** ([`acl`]): default deny; the peer's CN may put the
//!   topics this host receives and subscribe to those it sends, query this host's clock and
//!   answer for its own; nothing else, no other subject. Zenoh enforces it and counts what it
//!   dropped (its `stats`), which [`acl_drops`] reads from the session's own admin space.
//! - **Refused handshakes** are seen only in Zenoh's log of the QUIC listener:
//!   [`RefusalLayer`] counts them by cause.
//! - `--insecure`: plain TCP, no authentication, no access control, said loudly.

use std::collections::BTreeMap;
use std::sync::Mutex;

use serde::Serialize;
use serde_json::{Value, json};

/// How the link is secured.
#[derive(Debug, Clone)]
pub enum Transport {
    /// Mutual TLS (1.3, inside QUIC) with this host's checked keys.
    Quic(dualcam_keys::HostKeys),
    /// Plain TCP, unauthenticated and unencrypted (`--insecure`).
    Insecure,
}

impl Transport {
    pub fn label(&self) -> &'static str {
        match self {
            Transport::Quic(_) => "quic (mutual TLS 1.3, deployment CA)",
            Transport::Insecure => "tcp (INSECURE: unauthenticated, unencrypted)",
        }
    }
}

/// What one bridge carries: the halves of the split the access control is made from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Split {
    pub link: String,
    pub host: String,
    pub peer: String,
    /// Topics this host sends (the peer receives them).
    pub send: Vec<String>,
    /// Topics this host receives (the peer sends them).
    pub receive: Vec<String>,
}

pub fn topic_key(link: &str, topic: &str) -> String {
    format!("dualcam/{link}/topic/{topic}")
}

pub fn clock_key(link: &str, host: &str) -> String {
    format!("dualcam/{link}/clock/{host}")
}

/// An endpoint's scheme (`quic/10.0.0.1:7447` → `quic`) and address.
fn scheme(endpoint: &str) -> (&str, &str) {
    endpoint.split_once('/').unwrap_or(("", endpoint))
}

/// An endpoint the transport cannot speak ([`check_endpoints`]), with what to write instead.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointRefused {
    #[error(
        "endpoint `{endpoint}` is plain TCP: write it quic/{address} (the link is authenticated and encrypted), or run with --insecure"
    )]
    PlainTcp { endpoint: String, address: String },
    #[error(
        "endpoint `{endpoint}`: Zenoh's TLS-over-TCP link is not used (a peer's knocks can abort the process through it, eclipse-zenoh/zenoh#2557): write it quic/{address}, the same mutual TLS over QUIC"
    )]
    TlsOverTcp { endpoint: String, address: String },
    #[error(
        "endpoint `{endpoint}` is secured but the bridge runs --insecure: give its keys (--keys) instead of --insecure"
    )]
    SecuredButInsecure { endpoint: String },
    #[error(
        "endpoint `{endpoint}`: the transport `{scheme}` is not one the bridge speaks (quic/HOST:PORT, or tcp/HOST:PORT with --insecure)"
    )]
    Unknown { endpoint: String, scheme: String },
}

/// Refuses an endpoint the transport cannot speak, with what to write instead.
pub fn check_endpoints<'a>(
    transport: &Transport,
    endpoints: impl IntoIterator<Item = &'a String>,
) -> Result<(), EndpointRefused> {
    for e in endpoints {
        let endpoint = e.clone();
        match (transport, scheme(e)) {
            (Transport::Quic(_), ("quic", _)) | (Transport::Insecure, ("tcp", _)) => {}
            (Transport::Quic(_), ("tcp", a)) => {
                let address = a.to_string();
                return Err(EndpointRefused::PlainTcp { endpoint, address });
            }
            (Transport::Quic(_), ("tls", a)) => {
                let address = a.to_string();
                return Err(EndpointRefused::TlsOverTcp { endpoint, address });
            }
            (Transport::Insecure, ("quic" | "tls", _)) => {
                return Err(EndpointRefused::SecuredButInsecure { endpoint });
            }
            (_, (s, _)) => {
                let scheme = s.to_string();
                return Err(EndpointRefused::Unknown { endpoint, scheme });
            }
        }
    }
    Ok(())
}

/// A rule of the access control: `messages` on `keys` in `flow`, allowed.
fn rule(id: &str, messages: &[&str], flow: &str, keys: &[String]) -> Option<Value> {
    (!keys.is_empty()).then(|| {
        json!({
            "id": id,
            "messages": messages,
            "flows": [flow],
            "permission": "allow",
            "key_exprs": keys,
        })
    })
}

/// The Zenoh access control of one half: default deny; the peer's certificate name may do
/// what its half of the split does, nothing more.
pub fn acl(s: &Split) -> Value {
    let keys = |topics: &[String]| -> Vec<String> {
        let mut k: Vec<String> = topics.iter().map(|t| topic_key(&s.link, t)).collect();
        k.sort();
        k.dedup();
        k
    };
    let (sent, received) = (keys(&s.send), keys(&s.receive));
    let (ours, theirs) = (
        vec![clock_key(&s.link, &s.host)],
        vec![clock_key(&s.link, &s.peer)],
    );
    let rules: Vec<Value> = [
        // the peer publishes what we receive; we subscribe to it
        rule("peer-puts", &["put"], "ingress", &received),
        rule("we-subscribe", &["declare_subscriber"], "egress", &received),
        // we publish what we send; the peer subscribes to it
        rule("we-put", &["put"], "egress", &sent),
        rule("peer-subscribes", &["declare_subscriber"], "ingress", &sent),
        // the peer probes our clock: its query in, our answer out
        rule("peer-asks-our-clock", &["query"], "ingress", &ours),
        rule(
            "we-answer-our-clock",
            &["reply", "declare_queryable"],
            "egress",
            &ours,
        ),
        // we probe the peer's clock
        rule("we-ask-its-clock", &["query"], "egress", &theirs),
        rule(
            "it-answers-its-clock",
            &["reply", "declare_queryable"],
            "ingress",
            &theirs,
        ),
    ]
    .into_iter()
    .flatten()
    .collect();
    let ids: Vec<&Value> = rules.iter().map(|r| &r["id"]).collect();
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{ "id": "peer", "cert_common_names": [s.peer] }],
        "policies": [{ "id": "the-peer-half", "rules": ids, "subjects": ["peer"] }],
    })
}

/// Why a Zenoh configuration could not carry the link's security ([`configure`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigureError {
    #[error("{}: the path is not UTF-8 (Zenoh takes its key files' paths as text)", .0.display())]
    NotUtf8(std::path::PathBuf),
    #[error("zenoh config {key} = {value}: {message}")]
    Refused {
        key: String,
        value: String,
        message: String,
    },
}

/// Sets `c`'s transport: mutual TLS with `keys` (Zenoh's QUIC link reads the keys of its TLS
/// link) and the split's access control, or nothing
/// for `--insecure`. The admin space answers this session's own queries (its drop counts),
/// never the peer's (the access control grants no `@/**`).
pub fn configure(
    c: &mut zenoh::Config,
    t: &Transport,
    split: &Split,
) -> Result<(), ConfigureError> {
    let Transport::Quic(k) = t else {
        return Ok(());
    };
    let path = |p: &std::path::Path| -> Result<String, ConfigureError> {
        let s = p
            .to_str()
            .ok_or_else(|| ConfigureError::NotUtf8(p.to_path_buf()))?;
        Ok(serde_json::Value::String(s.to_string()).to_string())
    };
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v).map_err(|e| ConfigureError::Refused {
            key: k.to_string(),
            message: e.to_string(),
            value: v,
        })
    };
    let tls = "transport/link/tls";
    set(c, &format!("{tls}/root_ca_certificate"), path(&k.ca)?)?;
    set(c, &format!("{tls}/listen_certificate"), path(&k.cert)?)?;
    set(c, &format!("{tls}/listen_private_key"), path(&k.key)?)?;
    set(c, &format!("{tls}/connect_certificate"), path(&k.cert)?)?;
    set(c, &format!("{tls}/connect_private_key"), path(&k.key)?)?;
    set(c, &format!("{tls}/enable_mtls"), "true".into())?;
    set(c, &format!("{tls}/verify_name_on_connect"), "false".into())?;
    // a certificate that expires in flight ends its link, as it would a new one
    set(c, &format!("{tls}/close_link_on_expiration"), "true".into())?;
    set(c, "access_control", acl(split).to_string())?;
    set(c, "adminspace/enabled", "true".into())?;
    set(c, "adminspace/permissions/read", "true".into())?;
    set(c, "adminspace/permissions/write", "false".into())?;
    Ok(())
}

/// Messages the access control dropped, by flow (`rx`: the peer's, refused here; `tx`: ours,
/// not sent) and message kind (`put`, `declare` — a subscription or a queryable —, `query`,
/// …), from the session's metrics
/// (OpenMetrics text of its admin space).
pub fn acl_drops(metrics: &str) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    for line in metrics.lines() {
        let Some(rest) = line.strip_prefix("zenoh_") else {
            continue;
        };
        let dir = if rest.starts_with("rx_network_message_dropped_payload") {
            "rx"
        } else if rest.starts_with("tx_network_message_dropped_payload") {
            "tx"
        } else {
            continue;
        };
        let Some((name_labels, value)) = line.rsplit_once(' ') else {
            continue;
        };
        let Some((name, labels)) = name_labels.split_once('{') else {
            continue;
        };
        if !name.ends_with("_count") || !labels.contains("reason=\"access-control\"") {
            continue;
        }
        let message = labels
            .split(',')
            .find_map(|l| l.trim().strip_prefix("message=\""))
            .map_or("other", |m| m.trim_end_matches(['"', '}']));
        let n = value.trim().parse::<f64>().unwrap_or(0.0) as u64;
        *out.entry(format!("{dir}:{message}")).or_insert(0) += n;
    }
    out
}

/// A refused handshake's cause, from the listener's log line (rustls's error, as quinn
/// closed the connection with it).
pub fn handshake_cause(message: &str) -> &'static str {
    let m = message.to_ascii_lowercase();
    if m.contains("no certificates") || m.contains("nocertificatespresented") {
        "no certificate"
    } else if [
        "unknownissuer",
        "unknown issuer",
        "unknownca",
        "unknown ca",
        "badsignature",
        "badcertificate",
        // a client of another CA that refuses this host's certificate says so with this
        // alert (rustls)
        "decrypterror",
    ]
    .iter()
    .any(|k| m.contains(k))
    {
        "certificate of another CA"
    } else if m.contains("expired") || m.contains("notvalidyet") {
        "certificate not valid now"
    } else if m.contains("corrupt message")
        || m.contains("invalidcontenttype")
        || m.contains("invalid content type")
        || m.contains("invalidmessage")
    {
        "not TLS"
    } else if ["timed out", "timedout", "timeout", "deadline"]
        .iter()
        .any(|k| m.contains(k))
    {
        "handshake timed out"
    } else {
        "other"
    }
}

/// A refusal as the user reads it: Zenoh's line without its source location and its hint
/// (about file limits, which a refused handshake has nothing to do with).
pub fn refusal_text(line: &str) -> String {
    let line = line.split(" Hint:").next().unwrap_or(line).trim_end();
    match line.rfind(" at ") {
        Some(i) if line[i..].contains(".rs:") => line[..i].to_string(),
        _ => line.trim_end_matches('.').to_string(),
    }
}

/// Refusals seen in Zenoh's log, by cause, and the last message of each.
#[derive(Debug, Default, Clone, Serialize)]
pub struct Refusals {
    pub by_cause: BTreeMap<&'static str, u64>,
    pub last: BTreeMap<&'static str, String>,
}

/// What [`RefusalLayer`] counts into (one bridge a process).
pub static REFUSED_HANDSHAKES: Mutex<Refusals> = Mutex::new(Refusals {
    by_cause: BTreeMap::new(),
    last: BTreeMap::new(),
});

/// Where Zenoh's QUIC listener logs a refused handshake (its accept loop is in the link
/// commons).
pub const LISTENER_LOG_TARGETS: [&str; 2] = ["zenoh_link_commons::quic", "zenoh_link_quic"];

/// Counts the QUIC listener's refused handshakes: Zenoh logs each as a warning of the
/// link's accept loop (and nothing else says so).
#[derive(Debug, Default)]
pub struct RefusalLayer;

struct Message(String);

impl tracing::field::Visit for Message {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for RefusalLayer {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        let meta = event.metadata();
        if *meta.level() > tracing::Level::WARN
            || !LISTENER_LOG_TARGETS
                .iter()
                .any(|t| meta.target().starts_with(t))
        {
            return;
        }
        let mut m = Message(String::new());
        event.record(&mut m);
        // the accept loop's error (its hint is about file limits, its cause the handshake's);
        // expiry warnings and the like are not refusals
        if !m.0.contains("Hint:") {
            return;
        }
        let cause = handshake_cause(&m.0);
        if let Ok(mut r) = REFUSED_HANDSHAKES.lock() {
            *r.by_cause.entry(cause).or_insert(0) += 1;
            r.last.insert(cause, refusal_text(&m.0));
        }
    }
}

/// The refusals counted so far.
pub fn refused_handshakes() -> Refusals {
    REFUSED_HANDSHAKES
        .lock()
        .map(|r| r.clone())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split() -> Split {
        Split {
            link: "L".into(),
            host: "vehicle".into(),
            peer: "ground".into(),
            send: vec!["trigger".into(), "supervisor/status".into()],
            receive: vec!["command".into(), "supervisor/status".into()],
        }
    }

    fn rule_of<'a>(acl: &'a Value, id: &str) -> &'a Value {
        acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["id"] == id)
            .unwrap_or_else(|| panic!("no rule {id} in {acl}"))
    }

    #[test]
    fn the_acl_grants_the_peer_its_half_and_nothing_else() {
        let a = acl(&split());
        assert_eq!(a["default_permission"], "deny");
        assert_eq!(a["subjects"][0]["cert_common_names"], json!(["ground"]));
        // the peer may put what this host receives, only that
        assert_eq!(
            rule_of(&a, "peer-puts")["key_exprs"],
            json!([
                "dualcam/L/topic/command",
                "dualcam/L/topic/supervisor/status"
            ])
        );
        assert_eq!(rule_of(&a, "peer-puts")["flows"], json!(["ingress"]));
        // and subscribe to what it sends
        assert_eq!(
            rule_of(&a, "peer-subscribes")["key_exprs"],
            json!([
                "dualcam/L/topic/supervisor/status",
                "dualcam/L/topic/trigger"
            ])
        );
        // our clock for its probes, its clock for ours
        assert_eq!(
            rule_of(&a, "peer-asks-our-clock")["key_exprs"],
            json!(["dualcam/L/clock/vehicle"])
        );
        assert_eq!(
            rule_of(&a, "it-answers-its-clock")["key_exprs"],
            json!(["dualcam/L/clock/ground"])
        );
        // every rule is the peer's policy
        assert_eq!(
            a["policies"][0]["rules"].as_array().unwrap().len(),
            a["rules"].as_array().unwrap().len()
        );
        // no wildcard anywhere
        assert!(!a.to_string().contains('*'), "{a}");
        // a half that receives nothing grants no put at all (Zenoh refuses an empty rule)
        let mut s = split();
        s.receive.clear();
        let a = acl(&s);
        assert!(
            a["rules"]
                .as_array()
                .unwrap()
                .iter()
                .all(|r| r["id"] != "peer-puts")
        );
    }

    #[test]
    fn the_acl_is_a_config_zenoh_takes() {
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl(&split()).to_string())
            .unwrap();
    }

    #[test]
    fn endpoints_must_fit_the_transport() {
        let d = tempfile::tempdir().unwrap();
        dualcam_keys::init(d.path(), "t", 10).unwrap();
        let h = dualcam_keys::host(d.path(), "vehicle", 10, &[]).unwrap();
        let quic = Transport::Quic(dualcam_keys::load(&h.dir, "vehicle").unwrap());
        let e = |s: &str| vec![s.to_string()];
        assert!(check_endpoints(&quic, &e("quic/10.0.0.1:7447")).is_ok());
        let err = check_endpoints(&quic, &e("tcp/10.0.0.1:7447"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("quic/10.0.0.1:7447") && err.contains("--insecure"),
            "{err}"
        );
        // the TLS-over-TCP link is refused by name, with the spelling to use
        let err = check_endpoints(&quic, &e("tls/10.0.0.1:7447")).unwrap_err();
        assert!(matches!(err, EndpointRefused::TlsOverTcp { .. }), "{err}");
        let err = err.to_string();
        assert!(
            err.contains("quic/10.0.0.1:7447") && err.contains("#2557"),
            "{err}"
        );
        assert!(check_endpoints(&Transport::Insecure, &e("tcp/10.0.0.1:7447")).is_ok());
        for secured in ["quic/10.0.0.1:7447", "tls/10.0.0.1:7447"] {
            let err = check_endpoints(&Transport::Insecure, &e(secured))
                .unwrap_err()
                .to_string();
            assert!(err.contains("--keys"), "{err}");
        }
        assert!(check_endpoints(&quic, &e("udp/10.0.0.1:7447")).is_err());
        assert!(check_endpoints(&quic, &e("10.0.0.1:7447")).is_err());
        let mut c = zenoh::Config::default();
        configure(&mut c, &quic, &split()).unwrap();
    }

    #[test]
    fn drops_are_read_from_the_metrics_by_flow_and_message() {
        let text = "\
# HELP zenoh_rx_network_message_dropped_payload_bytes Histogram
zenoh_rx_network_message_dropped_payload_bytes_count{local_id=\"a\",remote_id=\"b\",message=\"put\",priority=\"data\",reason=\"access-control\"} 300
zenoh_rx_network_message_dropped_payload_bytes_sum{local_id=\"a\",message=\"put\",reason=\"access-control\"} 9000
zenoh_rx_network_message_dropped_payload_bytes_count{local_id=\"a\",message=\"put\",reason=\"congestion\"} 7
zenoh_tx_network_message_dropped_payload_bytes_count{local_id=\"a\",message=\"declare_subscriber\",reason=\"access-control\"} 2
zenoh_rx_network_message_bytes_count{local_id=\"a\",message=\"put\"} 1000
";
        let d = acl_drops(text);
        assert_eq!(d.get("rx:put"), Some(&300));
        assert_eq!(d.get("tx:declare_subscriber"), Some(&2));
        assert_eq!(d.len(), 2, "{d:?}");
    }

    #[test]
    fn handshake_causes_are_named() {
        assert_eq!(
            handshake_cause("peer sent no certificates. Hint: increase"),
            "no certificate"
        );
        assert_eq!(
            handshake_cause("invalid peer certificate: UnknownIssuer. Hint:"),
            "certificate of another CA"
        );
        assert_eq!(
            handshake_cause("received corrupt message of type InvalidContentType. Hint:"),
            "not TLS"
        );
        assert_eq!(
            handshake_cause("received fatal alert: DecryptError. Hint:"),
            "certificate of another CA"
        );
        assert_eq!(handshake_cause("something else. Hint:"), "other");
        // as the QUIC listener logs them
        let seen = "QUIC acceptor failed: TransportError(Error { code: Code::crypto(74), frame: None, reason: \"peer sent no certificates\" }) at /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/zenoh-link-commons-1.10.2/src/quic/unicast.rs:686. Hint: increase the system open file limit.";
        assert_eq!(handshake_cause(seen), "no certificate");
        assert_eq!(
            refusal_text(seen),
            "QUIC acceptor failed: TransportError(Error { code: Code::crypto(74), frame: None, reason: \"peer sent no certificates\" })"
        );
        let other_ca = "QUIC acceptor failed: ConnectionClosed(ConnectionClose { error_code: Code::crypto(33), frame_type: None, reason: b\"invalid peer certificate: BadSignature\" }) at /x/unicast.rs:686. Hint: increase the system open file limit.";
        assert_eq!(handshake_cause(other_ca), "certificate of another CA");
        assert!(refusal_text(other_ca).ends_with("BadSignature\" })"));
        assert_eq!(refusal_text("plain words. Hint: x"), "plain words");
        // quinn's idle timeout, as the listener's Debug form says it
        assert_eq!(
            handshake_cause("QUIC acceptor failed: TimedOut at /x/unicast.rs:686. Hint: y"),
            "handshake timed out"
        );
    }
}
