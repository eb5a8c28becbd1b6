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
        let finished = self.finished();
        // a damaged chunk is found by its CRC, not taken for data
        let opts = if finished {
            Options::ValidateChunkCrcs.into()
        } else {
            Options::IgnoreEndMagic | Options::ValidateChunkCrcs
        };
        let mut scan = Scan {
            finished,
            ..Scan::default()
        };
        let stream = match mcap::MessageStream::new_with_options(&self.bytes, opts) {
            Ok(s) => s,
            Err(e) => {
                scan.damage = Some(e.to_string());
                return scan;
            }
        };
        let mut n = 0u64;
        for m in stream {
            match m {
                Ok(m) => f(Message {
                    channel: m.channel.topic.clone(),
                    schema: m
                        .channel
                        .schema
                        .as_ref()
                        .map_or(String::new(), |s| s.name.clone()),
                    sequence: m.sequence,
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                    data: m.data.into_owned(),
                }),
                Err(e) => {
                    scan.damage = Some(format!("after {n} messages: {e}"));
                    break;
                }
            }
            n += 1;
        }
        if scan.damage.is_none() && !finished {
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
            topics: BTreeMap<String, Counts>,
        }
        #[derive(serde::Deserialize)]
        struct Counts {
            recorded: u64,
            missed: u64,
            queue_full: u64,
            seq_gaps: u64,
            images: u64,
            images_missed: u64,
        }
        let json = self.meta("dualcam.recorder.summary")?.get("json")?;
        let s: S = serde_json::from_str(json).ok()?;
        Some(
            s.topics
                .into_iter()
                .map(|(t, c)| {
                    (
                        t,
                        TopicCount {
                            recorded: c.recorded,
                            missed: c.missed,
                            queue_full: c.queue_full,
                            seq_gaps: c.seq_gaps,
                            images: c.images,
                            images_missed: c.images_missed,
                        },
                    )
                })
                .collect(),
        )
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
        if counted {
            if let Some(prev) = last_seq.insert(m.channel.clone(), m.sequence)
                && m.sequence > prev
            {
                s.seq_missing += u64::from(m.sequence - prev - 1);
            }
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
