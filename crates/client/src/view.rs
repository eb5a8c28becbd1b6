//! A client of a live view (`dualcam up --view`), as a Foxglove WebSocket client would be:
//! it subscribes to every channel advertised and counts each channel's messages, rate and
//! size, and whether they decode (JSON against nothing but JSON; Foxglove's protobuf images
//! and overlays by their own types). `dualcam view probe` and `dualcam bench view` use it.
//!
//! The protocol (`foxglove.sdk.v1`): the server's JSON text messages `serverInfo` and
//! `advertise` (its channels: id, topic, encoding, schemaName, schema, schemaEncoding), the
//! client's `subscribe`, then binary messages: opcode 1, subscription id (u32 LE), log time
//! (u64 LE), the message.

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use foxglove::Decode;
use serde::Serialize;
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

use crate::run::RunArg;

/// One advertised channel and what came on it.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ChannelReport {
    /// The channel's id.
    pub id: u64,
    /// Its topic.
    pub topic: String,
    /// Message encoding (`json`, `protobuf`).
    pub encoding: String,
    /// Schema name (`foxglove.RawImage`, `dualcam::PoseEstimate@1`…).
    pub schema_name: String,
    /// Schema encoding (`jsonschema`, `protobuf`).
    pub schema_encoding: String,
    /// Bytes of the schema as advertised.
    pub schema_bytes: usize,
    /// Messages received while counting.
    pub messages: u64,
    /// Messages per second.
    pub hz: f64,
    /// Bytes received.
    pub bytes: u64,
    /// Messages that did not decode by their encoding and schema.
    pub undecodable: u64,
    /// For an image channel: the last image's width × height and encoding.
    pub image: Option<String>,
}

/// What a probe saw.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ProbeReport {
    /// The address.
    pub address: String,
    /// The server's name (`serverInfo`).
    pub server: String,
    /// The subprotocol the server chose.
    pub subprotocol: String,
    /// Seconds counted.
    pub seconds: f64,
    /// Every channel, by topic.
    pub channels: BTreeMap<String, ChannelReport>,
}

/// The address of the run's live view, from its `viewer.json`.
pub fn run_address(run: &RunArg) -> anyhow::Result<String> {
    let dir = crate::run::run_dir(run.run.as_deref(), &run.runs)?;
    let path = dir.join("viewer.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "reading {} (was the set started with dualcam up --view?)",
            path.display()
        )
    })?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    v["address"]
        .as_str()
        .map(str::to_string)
        .with_context(|| format!("{}: no address", path.display()))
}

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

/// A connected client.
pub struct Client {
    ws: Ws,
    report: ProbeReport,
    by_sub: BTreeMap<u32, String>,
    /// After [`Client::subscribe_all`]: channels advertised later are subscribed as they come
    /// (the viewer creates a channel with its first message).
    subscribed: bool,
}

impl Client {
    /// Connects to `addr` and reads the server's greeting and its channels (waits up to
    /// `timeout` for them).
    pub fn connect(addr: &str, timeout: Duration) -> anyhow::Result<Self> {
        let mut req = format!("ws://{addr}")
            .into_client_request()
            .with_context(|| format!("{addr}: not a host:port"))?;
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1"),
        );
        let (ws, resp) = tungstenite::connect(req).with_context(|| {
            format!("connecting to the live view at ws://{addr} (is dualcam up --view running?)")
        })?;
        let subprotocol = resp
            .headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string();
        if let MaybeTlsStream::Plain(s) = ws.get_ref() {
            s.set_read_timeout(Some(Duration::from_millis(100)))?;
        }
        let mut c = Self {
            ws,
            report: ProbeReport {
                address: addr.to_string(),
                subprotocol,
                ..ProbeReport::default()
            },
            by_sub: BTreeMap::new(),
            subscribed: false,
        };
        // the greeting and the channels come at once; wait for them
        let start = Instant::now();
        while (c.report.server.is_empty() || c.report.channels.is_empty())
            && start.elapsed() < timeout
        {
            c.step()?;
        }
        if c.report.channels.is_empty() {
            bail!(
                "ws://{addr} advertised no channel within {:.0} s",
                timeout.as_secs_f64()
            );
        }
        Ok(c)
    }

    /// Subscribes to every channel advertised so far, and from now on to each one
    /// advertised later.
    pub fn subscribe_all(&mut self) -> anyhow::Result<()> {
        self.subscribed = true;
        let channels: Vec<(String, u64)> = self
            .report
            .channels
            .iter()
            .map(|(t, c)| (t.clone(), c.id))
            .collect();
        self.subscribe(&channels)
    }

    fn subscribe(&mut self, channels: &[(String, u64)]) -> anyhow::Result<()> {
        if channels.is_empty() {
            return Ok(());
        }
        let mut subs = Vec::new();
        for (topic, id) in channels {
            let sub = self.by_sub.len() as u32 + 1;
            self.by_sub.insert(sub, topic.clone());
            subs.push(serde_json::json!({"id": sub, "channelId": id}));
        }
        let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs});
        self.ws
            .send(Message::text(msg.to_string()))
            .context("sending the subscription")?;
        Ok(())
    }

    /// Reads for `d`, counting what comes.
    pub fn count_for(&mut self, d: Duration) -> anyhow::Result<()> {
        for c in self.report.channels.values_mut() {
            c.messages = 0;
            c.bytes = 0;
            c.undecodable = 0;
        }
        let start = Instant::now();
        while start.elapsed() < d {
            self.step()?;
        }
        let secs = start.elapsed().as_secs_f64();
        self.report.seconds = secs;
        for c in self.report.channels.values_mut() {
            c.hz = c.messages as f64 / secs;
        }
        Ok(())
    }

    /// The report so far.
    pub fn report(&self) -> &ProbeReport {
        &self.report
    }

    /// Closes the connection politely.
    pub fn close(mut self) {
        let _ = self.ws.close(None);
        let _ = self.ws.flush();
    }

    /// Reads one message, or returns after the read timeout.
    fn step(&mut self) -> anyhow::Result<()> {
        let m = match self.ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(());
            }
            Err(e) => bail!("the live view at {} closed: {e}", self.report.address),
        };
        match m {
            Message::Text(t) => self.on_text(t.as_str()),
            Message::Binary(b) => {
                self.on_binary(&b);
                Ok(())
            }
            _ => Ok(()),
        }
    }

    fn on_text(&mut self, t: &str) -> anyhow::Result<()> {
        let v: serde_json::Value =
            serde_json::from_str(t).with_context(|| format!("the server sent {t:?}"))?;
        match v["op"].as_str() {
            Some("serverInfo") => {
                self.report.server = v["name"].as_str().unwrap_or("(unnamed)").to_string();
            }
            Some("advertise") => {
                let mut new = Vec::new();
                for ch in v["channels"].as_array().into_iter().flatten() {
                    let s = |k: &str| ch[k].as_str().unwrap_or("").to_string();
                    let topic = s("topic");
                    self.report.channels.insert(
                        topic.clone(),
                        ChannelReport {
                            id: ch["id"].as_u64().unwrap_or(0),
                            topic,
                            encoding: s("encoding"),
                            schema_name: s("schemaName"),
                            schema_encoding: s("schemaEncoding"),
                            schema_bytes: s("schema").len(),
                            ..ChannelReport::default()
                        },
                    );
                    new.push((topic_of(ch), ch["id"].as_u64().unwrap_or(0)));
                }
                if self.subscribed {
                    self.subscribe(&new)?;
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn on_binary(&mut self, b: &[u8]) {
        // opcode 1: message data
        if b.len() < 13 || b[0] != 1 {
            return;
        }
        let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
        let data = &b[13..];
        let Some(topic) = self.by_sub.get(&sub) else {
            return;
        };
        let Some(c) = self.report.channels.get_mut(topic) else {
            return;
        };
        c.messages += 1;
        c.bytes += data.len() as u64;
        let ok = match (c.encoding.as_str(), c.schema_name.as_str()) {
            ("json", _) => serde_json::from_slice::<serde_json::Value>(data).is_ok(),
            ("protobuf", "foxglove.RawImage") => match foxglove::messages::RawImage::decode(data) {
                Ok(img) => {
                    let complete =
                        img.data.len() as u64 == u64::from(img.step) * u64::from(img.height);
                    c.image = Some(format!("{}x{} {}", img.width, img.height, img.encoding));
                    complete
                }
                Err(_) => false,
            },
            ("protobuf", "foxglove.ImageAnnotations") => {
                foxglove::messages::ImageAnnotations::decode(data).is_ok()
            }
            ("protobuf", "foxglove.FrameTransform") => {
                foxglove::messages::FrameTransform::decode(data).is_ok()
            }
            _ => true,
        };
        if !ok {
            c.undecodable += 1;
        }
    }
}

fn topic_of(ch: &serde_json::Value) -> String {
    ch["topic"].as_str().unwrap_or("").to_string()
}

/// The run directory's `viewer.json` appears once the viewer serves; waits up to `timeout`.
pub fn wait_for_address(dir: &std::path::Path, timeout: Duration) -> anyhow::Result<String> {
    let start = Instant::now();
    let run = RunArg {
        run: Some(PathBuf::from(dir)),
        runs: PathBuf::from("runs"),
    };
    loop {
        match run_address(&run) {
            Ok(a) => return Ok(a),
            Err(e) if start.elapsed() > timeout => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}
