//! A fault-injection shim for `dualcam chaos`: messages dropped, duplicated or delayed on a
//! topic, at the publisher, in every process of a set.
//!
//! Off unless the process was started with [`FAULTS_ENV`] naming a rules file (only `dualcam
//! chaos` sets it, on the set it starts; every service inherits it from the supervisor). Off,
//! a publisher holds `None` and a send pays one branch on it (`dualcam bench ipc`'s `harness`
//! path against `raw-*`, and its `harness-shim` path with the shim on and no rule for the
//! topic). The heartbeat is never touched: a fault of the loop's messages is what is tested,
//! not the supervisor's view of the process.
//!
//! The rules file holds one rule per line, `TOPIC ACTION VALUE UNTIL_NS`:
//!
//! ```text
//! # topic    action  value  until (CLOCK_MONOTONIC ns)
//! pose       drop    0.3    123456789000
//! blobs/ground delay 40     123456789000
//! ```
//!
//! `TOPIC` matches the end of a publisher's service name at a `/` boundary (`pose` matches
//! `dualcam/sim/pose`); `drop` and `dup` take a probability in [0, 1], `delay` a number of
//! milliseconds (at most 1000) by which the sending thread holds the message (the publisher's
//! loop is held as a slow link or driver would hold it). A rule lapses at `UNTIL_NS`. The
//! shim re-reads the file when its modification time changes, looked at no more often than
//! every [`RELOAD_NS`]; a file it cannot read or parse is logged once per change and its
//! rules are dropped (the set flies on without faults, never stops on a bad rules file).

use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, SystemTime};

/// The environment variable naming the rules file (hidden: only `dualcam chaos` sets it).
pub const FAULTS_ENV: &str = "DUALCAM_FAULTS";

/// How often the rules file's modification time is looked at, ns.
pub const RELOAD_NS: u64 = 50_000_000;

/// What a rule does to a message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Lost with this probability.
    Drop(f64),
    /// Sent twice with this probability.
    Dup(f64),
    /// Held this long before it is sent.
    Delay(Duration),
}

/// One rule of the file.
#[derive(Debug, Clone, PartialEq)]
pub struct Rule {
    pub topic: String,
    pub action: Action,
    pub until_ns: u64,
}

/// What to do with one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Pass,
    Drop,
    Dup,
    Delay(Duration),
}

/// A rules file that could not be read: the line and what to write.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("faults file line {line}: {what}")]
pub struct RuleError {
    pub line: usize,
    pub what: String,
}

/// Parses a rules file (no I/O). Blank lines and `#` comments are skipped.
pub fn parse(text: &str) -> Result<Vec<Rule>, RuleError> {
    let mut rules = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let err = |what: String| RuleError { line: i + 1, what };
        let f: Vec<&str> = line.split_whitespace().collect();
        let [topic, action, value, until] = f[..] else {
            return Err(err(format!(
                "{line:?}: write TOPIC ACTION VALUE UNTIL_NS (4 fields, {} given)",
                f.len()
            )));
        };
        let v: f64 = value
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .ok_or_else(|| err(format!("value {value:?} is not a number")))?;
        let action = match action {
            "drop" | "dup" if !(0.0..=1.0).contains(&v) => {
                return Err(err(format!("{action} {v}: a probability in [0, 1]")));
            }
            "drop" => Action::Drop(v),
            "dup" => Action::Dup(v),
            "delay" if (0.0..=1000.0).contains(&v) => {
                Action::Delay(Duration::from_secs_f64(v * 1e-3))
            }
            "delay" => return Err(err(format!("delay {v}: milliseconds in [0, 1000]"))),
            other => {
                return Err(err(format!("action {other:?}: write drop, dup or delay")));
            }
        };
        let until_ns = until
            .parse()
            .map_err(|_| err(format!("until {until:?}: CLOCK_MONOTONIC ns, an integer")))?;
        rules.push(Rule {
            topic: topic.trim_matches('/').to_string(),
            action,
            until_ns,
        });
    }
    Ok(rules)
}

/// Whether `topic` names the end of the service name `service` at a `/` boundary.
pub fn matches(service: &str, topic: &str) -> bool {
    service == topic
        || service
            .strip_suffix(topic)
            .is_some_and(|head| head.ends_with('/'))
}

/// The verdict of `rules` on one message of `service` at `now_ns`, `draw` a uniform number in
/// [0, 1) (no I/O). The first live rule for the topic decides.
pub fn decide(rules: &[Rule], service: &str, now_ns: u64, draw: f64) -> Verdict {
    let Some(rule) = rules
        .iter()
        .find(|r| now_ns < r.until_ns && matches(service, &r.topic))
    else {
        return Verdict::Pass;
    };
    match rule.action {
        Action::Drop(p) if draw < p => Verdict::Drop,
        Action::Dup(p) if draw < p => Verdict::Dup,
        Action::Delay(d) => Verdict::Delay(d),
        _ => Verdict::Pass,
    }
}

struct State {
    rules: Vec<Rule>,
    checked_ns: u64,
    mtime: Option<SystemTime>,
    rng: u64,
}

/// The shim of one process: the rules file and what was last read from it.
pub struct Shim {
    path: PathBuf,
    state: Mutex<State>,
}

impl Shim {
    /// A shim reading `path`.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            state: Mutex::new(State {
                rules: Vec::new(),
                checked_ns: 0,
                mtime: None,
                rng: u64::from(std::process::id()) << 20 | 0x9e37,
            }),
        }
    }

    /// The verdict on one message of `service` now.
    pub fn verdict(&self, service: &str) -> Verdict {
        let now = crate::now_ns();
        let Ok(mut st) = self.state.lock() else {
            return Verdict::Pass;
        };
        if now.saturating_sub(st.checked_ns) >= RELOAD_NS {
            st.checked_ns = now;
            let mtime = std::fs::metadata(&self.path)
                .and_then(|m| m.modified())
                .ok();
            if mtime != st.mtime {
                st.mtime = mtime;
                st.rules = match std::fs::read_to_string(&self.path) {
                    Ok(text) => parse(&text).unwrap_or_else(|e| {
                        tracing::warn!(file = %self.path.display(), "{e}; no faults injected");
                        Vec::new()
                    }),
                    Err(_) => Vec::new(),
                };
            }
        }
        if st.rules.is_empty() {
            return Verdict::Pass;
        }
        // xorshift64: a fault pattern, not a secret
        let mut x = st.rng;
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        st.rng = x;
        decide(
            &st.rules,
            service,
            now,
            (x >> 11) as f64 / (1u64 << 53) as f64,
        )
    }
}

/// The process's shim: `None` unless [`FAULTS_ENV`] names a file (read once).
pub fn shim() -> Option<Arc<Shim>> {
    static SHIM: OnceLock<Option<Arc<Shim>>> = OnceLock::new();
    SHIM.get_or_init(|| {
        std::env::var_os(FAULTS_ENV)
            .filter(|p| !p.is_empty())
            .map(|p| Arc::new(Shim::new(p)))
    })
    .clone()
}

/// Writes a rules file for `dualcam chaos` (the one writer): `rules` replace what it held.
pub fn write(path: &std::path::Path, rules: &[Rule]) -> std::io::Result<()> {
    let mut text = String::from("# dualcam chaos: topic action value until_ns\n");
    for r in rules {
        let (name, value) = match r.action {
            Action::Drop(p) => ("drop", p),
            Action::Dup(p) => ("dup", p),
            Action::Delay(d) => ("delay", d.as_secs_f64() * 1e3),
        };
        text.push_str(&format!("{} {name} {value} {}\n", r.topic, r.until_ns));
    }
    // write then rename: a reader never sees half a file
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(tmp, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_round_trips_and_bad_lines_name_their_line() {
        let rules = vec![
            Rule {
                topic: "pose".into(),
                action: Action::Drop(0.25),
                until_ns: 7,
            },
            Rule {
                topic: "blobs/ground".into(),
                action: Action::Delay(Duration::from_millis(40)),
                until_ns: 9,
            },
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("faults");
        write(&path, &rules).unwrap();
        assert_eq!(
            parse(&std::fs::read_to_string(&path).unwrap()).unwrap(),
            rules
        );
        for (text, says) in [
            ("pose drop 0.3", "4 fields"),
            ("pose drop 1.5 10", "probability"),
            ("pose delay 5000 10", "milliseconds"),
            ("pose lose 0.5 10", "drop, dup or delay"),
            ("pose drop x 10", "not a number"),
            ("pose drop NaN 10", "not a number"),
            ("pose drop 0.5 soon", "integer"),
        ] {
            let e = parse(&format!("# c\n\n{text}\n")).unwrap_err();
            assert_eq!(e.line, 3, "{text}");
            assert!(e.to_string().contains(says), "{text}: {e}");
        }
    }

    #[test]
    fn topics_match_at_a_boundary() {
        assert!(matches("dualcam/sim/pose", "pose"));
        assert!(matches("dualcam/sim/blobs/ground", "blobs/ground"));
        assert!(!matches("dualcam/sim/truepose", "pose"));
        assert!(!matches("dualcam/sim/pose/x", "pose"));
    }

    #[test]
    fn a_rule_acts_until_it_lapses_and_only_on_its_topic() {
        let r = |action| Rule {
            topic: "pose".into(),
            action,
            until_ns: 100,
        };
        let drop = [r(Action::Drop(0.3))];
        assert_eq!(decide(&drop, "d/pose", 50, 0.29), Verdict::Drop);
        assert_eq!(decide(&drop, "d/pose", 50, 0.31), Verdict::Pass);
        assert_eq!(decide(&drop, "d/pose", 100, 0.0), Verdict::Pass);
        assert_eq!(decide(&drop, "d/blobs", 50, 0.0), Verdict::Pass);
        assert_eq!(
            decide(&[r(Action::Dup(1.0))], "d/pose", 0, 0.99),
            Verdict::Dup
        );
        let d = Duration::from_millis(20);
        assert_eq!(
            decide(&[r(Action::Delay(d))], "d/pose", 0, 0.99),
            Verdict::Delay(d)
        );
    }

    #[test]
    fn the_shim_follows_its_file_and_survives_a_bad_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("faults");
        let shim = Shim::new(&path);
        assert_eq!(shim.verdict("d/pose"), Verdict::Pass, "no file: no faults");
        write(
            &path,
            &[Rule {
                topic: "pose".into(),
                action: Action::Drop(1.0),
                until_ns: u64::MAX,
            }],
        )
        .unwrap();
        shim.state.lock().unwrap().checked_ns = 0;
        assert_eq!(shim.verdict("d/pose"), Verdict::Drop);
        assert_eq!(shim.verdict("d/blobs"), Verdict::Pass);
        std::fs::write(&path, "pose drop lots 1\n").unwrap();
        {
            let mut st = shim.state.lock().unwrap();
            st.checked_ns = 0;
            st.mtime = None;
        }
        assert_eq!(
            shim.verdict("d/pose"),
            Verdict::Pass,
            "a bad file: no faults"
        );
    }
}
