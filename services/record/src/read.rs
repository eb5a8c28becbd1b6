//! Reading a recording back: its messages in file order, its attachments and metadata, and,
//! for a truncated or damaged file, everything before the damage with what went wrong.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use foxglove::Decode;
use mcap::read::Options;
use serde::de::DeserializeOwned;

use crate::policy::TopicCount;
use crate::topics;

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
    pub fn decode<T: DeserializeOwned>(&self) -> Result<T, String> {
        serde_json::from_slice(&self.data).map_err(|e| e.to_string())
    }

    /// The image of a `foxglove.RawImage` channel.
    pub fn raw_image(&self) -> Result<foxglove::messages::RawImage, String> {
        foxglove::messages::RawImage::decode(&self.data[..]).map_err(|e| e.to_string())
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
    /// Whether the file ends with its footer and magic (a finished recording).
    pub finished: bool,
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
    pub fn visit(&self, mut f: impl FnMut(Message)) -> Scan {
        let (end, broken) = sound_prefix(&self.bytes);
        let finished = broken.is_none() && self.finished();
        let bytes = &self.bytes[..end];
        let mut scan = Scan {
            finished,
            ..Scan::default()
        };
        let mut n = 0u64;
        if let Err(e) = messages(bytes, !finished, |m| {
            f(m);
            n += 1;
        }) {
            scan.damage = Some(format!("after {n} messages: {e}"));
        }
        if let Some(b) = broken {
            scan.damage = Some(format!("after {n} messages: {b}"));
        } else if scan.damage.is_none() && !finished {
            scan.damage = Some(format!(
                "the file ends without its footer after {n} messages (the recorder did not finish it)"
            ));
        }
        scan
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

/// Calls `f` on every message of the MCAP bytes in file order. The sans-io reader of the
/// `mcap` crate, with a record-length limit (its message iterator has none, and a damaged
/// length inside a chunk would make it allocate what the length says) and chunk CRCs
/// checked (a damaged chunk is an error, not data).
fn messages(bytes: &[u8], unfinished: bool, mut f: impl FnMut(Message)) -> Result<(), String> {
    use mcap::records::Record;
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let limit = bytes.len().min(MAX_CHUNK_BYTES as usize);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(limit)
            .with_skip_end_magic(unfinished)
            .with_validate_chunk_crcs(true),
    );
    let mut rest = bytes;
    let mut schemas: std::collections::HashMap<u16, String> = Default::default();
    let mut channels: std::collections::HashMap<u16, (String, u16)> = Default::default();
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
                    Record::Schema { header, .. } => {
                        schemas.insert(header.id, header.name);
                    }
                    Record::Channel(c) => {
                        channels.insert(c.id, (c.topic, c.schema_id));
                    }
                    Record::Message { header, data } => {
                        let (topic, sid) =
                            channels.get(&header.channel_id).cloned().ok_or_else(|| {
                                format!(
                                    "a message on channel {} that was never declared",
                                    header.channel_id
                                )
                            })?;
                        f(Message {
                            channel: topic,
                            schema: schemas.get(&sid).cloned().unwrap_or_default(),
                            sequence: header.sequence,
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data: data.into_owned(),
                        });
                    }
                    _ => {}
                }
            }
        }
    }
    Ok(())
}

/// The largest chunk a reader decompresses (a damaged size field must not make it try to
/// allocate exabytes): 1 GiB, far above any chunk a recorder writes (a few MB).
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// The length of the prefix of an MCAP file whose top-level records are whole and whose
/// chunks declare a sane size, and, when that is not the whole file, what is wrong at its
/// end. The record framing (opcode, u64 length, body) is walked without trusting a length.
pub fn sound_prefix(bytes: &[u8]) -> (usize, Option<String>) {
    const CHUNK: u8 = 0x06;
    const DATA_END: u8 = 0x0F;
    let magic = mcap::MAGIC.len();
    if bytes.len() < magic {
        return (bytes.len(), Some("shorter than the MCAP magic".into()));
    }
    let mut at = magic;
    while at < bytes.len() {
        let Some(head) = bytes.get(at..at + 9) else {
            // a few bytes of a record header: the file was cut here (or this is the end
            // magic, which is not a record)
            return if bytes.len() - at == magic && bytes[at..] == *mcap::MAGIC {
                (bytes.len(), None)
            } else {
                (at, Some(format!("a record cut short at byte {at}")))
            };
        };
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
        let body = at as u64 + 9;
        if len > bytes.len() as u64 - body {
            return (
                at,
                Some(format!(
                    "a record at byte {at} claims {len} bytes; {} remain (the file is cut or damaged there)",
                    bytes.len() as u64 - body
                )),
            );
        }
        if op == CHUNK {
            let b = &bytes[body as usize..(body + len) as usize];
            let size = b
                .get(16..24)
                .map(|x| u64::from_le_bytes(x.try_into().unwrap_or_default()));
            match size {
                Some(n) if n <= MAX_CHUNK_BYTES => {}
                Some(n) => {
                    return (
                        at,
                        Some(format!(
                            "the chunk at byte {at} claims {n} bytes uncompressed (damaged: at most {MAX_CHUNK_BYTES})"
                        )),
                    );
                }
                None => return (at, Some(format!("the chunk at byte {at} is too short"))),
            }
        }
        at = (body + len) as usize;
        if op == DATA_END {
            // the summary follows: whole records too, but nothing more to guard
            return (bytes.len(), None);
        }
    }
    (bytes.len(), None)
}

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
    /// Seq numbers missing (channels of seq-counted topics, from the MCAP sequence).
    pub seq_missing: u64,
}

/// Per-channel figures of a list of messages.
pub fn channel_stats(messages: &[Message]) -> BTreeMap<String, ChannelStats> {
    let mut out: BTreeMap<String, ChannelStats> = BTreeMap::new();
    let mut last_seq: BTreeMap<String, u32> = BTreeMap::new();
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
        let counted = m
            .topic()
            .and_then(topics::info)
            .is_some_and(|i| i.seq_counted);
        if counted
            && let Some(prev) = last_seq.insert(m.channel.clone(), m.sequence)
            && m.sequence > prev
        {
            s.seq_missing += u64::from(m.sequence - prev - 1);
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

    #[test]
    fn a_damaged_chunk_size_or_record_length_ends_the_sound_prefix() {
        let mut f = mcap::MAGIC.to_vec();
        let record = |op: u8, body: &[u8]| {
            let mut r = vec![op];
            r.extend((body.len() as u64).to_le_bytes());
            r.extend(body);
            r
        };
        let chunk = |size: u64| {
            let mut b = vec![0u8; 16];
            b.extend(size.to_le_bytes());
            b.extend([0u8; 4 + 4 + 8]);
            record(0x06, &b)
        };
        f.extend(record(0x01, b"header"));
        let good_end = f.len() + chunk(100).len();
        f.extend(chunk(100));
        let whole = f.clone();
        assert_eq!(sound_prefix(&whole), (whole.len(), None));
        let mut bad = whole.clone();
        bad.extend(chunk(u64::MAX / 2));
        let (end, why) = sound_prefix(&bad);
        assert_eq!(end, good_end);
        assert!(why.unwrap().contains("uncompressed"));
        let mut cut = whole.clone();
        cut.extend(record(0x05, &[7u8; 40]));
        cut.truncate(cut.len() - 10);
        let (end, why) = sound_prefix(&cut);
        assert_eq!(end, good_end);
        assert!(why.unwrap().contains("claims 40 bytes"));
        // a finished file's end magic is no damage
        let mut fin = whole.clone();
        fin.extend(mcap::MAGIC);
        assert_eq!(sound_prefix(&fin).1, None);
        // arbitrary bytes never panic
        for n in 0..64 {
            let junk: Vec<u8> = (0..n * 7).map(|i| (i * 31 + n) as u8).collect();
            let _ = sound_prefix(&junk);
        }
    }

    /// A small finished recording: a few poses and frames.
    fn small_recording() -> Vec<u8> {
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
        for seq in 1..=20u64 {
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
}
