//! The synthetic five-stage pipeline of `dualcam bench peers`, shared by every runtime it
//! runs on (dualcam's, raw iceoryx2, dora-rs): the message layout, each stage's fixed work,
//! and the files a stage leaves behind.
//!
//! The pipeline is the paper's loop with its work replaced by fixed work (or none):
//!
//! | stage | name    | in                 | out                        | fixed work                  |
//! |-------|---------|--------------------|----------------------------|-----------------------------|
//! | 0     | camera  | trigger (own clock)| frame, 640×480 YUYV, 614 KB| write every pixel           |
//! | 1     | tracker | frame              | blob list, 256 B           | read every pixel            |
//! | 2     | pose    | blob list          | pose, 256 B                | [`POSE_ROUNDS`] of arithmetic |
//! | 3     | control | pose               | command, 256 B             | [`CONTROL_ROUNDS`]          |
//! | 4     | actuate | command            | done (unthrottled only)    | records the stamps          |
//!
//! Every message starts with the same [`Head`]: the trigger instant and, per stage, when it
//! received its input and when it sent its output (CLOCK_MONOTONIC ns, one host). The last
//! stage computes the hops and the end-to-end latency from it, so all three runtimes are
//! measured by the same code at the same points.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Stages in the pipeline.
pub const STAGES: usize = 5;
/// The stages' names, in order.
pub const STAGE_NAMES: [&str; STAGES] = ["camera", "tracker", "pose", "control", "actuate"];
/// A 640×480 YUYV frame's pixel bytes.
pub const FRAME_BYTES: usize = 640 * 480 * 2;
/// Bytes of a small message (blob list, pose, command), head included.
pub const SMALL_BYTES: usize = 256;
/// Words (u64) of the head.
pub const HEAD_WORDS: usize = 3 + 2 * STAGES;
/// Bytes of the head.
pub const HEAD_BYTES: usize = HEAD_WORDS * 8;
/// Bytes of a small message after its head.
pub const SMALL_PAD: usize = SMALL_BYTES - HEAD_BYTES;
/// The sequence number of the last message: each stage forwards it and ends.
pub const END: u64 = u64::MAX;
/// Arithmetic rounds of the pose stage's fixed work (about 20 µs here).
pub const POSE_ROUNDS: u32 = 8_000;
/// Arithmetic rounds of the control stage's fixed work.
pub const CONTROL_ROUNDS: u32 = 4_000;

/// The stamps every message carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Head {
    /// Message number from 0, or [`END`].
    pub seq: u64,
    /// When the camera was triggered (its period's instant, not its wake-up).
    pub trigger_ns: u64,
    /// A checksum of the work done on the way (so the work cannot be optimised away).
    pub check: u64,
    /// When each stage received its input (0 for the camera).
    pub recv_ns: [u64; STAGES],
    /// When each stage sent its output.
    pub sent_ns: [u64; STAGES],
}

impl Head {
    /// The camera's head for message `seq` (or [`END`]) triggered at `trigger_ns`; the camera
    /// writes the pixels with [`Stage::camera_pixels`], then stamps with [`Stage::sent`].
    pub fn new(seq: u64, trigger_ns: u64) -> Self {
        Head {
            seq,
            trigger_ns,
            ..Default::default()
        }
    }

    /// The head as the words a message stores.
    pub fn to_words(&self) -> [u64; HEAD_WORDS] {
        let mut w = [0u64; HEAD_WORDS];
        w[0] = self.seq;
        w[1] = self.trigger_ns;
        w[2] = self.check;
        w[3..3 + STAGES].copy_from_slice(&self.recv_ns);
        w[3 + STAGES..].copy_from_slice(&self.sent_ns);
        w
    }

    /// The head from a message's words.
    pub fn from_words(w: &[u64; HEAD_WORDS]) -> Self {
        let mut h = Head {
            seq: w[0],
            trigger_ns: w[1],
            check: w[2],
            ..Default::default()
        };
        h.recv_ns.copy_from_slice(&w[3..3 + STAGES]);
        h.sent_ns.copy_from_slice(&w[3 + STAGES..]);
        h
    }

    /// Writes the head little-endian into the first [`HEAD_BYTES`] of `out`.
    ///
    /// # Panics
    /// If `out` is shorter than [`HEAD_BYTES`] (the callers size their buffers from it).
    pub fn write_bytes(&self, out: &mut [u8]) {
        for (chunk, w) in out[..HEAD_BYTES].chunks_exact_mut(8).zip(self.to_words()) {
            chunk.copy_from_slice(&w.to_le_bytes());
        }
    }

    /// Reads a head from a message's bytes; `None` when they are too short to hold one.
    pub fn read_bytes(bytes: &[u8]) -> Option<Self> {
        let bytes = bytes.get(..HEAD_BYTES)?;
        let mut w = [0u64; HEAD_WORDS];
        for (word, chunk) in w.iter_mut().zip(bytes.chunks_exact(8)) {
            *word = u64::from_le_bytes(chunk.try_into().ok()?);
        }
        Some(Self::from_words(&w))
    }
}

/// Whether the stages do their fixed work or pass messages on untouched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Work {
    /// Only the head is written and read: the runtime's cost alone.
    None,
    /// Each stage's fixed work (see the module table).
    Fixed,
}

impl Work {
    /// The name on command lines and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Work::None => "none",
            Work::Fixed => "fixed",
        }
    }

    /// Parses [`Work::as_str`].
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Work::None),
            "fixed" => Ok(Work::Fixed),
            other => Err(format!("work `{other}`: expected none or fixed")),
        }
    }
}

/// The camera's work: writes every pixel (a pattern that moves with `seq`).
pub fn fill_frame(pixels: &mut [u8], seq: u64) {
    let shift = (seq % 251) as u8;
    for (i, p) in pixels.iter_mut().enumerate() {
        *p = (i as u8).wrapping_add(shift);
    }
}

/// The tracker's work: reads every pixel (counts the bright luma samples).
pub fn scan_frame(pixels: &[u8]) -> u64 {
    pixels
        .chunks_exact(2)
        .map(|yu| u64::from(yu[0] > 200))
        .sum()
}

/// The pose and control stages' work: `rounds` of dependent floating-point arithmetic the
/// compiler cannot fold.
pub fn arithmetic(seed: u64, rounds: u32) -> u64 {
    let mut x = std::hint::black_box((seed % 1000) as f64 * 1e-3 + 0.5);
    for _ in 0..rounds {
        x = (x * 1.000_001 + 0.25).sqrt();
    }
    x.to_bits()
}

/// CLOCK_MONOTONIC in ns (the clock dualcam's runtime stamps with).
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec it is given a valid pointer to.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until CLOCK_MONOTONIC reaches `at_ns` (an absolute sleep, so late wake-ups do not
/// accumulate into the schedule).
pub fn sleep_until(at_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (at_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (at_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: clock_nanosleep reads the timespec and writes no remainder for an absolute
        // sleep (null pointer).
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Asks the kernel to wake this thread's timed sleeps on time (timer slack 1 ns instead of
/// the default 50 µs), as dualcam's runtime does for a tick-driven source: every camera
/// paces alike.
pub fn precise_timers() {
    // SAFETY: prctl(PR_SET_TIMERSLACK) takes a plain integer and changes only this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
}

/// A thread that could not be pinned ([`pin`]): the core and the kernel's reason.
#[derive(Debug)]
pub struct PinError {
    pub core: usize,
    pub source: std::io::Error,
}

impl std::fmt::Display for PinError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pinning to core {}: {}", self.core, self.source)
    }
}

impl std::error::Error for PinError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.source)
    }
}

/// Pins the calling thread to `core`; the error names the core.
pub fn pin(core: usize) -> Result<(), PinError> {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET and sched_setaffinity read and
    // write only the set they are given.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(PinError {
                core,
                source: std::io::Error::last_os_error(),
            });
        }
    }
    Ok(())
}

/// CPU seconds this process has used so far, every thread (user + system).
pub fn cpu_seconds_self() -> f64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// What one stage's process leaves when it ends.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageReport {
    /// Stage index.
    pub stage: usize,
    /// Messages handled (the end marker not counted).
    pub handled: u64,
    /// Messages it had to drop or that did not come back (the camera: sends whose `done`
    /// never came, unthrottled).
    pub lost: u64,
    /// CPU seconds of the process, every thread, from its first message to the end marker
    /// (start-up and shut-down left out).
    pub cpu_s: f64,
    /// Seconds from its first message to the end marker.
    pub active_s: f64,
    /// The last stage only: per message, a [`Sample`].
    #[serde(default)]
    pub samples: Vec<Sample>,
}

/// Where stage `stage`'s report goes in a run directory.
pub fn report_path(dir: &Path, stage: usize) -> PathBuf {
    dir.join(format!("stage-{stage}.json"))
}

/// Where stage `stage` marks that its ports are open.
pub fn ready_path(dir: &Path, stage: usize) -> PathBuf {
    dir.join(format!("stage-{stage}.ready"))
}

/// Marks stage `stage`'s ports open (the runner waits for it, and reads the camera's mark as
/// the start of its measured window).
pub fn mark_ready(dir: &Path, stage: usize) -> std::io::Result<()> {
    std::fs::write(ready_path(dir, stage), b"")
}

/// Writes a stage's report (to a temporary name first, so a reader never sees half a file).
pub fn write_report(dir: &Path, r: &StageReport) -> std::io::Result<()> {
    let path = report_path(dir, r.stage);
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec(r).map_err(std::io::Error::other)?)?;
    std::fs::rename(tmp, path)
}

/// One message's times as the last stage received it, ns: `[trigger → camera sent, hop
/// 0→1, 1→2, 2→3, 3→4, end to end, seq, work checksum]` (indices [`SAMPLE_E2E`],
/// [`SAMPLE_SEQ`], [`SAMPLE_CHECK`]).
pub type Sample = [u64; STAGES + 3];
/// Where a [`Sample`] holds the end-to-end latency.
pub const SAMPLE_E2E: usize = STAGES;
/// Where a [`Sample`] holds the sequence number.
pub const SAMPLE_SEQ: usize = STAGES + 1;
/// Where a [`Sample`] holds the checksum of the work done on the way ([`expected_check`]).
pub const SAMPLE_CHECK: usize = STAGES + 2;

/// The [`Sample`] of a message's head.
pub fn sample_of(h: &Head) -> Sample {
    let mut s = [0u64; STAGES + 3];
    s[0] = h.sent_ns[0].saturating_sub(h.trigger_ns);
    for k in 0..STAGES - 1 {
        s[k + 1] = h.recv_ns[k + 1].saturating_sub(h.sent_ns[k]);
    }
    s[SAMPLE_E2E] = h.recv_ns[STAGES - 1].saturating_sub(h.trigger_ns);
    s[SAMPLE_SEQ] = h.seq;
    s[SAMPLE_CHECK] = h.check;
    s
}

/// Recomputes, after a run, the checksum the stages' work leaves in the head of message
/// `seq` (0 without work), so that a report can prove every message had the work done on
/// it, whatever its timing said. The camera's pattern repeats every 251 frames: the
/// tracker's count is kept per pattern in `scans`.
#[derive(Debug)]
pub struct WorkCheck {
    work: Work,
    scans: std::collections::HashMap<u64, u64>,
    pixels: Vec<u8>,
}

impl WorkCheck {
    /// The checker of runs done with `work`.
    pub fn new(work: Work) -> Self {
        Self {
            work,
            scans: std::collections::HashMap::new(),
            pixels: Vec::new(),
        }
    }

    /// The checksum message `seq` must arrive with.
    pub fn expected(&mut self, seq: u64) -> u64 {
        if self.work == Work::None {
            return 0;
        }
        let pixels = &mut self.pixels;
        let scan = *self.scans.entry(seq % 251).or_insert_with(|| {
            pixels.resize(FRAME_BYTES, 0);
            fill_frame(pixels, seq);
            scan_frame(pixels)
        });
        let mut check = scan;
        check = check.wrapping_add(arithmetic(seq ^ check, POSE_ROUNDS));
        check.wrapping_add(arithmetic(seq ^ check, CONTROL_ROUNDS))
    }
}

/// One stage's bookkeeping, the same in every runtime: stamps the input's arrival, does the
/// stage's work, stamps the departure, and (in the last stage) keeps the sample.
#[derive(Debug)]
pub struct Stage {
    /// Which stage.
    pub stage: usize,
    /// Fixed work or none.
    pub work: Work,
    handled: u64,
    first_ns: u64,
    end_ns: u64,
    cpu_first: f64,
    cpu_end: f64,
    samples: Vec<Sample>,
    /// Lost messages the runtime's side counted.
    pub lost: u64,
}

impl Stage {
    /// Stage `stage` with its work.
    pub fn new(stage: usize, work: Work) -> Self {
        Self {
            stage,
            work,
            handled: 0,
            first_ns: 0,
            end_ns: 0,
            cpu_first: 0.0,
            cpu_end: 0.0,
            samples: Vec::new(),
            lost: 0,
        }
    }

    /// The camera's pixels (only with fixed work).
    pub fn camera_pixels(&self, pixels: &mut [u8], seq: u64) {
        if self.work == Work::Fixed {
            fill_frame(pixels, seq);
        }
    }

    /// A message arrived with `head` (`pixels` for the tracker); returns the head to send
    /// on, stamped, or `None` for nothing to send (the last stage). The end marker is passed
    /// through untouched by the work.
    pub fn on_input(&mut self, mut head: Head, pixels: Option<&[u8]>) -> Option<Head> {
        let now = now_ns();
        if head.seq == END {
            self.mark_end(now);
            return (self.stage + 1 < STAGES).then_some(head);
        }
        head.recv_ns[self.stage] = now;
        self.count(now);
        if self.work == Work::Fixed {
            let c = match self.stage {
                1 => pixels.map_or(0, scan_frame),
                2 => arithmetic(head.seq ^ head.check, POSE_ROUNDS),
                3 => arithmetic(head.seq ^ head.check, CONTROL_ROUNDS),
                _ => 0,
            };
            head.check = head.check.wrapping_add(c);
        }
        if self.stage + 1 == STAGES {
            self.samples.push(sample_of(&head));
            return None;
        }
        Some(head)
    }

    /// Stamps the departure just before the runtime sends (what a hop is measured from).
    pub fn sent(&mut self, head: &mut Head) {
        let now = now_ns();
        head.sent_ns[self.stage] = now;
        if self.stage == 0 {
            if head.seq == END {
                self.mark_end(now);
            } else {
                self.count(now);
            }
        }
    }

    fn count(&mut self, now: u64) {
        if self.handled == 0 {
            self.first_ns = now;
            self.cpu_first = cpu_seconds_self();
        }
        self.handled += 1;
    }

    fn mark_end(&mut self, now: u64) {
        self.end_ns = now;
        self.cpu_end = cpu_seconds_self();
    }

    /// Messages handled so far.
    pub fn handled(&self) -> u64 {
        self.handled
    }

    /// The report at the end.
    pub fn report(self) -> StageReport {
        StageReport {
            stage: self.stage,
            handled: self.handled,
            lost: self.lost,
            cpu_s: (self.cpu_end - self.cpu_first).max(0.0),
            active_s: self.end_ns.saturating_sub(self.first_ns) as f64 * 1e-9,
            samples: self.samples,
        }
    }
}

/// How the camera paces the pipeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// A trigger at this rate (Hz).
    Rate(f64),
    /// The next frame as soon as the last stage has acted on the previous one.
    Unthrottled,
}

impl Pace {
    /// `30` (Hz) or `unthrottled`.
    pub fn parse(s: &str) -> Result<Self, String> {
        if s == "unthrottled" {
            return Ok(Pace::Unthrottled);
        }
        match s.parse::<f64>() {
            Ok(hz) if hz > 0.0 && hz <= 10_000.0 => Ok(Pace::Rate(hz)),
            _ => Err(format!(
                "pace `{s}`: expected a rate in Hz (0 < rate <= 10000) or `unthrottled`"
            )),
        }
    }

    /// As [`Pace::parse`] reads it.
    pub fn as_string(&self) -> String {
        match self {
            Pace::Rate(hz) => format!("{hz}"),
            Pace::Unthrottled => "unthrottled".into(),
        }
    }
}

/// The settings every stage of a run reads (from the command line or, for a dora node, from
/// its environment).
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// Which stage this process is.
    pub stage: usize,
    /// Work of every stage.
    pub work: Work,
    /// The camera's pace.
    pub pace: Pace,
    /// Seconds the camera sends for (after the settle time).
    pub duration_s: f64,
    /// Seconds the camera waits after start before the first frame.
    pub settle_s: f64,
    /// Core to pin this stage to.
    pub core: Option<usize>,
    /// The run directory (reports, ready marks).
    pub dir: PathBuf,
}

impl RunSpec {
    /// The environment variables a dora node reads its spec from.
    pub fn to_env(&self) -> Vec<(String, String)> {
        let mut v = vec![
            ("DUALCAM_PEERS_STAGE".into(), self.stage.to_string()),
            ("DUALCAM_PEERS_WORK".into(), self.work.as_str().into()),
            ("DUALCAM_PEERS_PACE".into(), self.pace.as_string()),
            ("DUALCAM_PEERS_DURATION".into(), self.duration_s.to_string()),
            ("DUALCAM_PEERS_SETTLE".into(), self.settle_s.to_string()),
            ("DUALCAM_PEERS_DIR".into(), self.dir.display().to_string()),
        ];
        if let Some(c) = self.core {
            v.push(("DUALCAM_PEERS_CORE".into(), c.to_string()));
        }
        v
    }

    /// The spec from `get` (the environment, or a map in tests); the error names the variable.
    pub fn from_env(get: impl Fn(&str) -> Option<String>) -> Result<Self, EnvError> {
        let bad = |var: &'static str, why: String| EnvError { var, why };
        let need = |k: &'static str| get(k).ok_or_else(|| bad(k, "is not set".into()));
        let num = |k: &'static str| -> Result<f64, EnvError> {
            let text = need(k)?;
            match text.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
                _ => Err(bad(k, format!("`{text}` is not a non-negative number"))),
            }
        };
        let stage = need("DUALCAM_PEERS_STAGE")?
            .parse::<usize>()
            .ok()
            .filter(|s| *s < STAGES)
            .ok_or_else(|| bad("DUALCAM_PEERS_STAGE", format!("expected 0..{}", STAGES - 1)))?;
        let core = match get("DUALCAM_PEERS_CORE") {
            Some(c) => Some(
                c.parse::<usize>()
                    .map_err(|e| bad("DUALCAM_PEERS_CORE", format!("`{c}`: {e}")))?,
            ),
            None => None,
        };
        Ok(Self {
            stage,
            work: Work::parse(&need("DUALCAM_PEERS_WORK")?)
                .map_err(|e| bad("DUALCAM_PEERS_WORK", e))?,
            pace: Pace::parse(&need("DUALCAM_PEERS_PACE")?)
                .map_err(|e| bad("DUALCAM_PEERS_PACE", e))?,
            duration_s: num("DUALCAM_PEERS_DURATION")?,
            settle_s: num("DUALCAM_PEERS_SETTLE")?,
            core,
            dir: PathBuf::from(need("DUALCAM_PEERS_DIR")?),
        })
    }
}

/// A variable of a stage's environment missing or not readable ([`RunSpec::from_env`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EnvError {
    /// The variable.
    pub var: &'static str,
    /// What is wrong with it.
    pub why: String,
}

impl std::fmt::Display for EnvError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.var, self.why)
    }
}

impl std::error::Error for EnvError {}

/// The camera's schedule: when each frame is due and when to stop, for a pace and a
/// duration, from a start instant. Pure, so the three runtimes pace alike and the schedule
/// is tested without a clock.
#[derive(Debug, Clone)]
pub struct Schedule {
    start_ns: u64,
    end_ns: u64,
    period_ns: Option<u64>,
    next: u64,
}

impl Schedule {
    /// Frames from `start_ns` for `duration_s`.
    pub fn new(pace: Pace, start_ns: u64, duration_s: f64) -> Self {
        Self {
            start_ns,
            end_ns: start_ns + (duration_s * 1e9) as u64,
            period_ns: match pace {
                Pace::Rate(hz) => Some((1e9 / hz).round().max(1.0) as u64),
                Pace::Unthrottled => None,
            },
            next: 0,
        }
    }

    /// The instant frame `next` is due at (rate pace), or `None` once the duration is over.
    /// Unthrottled, every frame is due at once: the caller sends when the last came back.
    pub fn next_due(&self, now_ns: u64) -> Option<u64> {
        match self.period_ns {
            Some(p) => {
                let at = self.start_ns + self.next * p;
                (at < self.end_ns).then_some(at)
            }
            None => (now_ns < self.end_ns).then_some(now_ns),
        }
    }

    /// Frame `next` was sent; returns its sequence number.
    pub fn take(&mut self) -> u64 {
        let s = self.next;
        self.next += 1;
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_head_survives_words_and_bytes() {
        let h = Head {
            seq: 7,
            trigger_ns: 1_000,
            check: 0xdead_beef,
            recv_ns: [0, 11, 22, 33, 44],
            sent_ns: [5, 15, 25, 35, 45],
        };
        assert_eq!(Head::from_words(&h.to_words()), h);
        let mut b = [0u8; SMALL_BYTES];
        h.write_bytes(&mut b);
        assert_eq!(Head::read_bytes(&b), Some(h));
        assert_eq!(Head::read_bytes(&b[..HEAD_BYTES - 1]), None);
    }

    #[test]
    fn a_sample_is_the_hops_and_the_whole_path() {
        let h = Head {
            seq: 3,
            trigger_ns: 100,
            check: 77,
            recv_ns: [0, 210, 330, 460, 600],
            sent_ns: [200, 300, 450, 590, 0],
        };
        assert_eq!(sample_of(&h), [100, 10, 30, 10, 10, 500, 3, 77]);
    }

    #[test]
    fn stages_stamp_work_and_keep_the_last_sample() {
        let mut cam = Stage::new(0, Work::Fixed);
        let mut h = Head::new(0, now_ns());
        let mut px = vec![0u8; FRAME_BYTES];
        cam.camera_pixels(&mut px, 0);
        assert!(px.iter().any(|&p| p > 200), "the camera writes the pixels");
        cam.sent(&mut h);
        let mut tracker = Stage::new(1, Work::Fixed);
        let mut h = tracker
            .on_input(h, Some(&px))
            .expect("the tracker sends on");
        assert!(h.check > 0, "the tracker counted bright pixels");
        tracker.sent(&mut h);
        let mut last = None;
        for s in 2..STAGES {
            let mut st = Stage::new(s, Work::Fixed);
            match st.on_input(h, None) {
                Some(mut next) => {
                    st.sent(&mut next);
                    h = next;
                }
                None => last = Some(st),
            }
        }
        let r = last.expect("the last stage keeps the message").report();
        assert_eq!(r.handled, 1);
        assert_eq!(r.samples.len(), 1);
        let s = r.samples[0];
        assert!(
            s[SAMPLE_E2E] >= s[..SAMPLE_E2E].iter().sum::<u64>(),
            "{s:?}"
        );
        // the work is proven by its checksum, recomputed apart from the stages
        let mut check = WorkCheck::new(Work::Fixed);
        assert_eq!(s[SAMPLE_CHECK], check.expected(0));
        assert_ne!(
            check.expected(0),
            check.expected(1),
            "the checksum follows seq"
        );
        let mut px = vec![0u8; FRAME_BYTES];
        fill_frame(&mut px, 0);
        assert_ne!(
            check.expected(0),
            scan_frame(&px),
            "the pose and control stages' arithmetic counts too"
        );
        assert_eq!(WorkCheck::new(Work::None).expected(0), 0);
    }

    #[test]
    fn the_end_marker_passes_every_stage_and_is_not_counted() {
        let end = Head {
            seq: END,
            ..Default::default()
        };
        let mut mid = Stage::new(2, Work::Fixed);
        assert_eq!(mid.on_input(end, None), Some(end));
        let mut last = Stage::new(4, Work::Fixed);
        assert_eq!(last.on_input(end, None), None);
        assert_eq!(mid.handled() + last.handled(), 0);
    }

    #[test]
    fn without_work_nothing_but_the_head_is_touched() {
        let st = Stage::new(0, Work::None);
        let mut px = vec![0u8; FRAME_BYTES];
        st.camera_pixels(&mut px, 9);
        assert!(px.iter().all(|&p| p == 0));
    }

    #[test]
    fn a_rate_schedule_keeps_its_period_and_stops_on_time() {
        let mut s = Schedule::new(Pace::Rate(30.0), 1_000, 0.1);
        let mut due = Vec::new();
        while let Some(at) = s.next_due(0) {
            due.push(at);
            s.take();
        }
        assert_eq!(due, vec![1_000, 33_334_333, 66_667_666, 100_000_999]);
        // late wake-ups do not shift the schedule
        let s = Schedule::new(Pace::Rate(30.0), 0, 1.0);
        assert_eq!(s.next_due(u64::MAX / 2), Some(0));
    }

    #[test]
    fn an_unthrottled_schedule_sends_until_the_duration_is_over() {
        let mut s = Schedule::new(Pace::Unthrottled, 0, 1.0);
        assert_eq!(s.next_due(5), Some(5));
        assert_eq!(s.take(), 0);
        assert_eq!(s.take(), 1);
        assert_eq!(s.next_due(1_000_000_000), None);
    }

    #[test]
    fn paces_and_works_parse_and_refuse() {
        assert_eq!(Pace::parse("30"), Ok(Pace::Rate(30.0)));
        assert_eq!(Pace::parse("unthrottled"), Ok(Pace::Unthrottled));
        for bad in ["0", "-1", "fast", "1e9"] {
            assert!(Pace::parse(bad).unwrap_err().contains(bad));
        }
        assert_eq!(Work::parse("fixed"), Ok(Work::Fixed));
        assert!(Work::parse("some").unwrap_err().contains("some"));
    }

    #[test]
    fn a_spec_goes_through_the_environment_and_names_what_is_wrong() {
        let spec = RunSpec {
            stage: 3,
            work: Work::None,
            pace: Pace::Unthrottled,
            duration_s: 2.5,
            settle_s: 1.0,
            core: Some(1),
            dir: "/tmp/x".into(),
        };
        let env: std::collections::HashMap<_, _> = spec.to_env().into_iter().collect();
        let back = RunSpec::from_env(|k| env.get(k).cloned()).unwrap();
        assert_eq!(
            (back.stage, back.work, back.pace, back.core),
            (3, Work::None, Pace::Unthrottled, Some(1))
        );
        assert_eq!(back.duration_s, 2.5);
        let mut bad = env.clone();
        bad.insert("DUALCAM_PEERS_STAGE".into(), "9".into());
        let e = RunSpec::from_env(|k| bad.get(k).cloned()).unwrap_err();
        assert_eq!(e.var, "DUALCAM_PEERS_STAGE");
        assert!(
            e.to_string().contains("DUALCAM_PEERS_STAGE expected 0..4"),
            "{e}"
        );
        let mut bad = env.clone();
        bad.remove("DUALCAM_PEERS_DIR");
        let e = RunSpec::from_env(|k| bad.get(k).cloned()).unwrap_err();
        assert_eq!(e.to_string(), "DUALCAM_PEERS_DIR is not set");
        let mut bad = env.clone();
        bad.insert("DUALCAM_PEERS_SETTLE".into(), "-1".into());
        let e = RunSpec::from_env(|k| bad.get(k).cloned()).unwrap_err();
        assert_eq!(e.var, "DUALCAM_PEERS_SETTLE");
    }
}
