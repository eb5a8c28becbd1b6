//! The one loader of dualcam's TOML files (rig, manifest, transmitter, controller, mission).
//!
//! Every file follows one convention: keys are kebab-case. A key in the old snake_case
//! spelling is refused with the new spelling named, so a file written for an older version
//! fails clearly instead of being half read. Every error names the file, the line and the
//! key: the parser's own (syntax, unknown keys, wrong types) and the checks a format makes
//! after parsing, which find their line with [`ConfigError::at`].

use std::path::Path;

use serde::de::DeserializeOwned;

/// An error in a configuration file: where, which key, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {key}{sep}{message}", sep = if key.is_empty() { "" } else { ": " })]
pub struct ConfigError {
    /// The file (or a name for a text that came from elsewhere).
    pub file: String,
    /// 1-based line; 0 when the error is about the file as a whole.
    pub line: usize,
    /// The key, as a dotted path (`ground-camera.rotation`), or empty.
    pub key: String,
    /// What is wrong and what to write instead.
    pub message: String,
}

impl ConfigError {
    /// An error at the line where `key` (a dotted path) is written in `text`.
    pub fn at(file: &str, text: &str, key: &str, message: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            line: line_of(text, key),
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Reads and parses `path` as `T`.
pub fn load<T: DeserializeOwned>(path: &Path) -> Result<(T, String), ConfigError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
        file: file.clone(),
        line: 0,
        key: String::new(),
        message: format!("cannot read the file: {e}"),
    })?;
    let value = parse(&text, &file)?;
    Ok((value, text))
}

/// Parses `text` (named `file` in errors) as `T`: snake_case keys are refused with their
/// kebab-case spelling, the parser's errors get their line and key.
pub fn parse<T: DeserializeOwned>(text: &str, file: &str) -> Result<T, ConfigError> {
    let table: toml::Table = toml::from_str(text).map_err(|e| from_toml(e, text, file))?;
    let mut path = Vec::new();
    old_spelling(&toml::Value::Table(table), &mut path, text, file)?;
    toml::from_str(text).map_err(|e| from_toml(e, text, file))
}

fn old_spelling(
    v: &toml::Value,
    path: &mut Vec<String>,
    text: &str,
    file: &str,
) -> Result<(), ConfigError> {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                path.push(k.clone());
                if k.contains('_') {
                    let new = k.replace('_', "-");
                    let dotted = path.join(".");
                    return Err(ConfigError::at(
                        file,
                        text,
                        &dotted,
                        format!("keys are kebab-case now: write `{new}` for `{k}`"),
                    ));
                }
                old_spelling(v, path, text, file)?;
                path.pop();
            }
            Ok(())
        }
        toml::Value::Array(a) => {
            for v in a {
                old_spelling(v, path, text, file)?;
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

fn from_toml(e: toml::de::Error, text: &str, file: &str) -> ConfigError {
    let line = e.span().map_or(0, |s| {
        text.as_bytes()[..s.start.min(text.len())]
            .iter()
            .filter(|b| **b == b'\n')
            .count()
            + 1
    });
    // the parser's message starts with its own rendering of the spot; keep the message
    let message = e.message().to_string();
    let key = key_of(&message);
    ConfigError {
        file: file.into(),
        line,
        key,
        message,
    }
}

/// The key a parser message names (`unknown field `x``, `missing field `y``), if any.
fn key_of(message: &str) -> String {
    for lead in ["unknown field `", "missing field `", "duplicate key `"] {
        if let Some(rest) = message.split(lead).nth(1)
            && let Some(k) = rest.split('`').next()
        {
            return k.into();
        }
    }
    String::new()
}

/// The 1-based line where the dotted `key` is written: the line `last = …` inside the table
/// `[a.b]` of the path's head (`[[a.b]]` with an index, `a.b[2].last`, for the third of an
/// array of tables), else the first line that assigns `last`; for a key that is not
/// written (a default), its table's header; 0 when neither is.
pub fn line_of(text: &str, key: &str) -> usize {
    let parts: Vec<&str> = key.split('.').collect();
    let (last, tables) = parts.split_last().map_or(("", &[][..]), |(l, t)| (*l, t));
    // the last table part may carry an index into an array of tables
    let mut index = None;
    let names: Vec<String> = tables
        .iter()
        .map(|t| match t.split_once('[') {
            Some((name, rest)) => {
                index = rest.trim_end_matches(']').parse::<usize>().ok();
                name.to_string()
            }
            None => t.to_string(),
        })
        .collect();
    let header = names.join(".");
    let mut in_table = header.is_empty();
    let mut seen = 0usize;
    let mut header_line = 0;
    let mut first_assign = 0;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.starts_with('[') {
            let name = line.trim_matches(|c| c == '[' || c == ']').trim();
            in_table = false;
            if name == header {
                seen += 1;
                if index.is_none_or(|k| k + 1 == seen) {
                    in_table = true;
                    header_line = i + 1;
                }
            }
            continue;
        }
        let Some((k, _)) = line.split_once('=') else {
            continue;
        };
        if k.trim().trim_matches('"') == last {
            if in_table {
                return i + 1;
            }
            if first_assign == 0 && index.is_none() {
                first_assign = i + 1;
            }
        }
    }
    if first_assign == 0 {
        return header_line;
    }
    first_assign
}

/// A number's allowed range, declared once beside its key: a table of them replaces a
/// hand-written validator (`Range::closed("duration", d, 0.0, 3600.0, "s")`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// The key, as the file spells it.
    pub key: &'static str,
    /// The number read.
    pub value: f64,
    /// The bounds, and whether each is excluded.
    pub lo: f64,
    pub hi: f64,
    pub lo_open: bool,
    pub hi_open: bool,
    /// The unit (or "" for none), and what else to say.
    pub unit: &'static str,
    pub hint: &'static str,
}

impl Range {
    /// `[lo, hi]`.
    pub const fn closed(
        key: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
        unit: &'static str,
    ) -> Self {
        Self {
            key,
            value,
            lo,
            hi,
            lo_open: false,
            hi_open: false,
            unit,
            hint: "",
        }
    }

    /// `(lo, hi]`.
    pub const fn above(
        key: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
        unit: &'static str,
    ) -> Self {
        Self {
            lo_open: true,
            ..Self::closed(key, value, lo, hi, unit)
        }
    }

    /// `[lo, hi)`.
    pub const fn below(
        key: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
        unit: &'static str,
    ) -> Self {
        Self {
            hi_open: true,
            ..Self::closed(key, value, lo, hi, unit)
        }
    }

    /// `(lo, hi)`.
    pub const fn between(
        key: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
        unit: &'static str,
    ) -> Self {
        Self {
            lo_open: true,
            hi_open: true,
            ..Self::closed(key, value, lo, hi, unit)
        }
    }

    /// The same with `hint` said after the range.
    pub const fn hint(self, hint: &'static str) -> Self {
        Self { hint, ..self }
    }

    /// True when the value is a finite number inside.
    pub fn contains(&self) -> bool {
        let v = self.value;
        v.is_finite()
            && if self.lo_open {
                v > self.lo
            } else {
                v >= self.lo
            }
            && if self.hi_open {
                v < self.hi
            } else {
                v <= self.hi
            }
    }

    /// What is wrong: the value and the range it must be in.
    pub fn message(&self) -> String {
        let unit = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        let hint = if self.hint.is_empty() {
            String::new()
        } else {
            format!(" ({})", self.hint)
        };
        format!(
            "{}{unit}: must be in {}{}, {}{}{unit}{hint}",
            self.value,
            if self.lo_open { "(" } else { "[" },
            self.lo,
            self.hi,
            if self.hi_open { ")" } else { "]" },
        )
    }
}

/// The first of `ranges` its value is out of, as (key, message).
pub fn out_of_range(ranges: &[Range]) -> Option<(&'static str, String)> {
    ranges
        .iter()
        .find(|r| !r.contains())
        .map(|r| (r.key, r.message()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields, rename_all = "kebab-case")]
    #[allow(dead_code)]
    struct Demo {
        name: String,
        #[serde(default)]
        inner: Inner,
    }

    #[derive(Debug, Default, serde::Deserialize)]
    #[serde(deny_unknown_fields, rename_all = "kebab-case")]
    #[allow(dead_code)]
    struct Inner {
        #[serde(default)]
        max_rate: f64,
    }

    #[test]
    fn old_spellings_are_refused_with_the_new_key_and_line() {
        let e = parse::<Demo>("name = \"a\"\n[inner]\nmax_rate = 3\n", "d.toml").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (3, "inner.max_rate"), "{e}");
        assert!(e.message.contains("`max-rate`"), "{e}");
        assert!(
            e.to_string().starts_with("d.toml:3: inner.max_rate: "),
            "{e}"
        );
        let ok: Demo = parse("name = \"a\"\n[inner]\nmax-rate = 3\n", "d.toml").unwrap();
        assert_eq!(ok.inner.max_rate, 3.0);
    }

    #[test]
    fn parser_errors_name_the_line_and_key() {
        let e = parse::<Demo>("name = \"a\"\n\n[inner]\nmax-rat = 3\n", "d.toml").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (4, "max-rat"), "{e}");
        let e = parse::<Demo>("[inner]\n", "d.toml").unwrap_err();
        assert_eq!(e.key, "name", "{e}");
        let e = parse::<Demo>("name = \n", "d.toml").unwrap_err();
        assert_eq!(e.line, 1, "{e}");
    }

    #[test]
    fn checks_after_parsing_find_their_line() {
        let text = "a = 1\n[t]\nb = 2\n[u]\nb = 3\n";
        assert_eq!(line_of(text, "u.b"), 5);
        assert_eq!(line_of(text, "t.b"), 3);
        assert_eq!(line_of(text, "a"), 1);
        assert_eq!(
            line_of(text, "u.missing"),
            4,
            "a default points at its table"
        );
        assert_eq!(line_of(text, "zzz"), 0);
        let arr = "[[b]]\nn = 1\n[[b]]\nn = 2\n[[b]]\nm = 3\n";
        assert_eq!(line_of(arr, "b[1].n"), 4);
        assert_eq!(
            line_of(arr, "b[2].n"),
            5,
            "not written: the header of that entry"
        );
    }

    #[test]
    fn a_range_says_its_bounds_and_refuses_what_is_outside_or_not_a_number() {
        let r = Range::above("duration", 0.0, 0.0, 3600.0, "s");
        assert!(!r.contains());
        assert_eq!(r.message(), "0 s: must be in (0, 3600] s");
        assert!(Range::below("delay", 9.99, 0.0, 10.0, "s").contains());
        assert!(!Range::below("delay", 10.0, 0.0, 10.0, "s").contains());
        assert!(!Range::closed("k", f64::NAN, 0.0, 1.0, "").contains());
        assert!(!Range::between("tilt", 90.0, 0.0, 90.0, "deg").contains());
        let table = [
            Range::closed("a", 1.0, 0.0, 2.0, "m"),
            Range::closed("b", 3.0, 0.0, 2.0, "m").hint("the stand's height"),
        ];
        assert_eq!(
            out_of_range(&table),
            Some(("b", "3 m: must be in [0, 2] m (the stand's height)".into()))
        );
        assert_eq!(out_of_range(&table[..1]), None);
    }
}
