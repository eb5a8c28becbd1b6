//! Colour tables: which (Y, U, V) values belong to which colour class.
//!
//! As in CMVision, a table is three arrays of 256 words, one per channel; bit `c` of
//! `y[Y] & u[U] & v[V]` says the pixel is of class `c` (up to 32 classes). A class is thus a
//! product of three value sets, each any union of ranges, not only a box.
//!
//! # File format (text, one statement per line, `#` starts a comment)
//!
//! ```text
//! dualcam-colortable 1            # the first statement: format and version
//! min-area 12                     # optional: default minimum blob area, px
//! class red y=40-200 u=70-112 v=186-250
//! class magenta y=50-180 u=150-200,205 v=170-230 min-area=20
//! ```
//!
//! Each `class` line gives the class name (letters, digits, `-`, `_`), then `y=`, `u=` and
//! `v=` (all three required) as comma-separated values or inclusive ranges `a-b` in 0..=255,
//! and optionally its own `min-area=`. Classes are numbered in file order from 0; the blob
//! layout expects red, magenta, green, blue, yellow, cyan as classes 0–5. An error names the
//! file and line and says what to write instead.

use std::fmt::Write as _;
use std::path::Path;

use dualcam_model::camera::Layout;

/// Most classes a table holds.
pub const MAX_CLASSES: usize = 32;

/// One colour class.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClassDef {
    pub name: String,
    pub min_area: u32,
}

/// A colour table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ColorTable {
    pub classes: Vec<ClassDef>,
    pub y: [u32; 256],
    pub u: [u32; 256],
    pub v: [u32; 256],
}

/// A table file that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}:{line}: {message}")]
pub struct TableError {
    pub file: String,
    pub line: usize,
    pub message: String,
}

impl Default for ColorTable {
    fn default() -> Self {
        Self {
            classes: Vec::new(),
            y: [0; 256],
            u: [0; 256],
            v: [0; 256],
        }
    }
}

fn parse_set(spec: &str) -> Result<[bool; 256], String> {
    let mut set = [false; 256];
    if spec.is_empty() {
        return Err("an empty value list".into());
    }
    for part in spec.split(',') {
        let (a, b) = match part.split_once('-') {
            Some((a, b)) => (a, b),
            None => (part, part),
        };
        let num = |s: &str| {
            s.trim()
                .parse::<u16>()
                .ok()
                .filter(|v| *v <= 255)
                .ok_or_else(|| format!("{s:?} is not a value in 0..=255"))
        };
        let (a, b) = (num(a)?, num(b)?);
        if a > b {
            return Err(format!(
                "range {part:?} runs backwards; write the smaller value first"
            ));
        }
        for v in a..=b {
            set[v as usize] = true;
        }
    }
    Ok(set)
}

fn format_set(table: &[u32; 256], bit: u32) -> String {
    let mut out = String::new();
    let mut v = 0usize;
    while v < 256 {
        if table[v] & bit != 0 {
            let start = v;
            while v + 1 < 256 && table[v + 1] & bit != 0 {
                v += 1;
            }
            if !out.is_empty() {
                out.push(',');
            }
            if start == v {
                let _ = write!(out, "{start}");
            } else {
                let _ = write!(out, "{start}-{v}");
            }
        }
        v += 1;
    }
    out
}

impl ColorTable {
    /// The table with only the classes `keep` names, in their order (the bits of each
    /// code value renumbered): a tracker looking for the rig's blobs spends neither its
    /// time nor its blob budget on colours the rig does not use.
    pub fn only(&self, keep: impl Fn(&str) -> bool) -> ColorTable {
        let kept: Vec<usize> = (0..self.classes.len())
            .filter(|&i| keep(&self.classes[i].name))
            .collect();
        let remap = |bits: u32| -> u32 {
            kept.iter()
                .enumerate()
                .filter(|(_, old)| bits & (1 << **old) != 0)
                .fold(0, |acc, (new, _)| acc | (1 << new))
        };
        ColorTable {
            classes: kept.iter().map(|&i| self.classes[i].clone()).collect(),
            y: self.y.map(remap),
            u: self.u.map(remap),
            v: self.v.map(remap),
        }
    }

    /// Matches the table's classes to the rig's blobs by name: for each class of the table,
    /// the wire index (`Blob::class`, the blob's number − 1) of the blob of that colour, or
    /// `None` for a class the layout does not use. The order of the table's classes does not
    /// matter; a blob of the layout with no class of its name in the table is an error (the
    /// tracker could never report it).
    pub fn layout_classes(&self, layout: &Layout) -> Result<Vec<Option<u8>>, String> {
        for b in &layout.blobs {
            if !self.classes.iter().any(|c| c.name == b.name) {
                return Err(format!(
                    "blob {} of the rig is colour {:?}, which the table has no class for (its classes: {}); add a class of that name or change the rig",
                    b.number,
                    b.name,
                    self.classes
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
            }
        }
        Ok(self
            .classes
            .iter()
            .map(|c| layout.by_name(&c.name).map(|b| b.class))
            .collect())
    }

    /// Reads a table file.
    pub fn load(path: &Path) -> Result<Self, TableError> {
        let text = std::fs::read_to_string(path).map_err(|e| TableError {
            file: path.display().to_string(),
            line: 0,
            message: format!("cannot read the colour table: {e}"),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a table; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, TableError> {
        let err = |line: usize, message: String| TableError {
            file: file.into(),
            line,
            message,
        };
        let mut t = ColorTable::default();
        let mut header = false;
        let mut default_min_area = 12u32;
        let mut class_lines: Vec<(usize, ClassDef, Option<u32>)> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let n = i + 1;
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let mut words = line.split_whitespace();
            let keyword = words.next().unwrap_or("");
            if !header {
                if keyword != "dualcam-colortable" {
                    return Err(err(
                        n,
                        "the first statement must be `dualcam-colortable 1`".into(),
                    ));
                }
                match words.next() {
                    Some("1") => {}
                    other => {
                        return Err(err(
                            n,
                            format!(
                                "format version {other:?} is not supported; this build reads version 1"
                            ),
                        ));
                    }
                }
                header = true;
                continue;
            }
            match keyword {
                "min-area" => {
                    default_min_area = words
                        .next()
                        .and_then(|w| w.parse().ok())
                        .ok_or_else(|| err(n, "min-area needs a whole number of pixels".into()))?;
                }
                "class" => {
                    if t.classes.len() + class_lines.len() >= MAX_CLASSES {
                        return Err(err(n, format!("more than {MAX_CLASSES} classes")));
                    }
                    let name = words.next().ok_or_else(|| {
                        err(
                            n,
                            "a class needs a name, e.g. `class red y=… u=… v=…`".into(),
                        )
                    })?;
                    if !name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
                        || name.contains('=')
                    {
                        return Err(err(
                            n,
                            format!("class name {name:?}: use letters, digits, - and _"),
                        ));
                    }
                    if class_lines.iter().any(|(_, c, _)| c.name == name) {
                        return Err(err(n, format!("class {name:?} is defined twice")));
                    }
                    let bit = 1u32 << class_lines.len();
                    let mut seen = [false; 3];
                    let mut own_min = None;
                    for w in words {
                        let Some((key, val)) = w.split_once('=') else {
                            return Err(err(
                                n,
                                format!("{w:?}: expected key=value (y=, u=, v=, min-area=)"),
                            ));
                        };
                        let channel = match key {
                            "y" => 0,
                            "u" => 1,
                            "v" => 2,
                            "min-area" => {
                                own_min = Some(val.parse().map_err(|_| {
                                    err(n, format!("min-area={val:?}: a whole number of pixels"))
                                })?);
                                continue;
                            }
                            other => {
                                return Err(err(
                                    n,
                                    format!("unknown key {other:?} (y, u, v, min-area)"),
                                ));
                            }
                        };
                        if seen[channel] {
                            return Err(err(n, format!("{key}= given twice")));
                        }
                        seen[channel] = true;
                        let set =
                            parse_set(val).map_err(|m| err(n, format!("{key}={val}: {m}")))?;
                        let target = match channel {
                            0 => &mut t.y,
                            1 => &mut t.u,
                            _ => &mut t.v,
                        };
                        for (v, on) in set.iter().enumerate() {
                            if *on {
                                target[v] |= bit;
                            }
                        }
                    }
                    if let Some(missing) = ["y", "u", "v"].iter().zip(seen).find(|(_, s)| !s) {
                        return Err(err(n, format!("class {name}: {}= is missing", missing.0)));
                    }
                    class_lines.push((
                        n,
                        ClassDef {
                            name: name.into(),
                            min_area: 0,
                        },
                        own_min,
                    ));
                }
                other => {
                    return Err(err(
                        n,
                        format!("unknown statement {other:?} (class, min-area)"),
                    ));
                }
            }
        }
        if !header {
            return Err(err(
                1,
                "empty table: the first statement must be `dualcam-colortable 1`".into(),
            ));
        }
        if class_lines.is_empty() {
            return Err(err(
                text.lines().count().max(1),
                "the table defines no class".into(),
            ));
        }
        t.classes = class_lines
            .into_iter()
            .map(|(_, mut c, own)| {
                c.min_area = own.unwrap_or(default_min_area);
                c
            })
            .collect();
        Ok(t)
    }

    /// The table as text in the file format.
    pub fn to_text(&self, comment: &str) -> String {
        let mut out = String::new();
        for line in comment.lines() {
            let _ = writeln!(out, "# {line}");
        }
        out.push_str("dualcam-colortable 1\n");
        for (i, c) in self.classes.iter().enumerate() {
            let bit = 1u32 << i;
            let _ = writeln!(
                out,
                "class {} y={} u={} v={} min-area={}",
                c.name,
                format_set(&self.y, bit),
                format_set(&self.u, bit),
                format_set(&self.v, bit),
                c.min_area
            );
        }
        out
    }

    /// The class mask of a (Y, U, V) value.
    #[inline]
    pub fn classify(&self, y: u8, u: u8, v: u8) -> u32 {
        self.y[y as usize] & self.u[u as usize] & self.v[v as usize]
    }

    /// The index of a class by name.
    pub fn class_index(&self, name: &str) -> Option<usize> {
        self.classes.iter().position(|c| c.name == name)
    }

    /// Per class, the smallest box (Y, U, V min and max) containing its value sets, for
    /// trackers that only take boxes (the OpenCV baseline); `None` for an empty class.
    pub fn boxes(&self) -> Vec<Option<([u8; 3], [u8; 3])>> {
        (0..self.classes.len())
            .map(|i| {
                let bit = 1u32 << i;
                let span = |t: &[u32; 256]| {
                    let lo = t.iter().position(|w| w & bit != 0)?;
                    let hi = t.iter().rposition(|w| w & bit != 0)?;
                    Some((lo as u8, hi as u8))
                };
                let (y, u, v) = (span(&self.y)?, span(&self.u)?, span(&self.v)?);
                Some(([y.0, u.0, v.0], [y.1, u.1, v.1]))
            })
            .collect()
    }
}

/// Samples of one class for [`build`].
#[derive(Debug, Clone, Default)]
pub struct ClassSamples {
    pub name: String,
    pub yuv: Vec<(u8, u8, u8)>,
}

/// How a table is built from samples.
#[derive(Debug, Clone, Copy)]
pub struct BuildOptions {
    /// Values seen fewer times than this fraction of a class's samples are outliers.
    pub outlier_fraction: f64,
    /// Each kept range is widened by this many code values on both sides.
    pub margin: u8,
    /// Minimum blob area written into the table.
    pub min_area: u32,
}

impl Default for BuildOptions {
    fn default() -> Self {
        Self {
            outlier_fraction: 0.001,
            margin: 6,
            min_area: 12,
        }
    }
}

/// Builds a table from labelled samples (several images and lighting conditions, as the
/// paper does): per class and channel, the values seen more often than the outlier
/// fraction, widened by the margin. Returns the table and, per class, the fraction of its own
/// samples that it classifies and the fraction of every *other* class's samples it takes.
pub fn build(
    samples: &[ClassSamples],
    opt: BuildOptions,
) -> Result<(ColorTable, Vec<Vec<f64>>), String> {
    if samples.is_empty() || samples.len() > MAX_CLASSES {
        return Err(format!(
            "need 1 to {MAX_CLASSES} classes, got {}",
            samples.len()
        ));
    }
    let mut t = ColorTable::default();
    for (i, s) in samples.iter().enumerate() {
        if s.yuv.is_empty() {
            return Err(format!("class {:?} has no samples", s.name));
        }
        let bit = 1u32 << i;
        let mut hist = [[0u32; 256]; 3];
        for &(y, u, v) in &s.yuv {
            hist[0][y as usize] += 1;
            hist[1][u as usize] += 1;
            hist[2][v as usize] += 1;
        }
        let floor = (s.yuv.len() as f64 * opt.outlier_fraction).ceil() as u32;
        for (ch, target) in [&mut t.y, &mut t.u, &mut t.v].into_iter().enumerate() {
            for (v, &count) in hist[ch].iter().enumerate() {
                if count >= floor.max(1) {
                    let lo = v.saturating_sub(opt.margin as usize);
                    let hi = (v + opt.margin as usize).min(255);
                    for w in &mut target[lo..=hi] {
                        *w |= bit;
                    }
                }
            }
        }
        t.classes.push(ClassDef {
            name: s.name.clone(),
            min_area: opt.min_area,
        });
    }
    let confusion = samples
        .iter()
        .map(|s| {
            (0..samples.len())
                .map(|j| {
                    let bit = 1u32 << j;
                    s.yuv
                        .iter()
                        .filter(|&&(y, u, v)| t.classify(y, u, v) & bit != 0)
                        .count() as f64
                        / s.yuv.len() as f64
                })
                .collect()
        })
        .collect();
    Ok((t, confusion))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "# test\ndualcam-colortable 1\nmin-area 9\nclass red y=40-200 u=70-112 v=186-250\nclass blue y=30-150 u=180-240,250 v=90-130 min-area=30\n";

    #[test]
    fn a_table_parses_classifies_and_round_trips() {
        let t = ColorTable::parse(GOOD, "good.txt").unwrap();
        assert_eq!(t.classes.len(), 2);
        assert_eq!(t.classes[0].min_area, 9);
        assert_eq!(t.classes[1].min_area, 30);
        assert_eq!(t.classify(100, 90, 200), 0b01);
        assert_eq!(t.classify(100, 250, 100), 0b10);
        assert_eq!(t.classify(100, 245, 100), 0);
        let again = ColorTable::parse(&t.to_text("again"), "again.txt").unwrap();
        assert_eq!(again, t);
        assert_eq!(t.boxes()[1], Some(([30, 180, 90], [150, 250, 130])));
    }

    #[test]
    fn errors_name_the_file_and_line() {
        let cases = [
            ("class red y=1 u=1 v=1\n", 1, "first statement"),
            ("dualcam-colortable 2\n", 1, "version"),
            (
                "dualcam-colortable 1\nclass red y=1-300 u=1 v=1\n",
                2,
                "0..=255",
            ),
            (
                "dualcam-colortable 1\nclass red y=9-3 u=1 v=1\n",
                2,
                "backwards",
            ),
            (
                "dualcam-colortable 1\n\nclass red y=1 u=1\n",
                3,
                "v= is missing",
            ),
            (
                "dualcam-colortable 1\nclass red y=1 u=1 v=1\nclass red y=1 u=1 v=1\n",
                3,
                "twice",
            ),
            (
                "dualcam-colortable 1\nclass red y=1 u=1 v=1 w=4\n",
                2,
                "unknown key",
            ),
            ("dualcam-colortable 1\ncolour red\n", 2, "unknown statement"),
            ("dualcam-colortable 1\n", 1, "no class"),
        ];
        for (text, line, want) in cases {
            let e = ColorTable::parse(text, "t.txt").unwrap_err();
            assert_eq!(e.line, line, "{text:?}: {e}");
            assert!(e.to_string().starts_with(&format!("t.txt:{line}: ")), "{e}");
            assert!(e.message.contains(want), "{text:?}: {e}");
        }
        let e = ColorTable::load(Path::new("/no/table.txt")).unwrap_err();
        assert!(e.to_string().contains("/no/table.txt"), "{e}");
    }

    #[test]
    fn a_built_table_takes_its_samples_and_reports_confusion() {
        let red = ClassSamples {
            name: "red".into(),
            yuv: (0..500)
                .map(|i| (80 + (i % 10) as u8, 100, 210 + (i % 5) as u8))
                .collect(),
        };
        let blue = ClassSamples {
            name: "blue".into(),
            yuv: (0..500).map(|i| (60 + (i % 10) as u8, 220, 110)).collect(),
        };
        let (t, conf) = build(&[red, blue], BuildOptions::default()).unwrap();
        assert_eq!(conf[0][0], 1.0);
        assert_eq!(conf[1][1], 1.0);
        assert_eq!(conf[0][1], 0.0);
        assert_eq!(t.classify(85, 100, 212), 1);
        assert_eq!(t.classify(85, 128, 128), 0);
    }

    #[test]
    fn classes_are_matched_to_the_layout_by_name_whatever_their_order() {
        let ok = ColorTable::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/colors/sim.txt"
        )))
        .unwrap();
        let layout = Layout::paper();
        let direct = ok.layout_classes(&layout).unwrap();
        assert_eq!(
            &direct[..6],
            &[Some(0), Some(1), Some(2), Some(3), Some(4), Some(5)]
        );
        // red and magenta swapped in the table: each still maps to its blob
        let mut swapped = ok.clone();
        swapped.classes.swap(0, 1);
        let m = swapped.layout_classes(&layout).unwrap();
        assert_eq!((m[0], m[1]), (Some(1), Some(0)));
        // a class the layout does not use maps to nothing
        let mut extra = ok.clone();
        extra.classes[2].name = "orange".into();
        let e = extra.layout_classes(&layout).unwrap_err();
        assert!(e.contains("blob 3") && e.contains("\"green\""), "{e}");
        let mut more = ok.clone();
        let mut orange = more.classes[2].clone();
        orange.name = "orange".into();
        more.classes.push(orange);
        assert_eq!(*more.layout_classes(&layout).unwrap().last().unwrap(), None);
        // keeping only the layout's classes: same verdict on every colour, renumbered
        let only = swapped.only(|n| layout.by_name(n).is_some());
        assert_eq!(only.classes.len(), 6);
        for (y, u, v) in [(100u8, 100u8, 200u8), (85, 170, 190), (120, 60, 80)] {
            let names = |t: &ColorTable| -> Vec<String> {
                let bits = t.classify(y, u, v);
                (0..t.classes.len())
                    .filter(|i| bits & (1 << i) != 0)
                    .map(|i| t.classes[i].name.clone())
                    .collect()
            };
            assert_eq!(names(&swapped), names(&only));
        }
    }
}
