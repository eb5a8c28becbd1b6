//! Reading a recording back: its messages in file order, its attachments and metadata, and,
//! for a truncated or damaged file, everything before the damage with what went wrong.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use foxglove::Decode;
use mcap::read::Options;
use serde::de::DeserializeOwned;

use crate::policy::TopicCount;
use crate::topics;
use dualcam_ipc::{Heartbeat, names};

/// Failures of reading, each naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file cannot be read at all.
    #[error("{path}: {detail}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// Not an MCAP file.
    #[error(
        "{path}: not an MCAP recording (it does not begin with the MCAP magic); give a file dualcam up --record wrote"
    )]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// A message does not decode as its schema says.
    #[error("{path}: message {index} on {channel}: {detail}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Its channel.
        channel: String,
        /// Its position among the file's messages.
        index: u64,
        /// Why.
        detail: String,
    },
}

/// One message as read.
#[derive(Debug, Clone)]
pub struct Message {
    /// Its MCAP channel (`/pose`).
    pub channel: String,
    /// The channel's schema name.
    pub schema: String,
    /// The MCAP sequence.
    pub sequence: u32,
    /// Receipt, realtime ns.
    pub log_time: u64,
    /// Publication, realtime ns.
    pub publish_time: u64,
    /// The bytes.
    pub data: Vec<u8>,
}

impl Message {
    /// The exact message of a JSON channel, decoded.
    pub fn decode<T: DeserializeOwned>(&self) -> Result<T, serde_json::Error> {
        serde_json::from_slice(&self.data)
    }

    /// The image of a `foxglove.RawImage` channel.
    pub fn raw_image(
        &self,
    ) -> Result<foxglove::messages::RawImage, <foxglove::messages::RawImage as Decode>::Error> {
        foxglove::messages::RawImage::decode(&self.data[..])
    }

    /// The dualcam topic of an exact channel.
    pub fn topic(&self) -> Option<&'static str> {
        topics::topic_of_channel(&self.channel)
    }
}

/// A recording in memory.
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    bytes: Vec<u8>,
}

/// What a scan of the file found.
#[derive(Debug, Clone, Default)]
pub struct Scan {
    /// The messages, in file order.
    pub messages: Vec<Message>,
    /// Where reading stopped early, and why (a truncated or damaged file).
    pub damage: Option<String>,
    /// Whether the file ends with its footer and magic (a finished recording) and every
    /// part of it was read.
    pub finished: bool,
    /// The damaged parts skipped, in file order.
    pub skipped: Vec<Skipped>,
}

impl Recording {
    /// Reads `path`.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|e| ReadError::Io {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(ReadError::NotMcap {
                path: path.to_path_buf(),
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    /// The file's size, bytes.
    pub fn len(&self) -> u64 {
        self.bytes.len() as u64
    }

    /// Whether the file is empty (never, for an opened recording: it has the magic).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Whether the file ends as a finished recording does (summary, footer, magic).
    pub fn finished(&self) -> bool {
        self.bytes.ends_with(mcap::MAGIC) && mcap::read::footer(&self.bytes).is_ok()
    }

    /// Every readable message, in file order; a damaged file gives those before the
    /// damage and says what it was.
    pub fn scan(&self) -> Scan {
        let mut messages = Vec::new();
        let mut scan = self.visit(|m| messages.push(m));
        scan.messages = messages;
        scan
    }

    /// Calls `f` on every readable message in file order without keeping them (a long
    /// recording's images need not all be in memory); the scan returned has no messages.
    /// MCAP's chunks are independent: a damaged one (CRC, compression, a record's length)
    /// is skipped and said, and reading goes on with the next; where the records' framing
    /// itself is broken, reading resumes at the next sound chunk.
    pub fn visit(&self, mut f: impl FnMut(Message)) -> Scan {
        let finished = self.finished();
        let mut scan = Scan {
            finished,
            ..Scan::default()
        };
        let mut n = 0u64;
        let mut dec = Decoder::new(&self.bytes);
        let skipped = walk(&self.bytes, &mut dec, |m| {
            f(m);
            n += 1;
        });
        scan.skipped = skipped;
        if !scan.skipped.is_empty() {
            let lost: u64 = scan.skipped.iter().map(|d| d.bytes).sum();
            let first: Vec<String> = scan.skipped.iter().take(3).map(|d| d.to_string()).collect();
            scan.damage = Some(format!(
                "{} damaged part(s) skipped ({lost} bytes; {}{}); {n} messages read",
                scan.skipped.len(),
                first.join("; "),
                if scan.skipped.len() > 3 { "; …" } else { "" }
            ));
            scan.finished = false;
        } else if !finished {
            scan.damage = Some(format!(
                "the file ends without its footer after {n} messages (the recorder did not finish it)"
            ));
        }
        if dec.undeclared > 0 {
            let said = format!(
                "{} message(s) on channels declared only in a damaged part were left out",
                dec.undeclared
            );
            scan.damage = Some(match scan.damage.take() {
                Some(d) => format!("{d}; {said}"),
                None => said,
            });
        }
        scan
    }

    /// Writes every message of every intact part of this recording, with its schemas,
    /// channels, attachments and metadata, into a new finished file `out` (which must not
    /// exist), as `mcap recover` does; the scan says what was skipped.
    pub fn recover(&self, out: &Path) -> Result<Scan, ReadError> {
        let io = |e: &dyn std::fmt::Display| ReadError::Io {
            path: out.to_path_buf(),
            detail: e.to_string(),
        };
        let file = std::fs::File::options()
            .write(true)
            .create_new(true)
            .open(out)
            .map_err(|e| io(&e))?;
        let mut w = mcap::WriteOptions::new()
            .profile("dualcam")
            .library(format!("dualcam {} (recovered)", env!("CARGO_PKG_VERSION")))
            .create(std::io::BufWriter::new(file))
            .map_err(|e| io(&e))?;
        let mut dec = Decoder::new(&self.bytes);
        // the recording's own channel ids, mapped to the new file's
        let mut ids: std::collections::HashMap<u16, u16> = Default::default();
        let mut failed: Option<mcap::McapError> = None;
        let mut n = 0u64;
        let skipped = walk_raw(&self.bytes, &mut dec, |dec, m| {
            if failed.is_some() {
                return;
            }
            let r = (|| -> mcap::McapResult<()> {
                let id = match ids.get(&m.channel_id) {
                    Some(id) => *id,
                    None => {
                        let Some(c) = dec.channels.get(&m.channel_id) else {
                            return Ok(());
                        };
                        let schema = match dec.schemas.get(&c.schema_id) {
                            Some(s) => w.add_schema(&s.name, &s.encoding, &s.data)?,
                            None => 0,
                        };
                        let id =
                            w.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?;
                        ids.insert(m.channel_id, id);
                        id
                    }
                };
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: id,
                        sequence: m.sequence,
                        log_time: m.log_time,
                        publish_time: m.publish_time,
                    },
                    &m.data,
                )
            })();
            match r {
                Ok(()) => n += 1,
                Err(e) => failed = Some(e),
            }
        });
        if let Some(e) = failed {
            return Err(io(&e));
        }
        let extras = self.extras();
        for (name, data) in &extras.attachments {
            w.attach(&mcap::Attachment {
                log_time: 0,
                create_time: 0,
                name: name.clone(),
                media_type: "application/octet-stream".into(),
                data: std::borrow::Cow::Borrowed(data),
            })
            .map_err(|e| io(&e))?;
        }
        for (name, metadata) in &extras.metadata {
            w.write_metadata(&mcap::records::Metadata {
                name: name.clone(),
                metadata: metadata.clone(),
            })
            .map_err(|e| io(&e))?;
        }
        w.finish().map_err(|e| io(&e))?;
        Ok(Scan {
            messages: Vec::new(),
            damage: (!skipped.is_empty()).then(|| {
                format!(
                    "{} damaged part(s) skipped; {n} messages recovered",
                    skipped.len()
                )
            }),
            finished: true,
            skipped,
        })
    }

    /// The attachments (name, bytes) and metadata records (name, map), as far as readable.
    pub fn extras(&self) -> Extras {
        let mut x = Extras::default();
        let Ok(reader) =
            mcap::read::LinearReader::new_with_options(&self.bytes, Options::IgnoreEndMagic.into())
        else {
            return x;
        };
        for r in reader {
            match r {
                Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                    x.attachments.push((header.name, data.into_owned()));
                }
                Ok(mcap::records::Record::Metadata(m)) => {
                    x.metadata.push((m.name, m.metadata));
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
        x
    }
}

/// A part of a recording that could not be read and was skipped.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// Its first byte in the file.
    pub at: u64,
    /// Its length (to where reading resumed).
    pub bytes: u64,
    /// Why.
    pub why: String,
}

impl std::fmt::Display for Skipped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "bytes {}..{}: {}",
            self.at,
            self.at + self.bytes,
            self.why
        )
    }
}

struct SchemaRec {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

struct ChannelRec {
    topic: String,
    schema_id: u16,
    message_encoding: String,
    metadata: BTreeMap<String, String>,
}

/// A message as the file holds it (its channel by id).
struct RawMessage {
    channel_id: u16,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// The schemas and channels known so far (from the summary of a finished file first, so
/// that a channel declared in a damaged chunk is still known after it), and the reading of
/// one top-level record at a time.
struct Decoder {
    schemas: std::collections::HashMap<u16, SchemaRec>,
    channels: std::collections::HashMap<u16, ChannelRec>,
    /// Messages on a channel never declared in a readable part.
    undeclared: u64,
}

impl Decoder {
    fn new(bytes: &[u8]) -> Self {
        let mut d = Self {
            schemas: Default::default(),
            channels: Default::default(),
            undeclared: 0,
        };
        if let Ok(Some(summary)) = mcap::read::Summary::read(bytes) {
            for (id, s) in &summary.schemas {
                d.schemas.insert(
                    *id,
                    SchemaRec {
                        name: s.name.clone(),
                        encoding: s.encoding.clone(),
                        data: s.data.to_vec(),
                    },
                );
            }
            for (id, c) in &summary.channels {
                d.channels.insert(
                    *id,
                    ChannelRec {
                        topic: c.topic.clone(),
                        schema_id: c.schema.as_ref().map_or(0, |s| s.id),
                        message_encoding: c.message_encoding.clone(),
                        metadata: c.metadata.clone(),
                    },
                );
            }
        }
        d
    }

    /// The messages of one whole top-level record (`record`: opcode, length, body): all of
    /// them, or an error and none (a chunk is taken whole or not at all). The sans-io reader
    /// of the `mcap` crate, with a record-length limit (a damaged length inside a chunk must
    /// not make it allocate what the length says) and the chunk's CRC checked.
    fn record(&mut self, record: &[u8]) -> Result<Vec<RawMessage>, String> {
        use mcap::records::Record;
        use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
        // no record inside is longer than the chunk's declared size (checked sane by
        // `framed`), nor a top-level one than itself
        let limit = match record.first() {
            Some(0x06) => record
                .get(9 + 16..9 + 24)
                .map_or(0, |x| u64::from_le_bytes(x.try_into().unwrap_or_default()))
                .min(MAX_CHUNK_BYTES) as usize,
            _ => record.len(),
        };
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_record_length_limit(limit)
                .with_skip_start_magic(true)
                .with_skip_end_magic(true)
                .with_validate_chunk_crcs(true),
        );
        let mut rest = record;
        let mut out = Vec::new();
        let (mut schemas, mut channels) = (Vec::new(), Vec::new());
        while let Some(event) = reader.next_event() {
            match event.map_err(|e| e.to_string())? {
                LinearReadEvent::ReadRequest(need) => {
                    let len = need.min(rest.len());
                    reader.insert(len).copy_from_slice(&rest[..len]);
                    reader.notify_read(len);
                    rest = &rest[len..];
                }
                LinearReadEvent::Record { data, opcode } => {
                    match mcap::parse_record(opcode, data).map_err(|e| e.to_string())? {
                        Record::Schema { header, data } => schemas.push((
                            header.id,
                            SchemaRec {
                                name: header.name,
                                encoding: header.encoding,
                                data: data.into_owned(),
                            },
                        )),
                        Record::Channel(c) => channels.push((
                            c.id,
                            ChannelRec {
                                topic: c.topic,
                                schema_id: c.schema_id,
                                message_encoding: c.message_encoding,
                                metadata: c.metadata,
                            },
                        )),
                        Record::Message { header, data } => out.push(RawMessage {
                            channel_id: header.channel_id,
                            sequence: header.sequence,
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data: data.into_owned(),
                        }),
                        _ => {}
                    }
                }
            }
        }
        // declarations count only from a record read whole
        self.schemas.extend(schemas);
        self.channels.extend(channels);
        Ok(out)
    }

    fn message(&mut self, m: RawMessage) -> Option<Message> {
        let Some(c) = self.channels.get(&m.channel_id) else {
            self.undeclared += 1;
            return None;
        };
        Some(Message {
            channel: c.topic.clone(),
            schema: self
                .schemas
                .get(&c.schema_id)
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: m.data,
        })
    }
}

/// Walks the file's data section record by record, calling `f` on each message of each
/// readable record; gives the parts skipped.
fn walk(bytes: &[u8], dec: &mut Decoder, mut f: impl FnMut(Message)) -> Vec<Skipped> {
    walk_raw(bytes, dec, |dec, m| {
        if let Some(m) = dec.message(m) {
            f(m);
        }
    })
}

fn walk_raw(
    bytes: &[u8],
    dec: &mut Decoder,
    mut f: impl FnMut(&mut Decoder, RawMessage),
) -> Vec<Skipped> {
    const DATA_END: u8 = 0x0F;
    const FOOTER: u8 = 0x02;
    let mut skipped = Vec::new();
    let mut at = mcap::MAGIC.len().min(bytes.len());
    while at < bytes.len() {
        let (op, end) = match framed(bytes, at) {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(why) => {
                let next = resync(bytes, at + 1);
                let to = next.unwrap_or(bytes.len());
                skipped.push(Skipped {
                    at: at as u64,
                    bytes: (to - at) as u64,
                    why: match next {
                        Some(n) => format!("{why}; read on from the chunk at byte {n}"),
                        None => format!("{why}; no sound chunk after it"),
                    },
                });
                at = to;
                continue;
            }
        };
        if op == DATA_END || op == FOOTER {
            break;
        }
        match dec.record(&bytes[at..end]) {
            Ok(msgs) => {
                for m in msgs {
                    f(dec, m);
                }
            }
            Err(why) => skipped.push(Skipped {
                at: at as u64,
                bytes: (end - at) as u64,
                why: format!("{} record: {why}", op_name(op)),
            }),
        }
        at = end;
    }
    skipped
}

fn op_name(op: u8) -> &'static str {
    match op {
        0x03 => "a schema",
        0x04 => "a channel",
        0x05 => "a message",
        0x06 => "a chunk",
        0x09 => "an attachment",
        0x0C => "a metadata",
        _ => "a",
    }
}

/// The record at `at`: its opcode and end, `None` at the end magic, or why its framing is
/// not sound (cut short, a length past the end, a chunk of an absurd size).
fn framed(bytes: &[u8], at: usize) -> Result<Option<(u8, usize)>, String> {
    const CHUNK: u8 = 0x06;
    let Some(head) = bytes.get(at..at + 9) else {
        return if bytes[at..] == *mcap::MAGIC {
            Ok(None)
        } else {
            Err(format!("a record cut short at byte {at}"))
        };
    };
    let op = head[0];
    let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
    let body = at as u64 + 9;
    if len > bytes.len() as u64 - body {
        return Err(format!(
            "a record at byte {at} claims {len} bytes; {} remain",
            bytes.len() as u64 - body
        ));
    }
    let end = (body + len) as usize;
    if op == CHUNK && !chunk_sound(&bytes[body as usize..end]) {
        return Err(format!("the chunk at byte {at} has a damaged header"));
    }
    if op == 0 || op > 0x0F {
        return Err(format!("no MCAP record at byte {at} (opcode {op:#04x})"));
    }
    Ok(Some((op, end)))
}

/// Whether a chunk's body is laid out as the format says: times in order, a sane size, a
/// known compression, the records' length filling the rest.
fn chunk_sound(b: &[u8]) -> bool {
    let u64_at = |i: usize| {
        b.get(i..i + 8)
            .map(|x| u64::from_le_bytes(x.try_into().unwrap_or_default()))
    };
    let (Some(start), Some(end), Some(size)) = (u64_at(0), u64_at(8), u64_at(16)) else {
        return false;
    };
    let Some(clen) = b
        .get(28..32)
        .map(|x| u32::from_le_bytes(x.try_into().unwrap_or_default()) as usize)
    else {
        return false;
    };
    if start > end || size > MAX_CHUNK_BYTES || clen > 8 {
        return false;
    }
    let Some(compression) = b.get(32..32 + clen) else {
        return false;
    };
    if !matches!(compression, b"" | b"zstd" | b"lz4") {
        return false;
    }
    u64_at(32 + clen).is_some_and(|records| records == (b.len() - (40 + clen)) as u64)
}

/// The first byte at or after `from` where a sound chunk record begins.
fn resync(bytes: &[u8], from: usize) -> Option<usize> {
    (from..bytes.len().saturating_sub(9))
        .find(|&p| bytes[p] == 0x06 && matches!(framed(bytes, p), Ok(Some((0x06, _)))))
}

/// The largest chunk a reader decompresses (a damaged size field must not make it try to
/// allocate exabytes): 1 GiB, far above any chunk a recorder writes (a few MB).
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// A recording's attachments and metadata.
#[derive(Debug, Clone, Default)]
pub struct Extras {
    /// (name, bytes).
    pub attachments: Vec<(String, Vec<u8>)>,
    /// (name, map).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
}

impl Extras {
    /// The metadata record `name`.
    pub fn meta(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }

    /// The attachment `name`.
    pub fn attachment(&self, name: &str) -> Option<&[u8]> {
        self.attachments
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, d)| d.as_slice())
    }

    /// The recorder's per-topic counts, from its summary metadata (a finished file).
    pub fn recorder_counts(&self) -> Option<BTreeMap<String, TopicCount>> {
        #[derive(serde::Deserialize)]
        struct S {
            topics: BTreeMap<String, TopicCount>,
        }
        let json = self.meta("dualcam.recorder.summary")?.get("json")?;
        serde_json::from_str::<S>(json).ok().map(|s| s.topics)
    }
}

/// One channel's figures.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ChannelStats {
    /// Its schema.
    pub schema: String,
    /// Messages.
    pub count: u64,
    /// First and last receipt, realtime ns.
    pub first_ns: u64,
    /// Last receipt.
    pub last_ns: u64,
    /// Messages per second over its span.
    pub rate_hz: f64,
    /// Longest time between two messages, s.
    pub max_gap_s: f64,
    /// Seq numbers missing (channels of seq-counted topics, from the MCAP sequence;
    /// heartbeats per process, from their decoded seq).
    pub seq_missing: u64,
}

/// Per-channel figures of a list of messages.
pub fn channel_stats(messages: &[Message]) -> BTreeMap<String, ChannelStats> {
    let mut out: BTreeMap<String, ChannelStats> = BTreeMap::new();
    let mut last_seq: BTreeMap<String, u64> = BTreeMap::new();
    for m in messages {
        let s = out.entry(m.channel.clone()).or_default();
        if s.count == 0 {
            s.schema = m.schema.clone();
            s.first_ns = m.log_time;
        } else {
            let gap = m.log_time.saturating_sub(s.last_ns) as f64 * 1e-9;
            s.max_gap_s = s.max_gap_s.max(gap);
        }
        s.last_ns = s.last_ns.max(m.log_time);
        s.count += 1;
        let topic = m.topic();
        // the channel's one publisher counts its seq; heartbeats are counted by each process
        let counted = if topic == Some(names::HEARTBEAT) {
            m.decode::<Heartbeat>().ok().filter(|h| h.seq > 0).map(|h| {
                (
                    format!("{} {}", m.channel, topics::heartbeat_source(&h)),
                    h.seq,
                )
            })
        } else {
            topic
                .and_then(topics::info)
                .filter(|i| i.seq_counted)
                .map(|_| (m.channel.clone(), u64::from(m.sequence)))
        };
        if let Some((key, seq)) = counted
            && let Some(prev) = last_seq.insert(key, seq)
            && seq > prev
        {
            s.seq_missing += seq - prev - 1;
        }
    }
    for s in out.values_mut() {
        let span = s.last_ns.saturating_sub(s.first_ns) as f64 * 1e-9;
        s.rate_hz = if span > 0.0 {
            (s.count - 1) as f64 / span
        } else {
            0.0
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(channel: &str, sequence: u32, t_ms: u64) -> Message {
        Message {
            channel: channel.into(),
            schema: "s".into(),
            sequence,
            log_time: t_ms * 1_000_000,
            publish_time: 0,
            data: Vec::new(),
        }
    }

    /// The top-level records of `bytes`: (opcode, start, end).
    fn records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
        let mut out = Vec::new();
        let mut at = mcap::MAGIC.len();
        while let Ok(Some((op, end))) = framed(bytes, at) {
            out.push((op, at, end));
            at = end;
        }
        out
    }

    fn open(bytes: &[u8]) -> (tempfile::TempDir, Recording) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.mcap");
        std::fs::write(&p, bytes).unwrap();
        let r = Recording::open(&p).unwrap();
        (dir, r)
    }

    /// Poses enough for several chunks (of the writer's 768 KiB).
    const N: u64 = 8000;

    /// A recording of `n` poses in several chunks, the byte ranges of its chunks, and the
    /// messages each holds.
    fn chunked(n: u64) -> (Vec<u8>, Vec<(usize, usize, usize)>) {
        let bytes = recording(n);
        let mut dec = Decoder::new(&bytes);
        let chunks: Vec<(usize, usize, usize)> = records(&bytes)
            .into_iter()
            .filter(|r| r.0 == 0x06)
            .map(|(_, a, e)| (a, e, dec.record(&bytes[a..e]).unwrap().len()))
            .collect();
        assert!(chunks.len() >= 3, "{} chunks", chunks.len());
        (bytes, chunks)
    }

    #[test]
    fn a_damaged_chunk_is_skipped_and_said_and_the_rest_is_read() {
        let (clean, chunks) = chunked(N);
        let (a, e, lost) = chunks[1];
        let mut bytes = clean.clone();
        // 200 bytes flipped in the middle of the second chunk's compressed records
        let mid = (a + e) / 2;
        for b in &mut bytes[mid..mid + 200] {
            *b ^= 0x5A;
        }
        let (_d, r) = open(&bytes);
        let scan = r.scan();
        assert_eq!(scan.skipped.len(), 1, "{:?}", scan.skipped);
        assert_eq!(scan.skipped[0].at, a as u64);
        assert_eq!(scan.skipped[0].bytes, (e - a) as u64);
        assert!(!scan.finished);
        let said = scan.damage.clone().unwrap();
        assert!(
            said.contains(&format!("bytes {a}..{e}")) && said.contains("a chunk record"),
            "{said}"
        );
        assert_eq!(scan.messages.len(), N as usize - lost, "{said}");
        // the messages after the damage are there, the last one included
        let last: dualcam_ipc::PoseEstimate = scan.messages.last().unwrap().decode().unwrap();
        assert_eq!(last.trace.seq, N);
    }

    #[test]
    fn a_broken_record_length_is_skipped_to_the_next_sound_chunk() {
        let (clean, chunks) = chunked(N);
        let (a, _, lost) = chunks[1];
        let mut bytes = clean.clone();
        bytes[a + 1..a + 9].copy_from_slice(&(u64::MAX / 4).to_le_bytes());
        let (_d, r) = open(&bytes);
        let scan = r.scan();
        assert_eq!(scan.skipped.len(), 1, "{:?}", scan.skipped);
        assert_eq!(scan.skipped[0].at, a as u64);
        assert!(
            scan.skipped[0]
                .why
                .contains(&format!("read on from the chunk at byte {}", chunks[2].0)),
            "{:?}",
            scan.skipped
        );
        assert_eq!(scan.messages.len(), N as usize - lost);
        // arbitrary bytes never panic
        for n in 0..64 {
            let junk: Vec<u8> = mcap::MAGIC
                .iter()
                .copied()
                .chain((0..n * 7).map(|i| (i * 31 + n) as u8))
                .collect();
            let mut dec = Decoder::new(&junk);
            let _ = walk(&junk, &mut dec, |_| {});
        }
    }

    #[test]
    fn recover_writes_every_intact_message_into_a_finished_file() {
        let (clean, chunks) = chunked(N);
        let (a, e, lost) = chunks[2];
        let mut bytes = clean.clone();
        for b in &mut bytes[(a + e) / 2..(a + e) / 2 + 200] {
            *b ^= 0xA5;
        }
        let (dir, r) = open(&bytes);
        let out = dir.path().join("fixed.mcap");
        let report = r.recover(&out).unwrap();
        assert_eq!(report.skipped.len(), 1);
        let fixed = Recording::open(&out).unwrap();
        let scan = fixed.scan();
        assert!(scan.finished && scan.damage.is_none(), "{:?}", scan.damage);
        assert_eq!(scan.messages.len(), N as usize - lost);
        let want: Vec<(u32, u64)> = r
            .scan()
            .messages
            .iter()
            .map(|m| (m.sequence, m.log_time))
            .collect();
        let got: Vec<(u32, u64)> = scan
            .messages
            .iter()
            .map(|m| (m.sequence, m.log_time))
            .collect();
        assert_eq!(got, want, "the same messages, in the same order");
        assert_eq!(scan.messages[0].schema, r.scan().messages[0].schema);
        assert_eq!(
            fixed.extras().attachment("manifest.toml"),
            Some(&b"[deployment]"[..])
        );
        assert!(fixed.extras().meta("dualcam.run").is_some());
        // never over an existing file
        assert!(r.recover(&out).is_err());
    }

    /// A small finished recording: a few poses.
    fn small_recording() -> Vec<u8> {
        recording(20)
    }

    /// A finished recording of `n` poses.
    fn recording(n: u64) -> Vec<u8> {
        use crate::topics::Msg;
        use crate::writer::{Clock, FileOptions, McapFile};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut f = McapFile::create(
            &path,
            &FileOptions {
                compress: crate::policy::Compress::Zstd,
                run: Default::default(),
            },
            Clock::now(),
        )
        .unwrap();
        f.attach("manifest.toml", "application/toml", b"[deployment]")
            .unwrap();
        for seq in 1..=n {
            let p = dualcam_ipc::PoseEstimate {
                trace: dualcam_ipc::Trace::new(seq, seq * 1000),
                position: [seq as f64 * 0.1, 0.0, 1.0],
                ..Default::default()
            };
            f.write("pose", seq * 10, Msg::Pose(p)).unwrap();
        }
        f.finish(Default::default()).unwrap();
        std::fs::read(&path).unwrap()
    }

    #[test]
    fn a_small_recording_reads_back_whole() {
        let bytes = small_recording();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.mcap");
        std::fs::write(&p, &bytes).unwrap();
        let r = Recording::open(&p).unwrap();
        let scan = r.scan();
        assert!(scan.finished && scan.damage.is_none(), "{:?}", scan.damage);
        assert_eq!(scan.messages.len(), 20);
        let last: dualcam_ipc::PoseEstimate = scan.messages[19].decode().unwrap();
        assert_eq!(last.position[0].to_bits(), 2.0f64.to_bits());
        assert_eq!(
            r.extras().attachment("manifest.toml"),
            Some(&b"[deployment]"[..])
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]
        /// Whatever bytes a damaged file holds, reading it never panics (nor tries to
        /// allocate what a damaged size says), and a damaged file is never taken for whole.
        #[test]
        fn damaged_files_never_panic(
            flips in proptest::collection::vec((0usize..100_000, proptest::prelude::any::<u8>()), 1..8),
            cut in 0usize..100_000,
        ) {
            let mut bytes = small_recording();
            for (at, v) in flips {
                let i = at % bytes.len();
                bytes[i] ^= v | 1;
            }
            bytes.truncate(cut.max(8).min(bytes.len()));
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("d.mcap");
            std::fs::write(&p, &bytes).unwrap();
            if let Ok(r) = Recording::open(&p) {
                let scan = r.scan();
                proptest::prop_assert!(scan.messages.len() <= 20);
                let _ = r.extras();
                let _ = channel_stats(&scan.messages);
            }
        }
    }

    #[test]
    fn stats_count_rates_gaps_and_missing_seqs() {
        let m = vec![
            msg("/pose", 1, 0),
            msg("/blobs/ground", 1, 0),
            msg("/blobs/ground", 2, 100),
            msg("/blobs/ground", 5, 200),
            msg("/blobs/ground", 6, 600),
            msg("/pose", 9, 600),
        ];
        let s = channel_stats(&m);
        let b = &s["/blobs/ground"];
        assert_eq!(b.count, 4);
        assert_eq!(b.seq_missing, 2);
        assert!((b.rate_hz - 5.0).abs() < 1e-9, "{}", b.rate_hz);
        assert!((b.max_gap_s - 0.4).abs() < 1e-9);
        // poses are not seq-counted: a gap there is no loss
        assert_eq!(s["/pose"].seq_missing, 0);
    }

    #[test]
    fn heartbeats_are_counted_by_the_process_that_beats() {
        let beat = |instance: &str, pid: u32, seq: u64, t_ms: u64| {
            let h = Heartbeat {
                instance: dualcam_ipc::fixed_name(instance),
                pid,
                seq,
                ..Default::default()
            };
            Message {
                data: serde_json::to_vec(&h).unwrap(),
                ..msg("/heartbeat", seq as u32, t_ms)
            }
        };
        // two processes interleave on the one channel: no gap between them; the camera
        // lost its 3rd; the camera restarted (a new pid, from 1): no gap; a recording of
        // before Heartbeat@2 (seq 0) counts nothing
        let m = vec![
            beat("camera@ground", 10, 1, 0),
            beat("tracker@ground", 11, 1, 10),
            beat("camera@ground", 10, 2, 100),
            beat("tracker@ground", 11, 2, 110),
            beat("camera@ground", 10, 4, 300),
            beat("tracker@ground", 11, 3, 310),
            beat("camera@ground", 12, 1, 400),
            beat("camera@ground", 12, 2, 500),
            beat("estimator", 13, 0, 510),
            beat("estimator", 13, 0, 900),
        ];
        assert_eq!(channel_stats(&m)["/heartbeat"].seq_missing, 1);
    }
}
