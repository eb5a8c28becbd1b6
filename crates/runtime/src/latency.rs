//! Per-stage and end-to-end latency of the loop, from the [`Trace`] stamps, in HdrHistograms.
//!
//! [`Latency`] keeps two sets of histograms: the whole run, and the current interval. At each
//! [`Latency::end_interval`] the interval's histograms are handed to a writer thread that
//! appends them to an HdrHistogram **interval log** (the format of HdrHistogram's
//! `HistogramLogWriter`: one line per histogram, `Tag=<stage>,start,duration,max,<base64 V2
//! deflate>`), so that HdrHistogram's own tools (HistogramLogProcessor, HdrHistogram
//! plotters) read the file. Values are nanoseconds, and so is the max column. The per-frame path only records into
//! preallocated histograms; serialisation and file I/O happen on the writer thread.
//!
//! [`read_log`] merges an interval log back into one histogram per stage.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, SystemTime};

use dualcam_ipc::{Trace, stage};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::interval_log::{
    IntervalLogIterator, IntervalLogWriterBuilder, LogEntry, Tag,
};
use hdrhistogram::serialization::{Deserializer, V2DeflateSerializer};
use serde::{Deserialize, Serialize};

/// The stages, in pipeline order, then end to end; these are the tags of the interval log.
pub const STAGES: [&str; 6] = [
    "capture-publish",
    "publish-tracked",
    "tracked-estimated",
    "estimated-controlled",
    "controlled-transmitted",
    "end-to-end",
];

/// The largest latency recorded (60 s); longer values saturate.
const MAX_NS: u64 = 60_000_000_000;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_NS, 3).expect("constant bounds are valid")
}

/// The latencies of one trace, per stage of [`STAGES`] (`None` where a stamp is missing).
pub fn stages_of(t: &Trace) -> [Option<u64>; 6] {
    [
        stage(t.capture_ns, t.publish_ns),
        stage(t.publish_ns, t.tracked_ns),
        stage(t.tracked_ns, t.estimated_ns),
        stage(t.estimated_ns, t.controlled_ns),
        stage(t.controlled_ns, t.transmitted_ns),
        t.end_to_end_ns(),
    ]
}

/// The writer thread's inbox, handle, and the emptied histogram sets it hands back.
/// Why a latency log could not be written, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum LatencyLogError {
    /// The file could not be created.
    #[error("creating latency log {path}: {source}")]
    Create {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A write failed.
    #[error("writing latency log {path}: {what}")]
    Write { path: String, what: String },
    /// The writer thread could not start.
    #[error("starting the latency log writer: {0}")]
    Thread(#[source] std::io::Error),
    /// The writer thread panicked.
    #[error("the latency log writer panicked")]
    Panicked,
}

type LogWriter = (
    mpsc::Sender<Interval>,
    std::thread::JoinHandle<Result<(), LatencyLogError>>,
    mpsc::Receiver<Vec<Histogram<u64>>>,
);

struct Interval {
    start: Duration,
    length: Duration,
    hists: Vec<Histogram<u64>>,
}

/// Latency histograms of a run, optionally logged per interval.
pub struct Latency {
    total: Vec<Histogram<u64>>,
    interval: Vec<Histogram<u64>>,
    interval_start_ns: u64,
    run_start_ns: u64,
    log: Option<LogWriter>,
    log_path: Option<PathBuf>,
}

impl Latency {
    /// Histograms without a log; `now_ns` is the CLOCK_MONOTONIC start of the run.
    pub fn new(now_ns: u64) -> Self {
        Self {
            total: (0..STAGES.len()).map(|_| histogram()).collect(),
            interval: (0..STAGES.len()).map(|_| histogram()).collect(),
            interval_start_ns: now_ns,
            run_start_ns: now_ns,
            log: None,
            log_path: None,
        }
    }

    /// Histograms with an interval log at `path` (created or truncated).
    pub fn with_log(now_ns: u64, path: &Path, comment: &str) -> Result<Self, LatencyLogError> {
        let mut file = std::fs::File::create(path).map_err(|source| LatencyLogError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let (tx, rx) = mpsc::channel::<Interval>();
        let (back_tx, back_rx) = mpsc::channel::<Vec<Histogram<u64>>>();
        let shown = path.display().to_string();
        let start = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or_default();
        let comment = comment.to_string();
        let thread = std::thread::Builder::new()
            .name("latency-log".into())
            .spawn(move || -> Result<(), LatencyLogError> {
                // the log is bookkeeping: it must never delay the loop it measures
                if let Err(e) = crate::realtime::background_thread() {
                    tracing::warn!("latency log writer keeps its priority: {e}");
                }
                let io = |e: std::io::Error| LatencyLogError::Write {
                    path: shown.clone(),
                    what: e.to_string(),
                };
                let mut ser = V2DeflateSerializer::new();
                let mut buf = Vec::new();
                {
                    let when = SystemTime::UNIX_EPOCH + start;
                    let mut w = IntervalLogWriterBuilder::new()
                        .add_comment(&comment)
                        .add_comment("values in nanoseconds; tags are the loop's stages")
                        .with_start_time(when)
                        .with_base_time(when)
                        .begin_log_with(&mut buf, &mut ser)
                        .map_err(io)?;
                    w.write_comment("\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"")
                        .map_err(io)?;
                }
                file.write_all(&buf).map_err(io)?;
                while let Ok(iv) = rx.recv() {
                    buf.clear();
                    {
                        // a writer per batch: the builder writes no header lines when none
                        // are configured, so batches append cleanly
                        let mut w = IntervalLogWriterBuilder::new()
                            .begin_log_with(&mut buf, &mut ser)
                            .map_err(io)?;
                        for (h, tag) in iv.hists.iter().zip(STAGES) {
                            if h.is_empty() {
                                continue;
                            }
                            w.write_histogram(h, iv.start, iv.length, Tag::new(tag))
                                .map_err(|e| LatencyLogError::Write {
                                    path: shown.clone(),
                                    what: format!("{e:?}"),
                                })?;
                        }
                    }
                    file.write_all(&buf).map_err(io)?;
                    let mut hists = iv.hists;
                    for h in &mut hists {
                        h.reset();
                    }
                    let _ = back_tx.send(hists);
                }
                file.flush().map_err(io)
            })
            .map_err(LatencyLogError::Thread)?;
        let mut l = Self::new(now_ns);
        l.log = Some((tx, thread, back_rx));
        l.log_path = Some(path.to_path_buf());
        Ok(l)
    }

    /// Records every stage of `t` that has both stamps.
    pub fn record(&mut self, t: &Trace) {
        for (i, v) in stages_of(t).into_iter().enumerate() {
            if let Some(v) = v {
                let v = v.clamp(1, MAX_NS);
                self.total[i].saturating_record(v);
                self.interval[i].saturating_record(v);
            }
        }
    }

    /// Closes the current interval at `now_ns`: logs it (when logging) and starts the next.
    ///
    /// The interval's histograms go to the writer whole, and the writer hands back emptied
    /// sets to reuse: closing an interval copies and allocates nothing (a clone of six
    /// histograms was a 1–2 ms burst each second, page faults included, on a core the loop
    /// needed).
    pub fn end_interval(&mut self, now_ns: u64) {
        match &self.log {
            Some((tx, _, back)) if self.interval.iter().any(|h| !h.is_empty()) => {
                let fresh = back
                    .try_recv()
                    .unwrap_or_else(|_| (0..STAGES.len()).map(|_| histogram()).collect());
                let iv = Interval {
                    start: Duration::from_nanos(self.interval_start_ns - self.run_start_ns),
                    length: Duration::from_nanos(now_ns.saturating_sub(self.interval_start_ns)),
                    hists: std::mem::replace(&mut self.interval, fresh),
                };
                let _ = tx.send(iv);
            }
            _ => {
                for h in &mut self.interval {
                    h.reset();
                }
            }
        }
        self.interval_start_ns = now_ns;
    }

    /// The last completed-or-current interval's histogram of a stage (index into [`STAGES`]).
    pub fn interval(&self, i: usize) -> &Histogram<u64> {
        &self.interval[i]
    }

    /// The run's histogram of a stage (index into [`STAGES`]).
    pub fn total(&self, i: usize) -> &Histogram<u64> {
        &self.total[i]
    }

    /// The run's percentiles per stage.
    pub fn summary(&self) -> BTreeMap<String, Percentiles> {
        STAGES
            .iter()
            .zip(&self.total)
            .map(|(s, h)| (s.to_string(), Percentiles::of(h)))
            .collect()
    }

    /// Logs the last interval, waits for the writer and returns the log's path.
    pub fn finish(mut self, now_ns: u64) -> Result<Option<PathBuf>, LatencyLogError> {
        self.end_interval(now_ns);
        if let Some((tx, thread, _)) = self.log.take() {
            drop(tx);
            thread.join().map_err(|_| LatencyLogError::Panicked)??;
        }
        Ok(self.log_path.take())
    }
}

/// Percentiles of a histogram of nanoseconds, in µs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    pub count: u64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl Percentiles {
    /// Reads the percentiles of `h` (ns) in µs; all zero for an empty histogram.
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        Self {
            count: h.len(),
            p50: us(0.5),
            p90: us(0.9),
            p99: us(0.99),
            p999: us(0.999),
            max: h.max() as f64 / 1e3,
        }
    }
}

/// A service's own time per frame, in two parts: **wake** (from the upstream stage's
/// publish stamp to the handler starting on it: the hop, as this process sees it) and
/// **compute** (from the handler's start to its own publish). Reported in the service's
/// summary line, so a run's logs say where each stage's time goes.
#[derive(Debug, Clone)]
pub struct StageTimer {
    wake: Histogram<u64>,
    compute: Histogram<u64>,
}

impl Default for StageTimer {
    fn default() -> Self {
        Self {
            wake: histogram(),
            compute: histogram(),
        }
    }
}

/// What a [`StageTimer`] measured, µs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    pub wake_us: Percentiles,
    pub compute_us: Percentiles,
}

impl StageTimer {
    /// One frame: `upstream_ns` the input's publish stamp (0: unknown, no wake recorded),
    /// `start_ns` when the handler began on it, `end_ns` when its output was published.
    pub fn record(&mut self, upstream_ns: u64, start_ns: u64, end_ns: u64) {
        if upstream_ns != 0 && start_ns >= upstream_ns {
            let _ = self.wake.record((start_ns - upstream_ns).min(MAX_NS));
        }
        if end_ns >= start_ns {
            let _ = self.compute.record((end_ns - start_ns).min(MAX_NS));
        }
    }

    /// The percentiles so far.
    pub fn times(&self) -> StageTimes {
        StageTimes {
            wake_us: Percentiles::of(&self.wake),
            compute_us: Percentiles::of(&self.compute),
        }
    }
}

/// Why an interval log could not be read ([`read_log`]); each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ReadLogError {
    #[error("reading latency log {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("latency log {path}: entry {entry} is not an interval-log line: {detail}")]
    Entry {
        path: String,
        entry: usize,
        detail: String,
    },
    #[error("latency log {path}: histogram of tag {tag} {detail}")]
    Histogram {
        path: String,
        tag: String,
        detail: String,
    },
}

/// Reads an interval log and merges its histograms per tag. Errors name the file and line.
pub fn read_log(path: &Path) -> Result<BTreeMap<String, Histogram<u64>>, ReadLogError> {
    read_log_between(path, f64::NEG_INFINITY, f64::INFINITY)
}

/// [`read_log`] of the intervals that lie wholly between two instants, seconds since the
/// epoch (the log's `StartTime` plus each interval's start).
pub fn read_log_between(
    path: &Path,
    from_unix_s: f64,
    to_unix_s: f64,
) -> Result<BTreeMap<String, Histogram<u64>>, ReadLogError> {
    let shown = || path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ReadLogError::Read {
        path: shown(),
        source,
    })?;
    let mut out: BTreeMap<String, Histogram<u64>> = BTreeMap::new();
    let mut de = Deserializer::new();
    let mut log_start = 0.0;
    for (n, entry) in IntervalLogIterator::new(&bytes).enumerate() {
        let entry = entry.map_err(|e| ReadLogError::Entry {
            path: shown(),
            entry: n + 1,
            detail: format!("{e:?}"),
        })?;
        let iv = match entry {
            LogEntry::StartTime(t) => {
                log_start = t.as_secs_f64();
                continue;
            }
            LogEntry::Interval(iv) => iv,
            _ => continue,
        };
        let begin = log_start + iv.start_timestamp().as_secs_f64();
        if begin < from_unix_s || begin + iv.duration().as_secs_f64() > to_unix_s {
            continue;
        }
        let tag = iv.tag().map_or("untagged", |t| t.as_str()).to_string();
        let bad = |detail: String| ReadLogError::Histogram {
            path: shown(),
            tag: tag.clone(),
            detail,
        };
        let raw =
            base64_decode(iv.encoded_histogram()).ok_or_else(|| bad("is not base64".into()))?;
        let h: Histogram<u64> = de
            .deserialize(&mut raw.as_slice())
            .map_err(|e| bad(format!("does not decode: {e:?}")))?;
        out.entry(tag.clone())
            .or_insert_with(histogram)
            .add(&h)
            .map_err(|e| bad(format!("does not merge: {e:?}")))?;
    }
    Ok(out)
}

/// Standard base64 (with padding) to bytes; `None` on a character outside the alphabet.
fn base64_decode(s: &str) -> Option<Vec<u8>> {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD.decode(s).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(seq: u64, base: u64) -> Trace {
        Trace {
            seq,
            capture_ns: base,
            publish_ns: base + 1_000,
            tracked_ns: base + 3_000,
            estimated_ns: base + 6_000,
            controlled_ns: base + 10_000,
            transmitted_ns: base + 15_000,
        }
    }

    #[test]
    fn stages_are_the_differences_and_missing_stamps_are_skipped() {
        let t = trace(1, 1_000_000);
        let s = stages_of(&t);
        assert_eq!(
            s,
            [
                Some(1_000),
                Some(2_000),
                Some(3_000),
                Some(4_000),
                Some(5_000),
                Some(15_000)
            ]
        );
        let partial = Trace { tracked_ns: 0, ..t };
        let s = stages_of(&partial);
        assert_eq!((s[1], s[2], s[5]), (None, None, Some(15_000)));
    }

    #[test]
    fn the_interval_log_reads_back_with_every_value() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("latency.hlog");
        let mut l = Latency::with_log(1_000, &path, "test run").unwrap();
        for i in 0..100u64 {
            l.record(&trace(i, 1_000_000 + i));
            if i % 30 == 29 {
                l.end_interval(1_000 + (i + 1) * 1_000_000);
            }
        }
        let summary = l.summary();
        assert_eq!(summary["end-to-end"].count, 100);
        assert!((summary["end-to-end"].p50 - 15.0).abs() < 0.1);
        l.finish(200_000_000).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("#[StartTime:") && text.contains("Tag=end-to-end,"),
            "{text}"
        );
        // four intervals (30, 30, 30, 10 records), six tags each
        assert_eq!(text.lines().filter(|l| l.starts_with("Tag=")).count(), 24);
        let back = read_log(&path).unwrap();
        assert_eq!(back.len(), 6);
        assert_eq!(back["end-to-end"].len(), 100);
        assert_eq!(back["publish-tracked"].value_at_quantile(0.5), 2_000);
    }

    #[test]
    fn a_corrupt_log_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.hlog");
        std::fs::write(&path, "Tag=x,0.0,1.0,2.0,!!!notbase64!!!\n").unwrap();
        let e = read_log(&path).unwrap_err();
        assert!(e.to_string().contains("bad.hlog"), "{e}");
        assert!(
            matches!(&e, ReadLogError::Histogram { tag, detail, .. } if tag == "x" && detail == "is not base64"),
            "{e:?}"
        );
        let missing = dir.path().join("none.hlog");
        assert!(matches!(
            read_log(&missing),
            Err(ReadLogError::Read { source, .. }) if source.kind() == std::io::ErrorKind::NotFound
        ));
    }
}
