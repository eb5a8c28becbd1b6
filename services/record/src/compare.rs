//! A replay's messages against the recording's: matched by seq (and generation, for
//! commands), compared field by field with every float compared by its bits, the clock
//! stamps left out (a replay runs at another time; its stamps say when, not what).

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::Value;

use crate::read::Message;

/// One topic's comparison.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TopicComparison {
    /// The dualcam topic.
    pub topic: String,
    /// Messages in the recording.
    pub recorded: u64,
    /// Messages in the replay.
    pub replayed: u64,
    /// Matched pairs compared.
    pub compared: u64,
    /// Of those, identical bit for bit.
    pub identical: u64,
    /// Recorded messages the replay did not make.
    pub missing: u64,
    /// Replayed messages the recording does not have, within its span.
    pub extra: u64,
    /// Replayed messages after the recording's last one: the recorded run was stopped
    /// with these seqs still in the pipeline (not a difference).
    pub after_end: u64,
    /// The first (lowest seq) difference.
    pub first_difference: Option<Difference>,
}

impl TopicComparison {
    /// Every recorded message was made again, identical, and nothing else.
    pub fn exact(&self) -> bool {
        self.compared == self.recorded
            && self.identical == self.compared
            && self.extra == 0
            && self.missing == 0
    }
}

/// Where two messages differ.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    /// The message's seq.
    pub seq: u64,
    /// The field (`position[2]`, `trace.seq`).
    pub field: String,
    /// Its value in the recording and in the replay.
    pub recorded: String,
    /// In the replay.
    pub replayed: String,
}

/// The key a message is matched by: its seq and, for a command, its generation.
fn key(v: &Value) -> Option<(u64, u64)> {
    let seq = v.get("trace")?.get("seq")?.as_u64()?;
    let generation = v.get("generation").and_then(Value::as_u64).unwrap_or(0);
    Some((seq, generation))
}

/// The message without its clock stamps (the trace keeps its seq).
fn without_stamps(mut v: Value) -> Value {
    if let Some(Value::Object(t)) = v.get_mut("trace") {
        t.retain(|k, _| k == "seq");
    }
    v
}

/// The first difference of `a` and `b` under `path`, floats by their bits.
fn diff(path: &str, a: &Value, b: &Value) -> Option<(String, String, String)> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, va) in x {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match y.get(k) {
                    Some(vb) => {
                        if let Some(d) = diff(&p, va, vb) {
                            return Some(d);
                        }
                    }
                    None => return Some((p, va.to_string(), "absent".into())),
                }
            }
            y.keys()
                .find(|k| !x.contains_key(*k))
                .map(|k| (format!("{path}.{k}"), "absent".into(), y[k].to_string()))
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                return Some((
                    format!("{path}.len"),
                    x.len().to_string(),
                    y.len().to_string(),
                ));
            }
            x.iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (va, vb))| diff(&format!("{path}[{i}]"), va, vb))
        }
        (Value::Number(x), Value::Number(y)) => {
            let same = match (x.as_u64(), y.as_u64(), x.as_i64(), y.as_i64()) {
                (Some(p), Some(q), _, _) => p == q,
                (_, _, Some(p), Some(q)) => p == q,
                _ => x.as_f64().map(f64::to_bits) == y.as_f64().map(f64::to_bits),
            };
            (!same).then(|| (path.to_string(), x.to_string(), y.to_string()))
        }
        _ => (a != b).then(|| (path.to_string(), a.to_string(), b.to_string())),
    }
}

/// Compares the messages of one topic.
pub fn compare(topic: &str, recorded: &[Message], replayed: &[Message]) -> TopicComparison {
    // a seq may come more than once (a fused estimator's coasted poses carry the newest
    // frame's trace, and so do their commands): the n-th of a seq is compared with the n-th
    let index = |ms: &[Message]| -> BTreeMap<(u64, u64, u32), Value> {
        let mut seen: BTreeMap<(u64, u64), u32> = BTreeMap::new();
        ms.iter()
            .filter_map(|m| serde_json::from_slice::<Value>(&m.data).ok())
            .filter_map(|v| {
                let (seq, generation) = key(&v)?;
                let n = seen.entry((seq, generation)).or_default();
                *n += 1;
                Some(((seq, generation, *n - 1), without_stamps(v)))
            })
            .collect()
    };
    let (a, b) = (index(recorded), index(replayed));
    let mut c = TopicComparison {
        topic: topic.into(),
        recorded: recorded.len() as u64,
        replayed: replayed.len() as u64,
        ..TopicComparison::default()
    };
    for (k, va) in &a {
        let Some(vb) = b.get(k) else {
            c.missing += 1;
            continue;
        };
        c.compared += 1;
        match diff("", va, vb) {
            None => c.identical += 1,
            Some((field, recorded, replayed)) => {
                if c.first_difference.is_none() {
                    c.first_difference = Some(Difference {
                        seq: k.0,
                        field,
                        recorded,
                        replayed,
                    });
                }
            }
        }
    }
    let last = a.keys().next_back().copied();
    for k in b.keys().filter(|k| !a.contains_key(k)) {
        if last.is_some_and(|l| k.0 > l.0) {
            c.after_end += 1;
        } else {
            c.extra += 1;
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_ipc::{PoseEstimate, Trace};

    fn m(p: &PoseEstimate) -> Message {
        Message {
            channel: "/pose".into(),
            schema: "dualcam.PoseEstimate".into(),
            sequence: p.trace.seq as u32,
            log_time: 0,
            publish_time: 0,
            data: serde_json::to_vec(p).unwrap(),
        }
    }

    fn pose(seq: u64, z: f64, stamp: u64) -> PoseEstimate {
        PoseEstimate {
            trace: Trace {
                seq,
                capture_ns: stamp,
                estimated_ns: stamp + 5,
                ..Trace::default()
            },
            position: [0.1, 0.2, z],
            valid: 1,
            ..PoseEstimate::default()
        }
    }

    #[test]
    fn stamps_do_not_count_and_one_ulp_does() {
        let rec = [pose(1, 1.0, 100), pose(2, 1.1, 200)];
        // the same poses at another time
        let same = [pose(1, 1.0, 9_000), pose(2, 1.1, 9_100)];
        let c = compare("pose", &rec.map(|p| m(&p)), &same.map(|p| m(&p)));
        assert!(c.exact(), "{c:?}");
        // one ulp off in z of seq 2
        let off = [
            pose(1, 1.0, 9_000),
            pose(2, f64::from_bits(1.1f64.to_bits() + 1), 9_100),
        ];
        let c = compare("pose", &rec.map(|p| m(&p)), &off.map(|p| m(&p)));
        assert!(!c.exact());
        assert_eq!((c.compared, c.identical), (2, 1));
        let d = c.first_difference.unwrap();
        assert_eq!((d.seq, d.field.as_str()), (2, "position[2]"));
    }

    #[test]
    fn missing_and_extra_messages_are_counted() {
        let rec = [pose(1, 1.0, 0), pose(2, 1.0, 0), pose(4, 1.0, 0)];
        let rep = [
            pose(2, 1.0, 0),
            pose(3, 1.0, 0),
            pose(4, 1.0, 0),
            pose(5, 1.0, 0),
        ];
        let c = compare("pose", &rec.map(|p| m(&p)), &rep.map(|p| m(&p)));
        // 1 missing, 3 made that the recording lacks, 5 after its end (a run stopped
        // with it in the pipeline)
        assert_eq!((c.missing, c.extra, c.after_end, c.identical), (1, 1, 1, 2));
        assert!(!c.exact());
        let one = |ps: &[PoseEstimate]| ps.iter().map(m).collect::<Vec<_>>();
        let c = compare("pose", &one(&rec[2..]), &one(&rep[2..]));
        assert_eq!((c.after_end, c.identical), (1, 1));
        assert!(
            c.exact(),
            "what comes after the recording's end is no difference"
        );
    }

    #[test]
    fn a_repeated_seq_is_compared_in_its_order() {
        // coasted poses carry the newest frame's seq: three of seq 7
        let rec = [pose(7, 1.0, 0), pose(7, 1.1, 0), pose(7, 1.2, 0)];
        let c = compare("pose", &rec.map(|p| m(&p)), &rec.map(|p| m(&p)));
        assert!(c.exact() && c.compared == 3, "{c:?}");
        // the second one differs: found, not hidden behind the third
        let off = [pose(7, 1.0, 0), pose(7, 1.15, 0), pose(7, 1.2, 0)];
        let c = compare("pose", &rec.map(|p| m(&p)), &off.map(|p| m(&p)));
        assert_eq!((c.compared, c.identical), (3, 2));
        // one fewer in the replay is one missing
        let c = compare(
            "pose",
            &rec.map(|p| m(&p)),
            &rec[..2].iter().map(m).collect::<Vec<_>>(),
        );
        assert_eq!((c.missing, c.identical), (1, 2));
    }

    #[test]
    fn negative_zero_is_not_zero() {
        let a = serde_json::json!({"trace": {"seq": 1}, "u": [0.0]});
        let b = serde_json::json!({"trace": {"seq": 1}, "u": [-0.0]});
        assert!(diff("", &a, &b).is_some());
    }
}
