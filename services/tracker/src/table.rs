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
use dualcam_model::color::{relit, yuv_to_rgb};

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

/// A blob of the rig whose colour the table has no class for ([`ColorTable::layout_classes`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "blob {blob} of the rig is colour {colour:?}, which the table has no class for (its classes: {}); add a class of that name or change the rig",
    classes.join(", ")
)]
pub struct NoClass {
    pub blob: u8,
    pub colour: String,
    pub classes: Vec<String>,
}

/// Samples a table cannot be built from ([`build`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BuildError {
    #[error("need 1 to {MAX_CLASSES} classes, got {0}")]
    ClassCount(usize),
    #[error("class {0:?} has no samples")]
    NoSamples(String),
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
    pub fn layout_classes(&self, layout: &Layout) -> Result<Vec<Option<u8>>, NoClass> {
        for b in &layout.blobs {
            if !self.classes.iter().any(|c| c.name == b.name) {
                return Err(NoClass {
                    blob: b.number,
                    colour: b.name.clone(),
                    classes: self.classes.iter().map(|c| c.name.clone()).collect(),
                });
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

/// A pixel's (Y, U, V).
pub type Yuv = (u8, u8, u8);

/// Samples of one class for [`build`], grouped by the lighting level (or the image, or the
/// frame) they were taken under.
#[derive(Debug, Clone, Default)]
pub struct ClassSamples {
    pub name: String,
    /// The samples of each level.
    pub levels: Vec<Vec<(u8, u8, u8)>>,
}

impl ClassSamples {
    /// Every sample, of every level.
    pub fn all(&self) -> impl Iterator<Item = &(u8, u8, u8)> {
        self.levels.iter().flatten()
    }

    /// How many samples there are.
    pub fn len(&self) -> usize {
        self.levels.iter().map(Vec::len).sum()
    }

    /// There are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The samples of `level`, which is made (empty) if it is not there yet.
    pub fn level(&mut self, level: usize) -> &mut Vec<(u8, u8, u8)> {
        if self.levels.len() <= level {
            self.levels.resize(level + 1, Vec::new());
        }
        &mut self.levels[level]
    }
}

/// How a table is built from samples.
#[derive(Debug, Clone, Copy)]
pub struct BuildOptions {
    /// Values seen fewer times than this fraction of a level's samples are outliers.
    pub outlier_fraction: f64,
    /// Each kept range is widened by this many code values on both sides.
    pub margin: u8,
    /// Minimum blob area written into the table.
    pub min_area: u32,
    /// Take the lighting between each pair of sampled levels too: the dimmer level's samples
    /// relit ([`relit`]) in steps up to the brighter one's light (on by default; off, the
    /// gaps are only reported).
    pub interpolate: bool,
}

impl Default for BuildOptions {
    fn default() -> Self {
        Self {
            outlier_fraction: 0.001,
            margin: 6,
            min_area: 12,
            interpolate: true,
        }
    }
}

/// What [`build`] found besides the table.
#[derive(Debug, Clone, PartialEq)]
pub struct BuildReport {
    /// Per class, the fraction of its own samples it classifies (`[i][i]`) and of every
    /// other class's samples it takes (`[j][i]`: class j's samples taken by class i).
    pub confusion: Vec<Vec<f64>>,
    /// Per class and channel (Y, U, V), the value ranges between the lowest and the highest
    /// value the samples reached (widened by the margin) that no sample reached: the holes
    /// lighting between the sampled levels would fall into without interpolation.
    pub gaps: Vec<[Vec<(u8, u8)>; 3]>,
    /// The same, left in the table (with interpolation, what it did not fill).
    pub holes: Vec<[Vec<(u8, u8)>; 3]>,
    /// Per class, the light of each sampled level relative to its dimmest, in order.
    pub light: Vec<Vec<f64>>,
}

fn ranges_text(ranges: &[[Vec<(u8, u8)>; 3]], i: usize) -> String {
    let mut out = Vec::new();
    for (ch, list) in ["y", "u", "v"].iter().zip(&ranges[i]) {
        if list.is_empty() {
            continue;
        }
        let list: Vec<String> = list
            .iter()
            .map(|&(a, b)| {
                if a == b {
                    a.to_string()
                } else {
                    format!("{a}-{b}")
                }
            })
            .collect();
        out.push(format!("{ch}={}", list.join(",")));
    }
    out.join(" ")
}

impl BuildReport {
    /// The gaps of class `i` as `y=a-b,c u=… v=…` (empty when it has none).
    pub fn gaps_text(&self, i: usize) -> String {
        ranges_text(&self.gaps, i)
    }

    /// The holes left in class `i`, in the same form.
    pub fn holes_text(&self, i: usize) -> String {
        ranges_text(&self.holes, i)
    }
}

/// The runs of `false` strictly inside the first and last `true` of `set`.
fn inner_gaps(set: &[bool; 256]) -> Vec<(u8, u8)> {
    let (Some(first), Some(last)) = (set.iter().position(|&b| b), set.iter().rposition(|&b| b))
    else {
        return Vec::new();
    };
    let mut gaps = Vec::new();
    let mut v = first;
    while v <= last {
        if !set[v] {
            let start = v;
            while !set[v + 1] {
                v += 1;
            }
            gaps.push((start as u8, v as u8));
        }
        v += 1;
    }
    gaps
}

/// Marks in `kept` the values of each channel seen in `level` more often than the outlier
/// fraction, widened by the margin.
fn keep_level(
    kept: &mut [[bool; 256]; 3],
    level: impl ExactSizeIterator<Item = (u8, u8, u8)>,
    opt: &BuildOptions,
) {
    let n = level.len();
    let mut hist = [[0u32; 256]; 3];
    for (y, u, v) in level {
        hist[0][y as usize] += 1;
        hist[1][u as usize] += 1;
        hist[2][v as usize] += 1;
    }
    let floor = ((n as f64 * opt.outlier_fraction).ceil() as u32).max(1);
    for ch in 0..3 {
        for (v, &count) in hist[ch].iter().enumerate() {
            if count >= floor {
                let lo = v.saturating_sub(opt.margin as usize);
                let hi = (v + opt.margin as usize).min(255);
                kept[ch][lo..=hi].iter_mut().for_each(|k| *k = true);
            }
        }
    }
}

/// The median of each RGB channel of a level's samples.
fn median_rgb(level: &[(u8, u8, u8)]) -> [f64; 3] {
    let mut ch: [Vec<u8>; 3] = Default::default();
    for &(y, u, v) in level {
        let c = yuv_to_rgb(y, u, v);
        ch[0].push(c.0);
        ch[1].push(c.1);
        ch[2].push(c.2);
    }
    ch.map(|mut c| {
        c.sort_unstable();
        f64::from(c[c.len() / 2])
    })
}

/// How much more light `bright` saw than `dim`: the ratio of their medians in the channel
/// that is strongest in `dim` and not clipped in `bright` (clipped channels stop growing),
/// else the largest ratio of any channel.
fn light_ratio(dim: &[f64; 3], bright: &[f64; 3]) -> f64 {
    let ratio = |c: usize| bright[c] / dim[c].max(1.0);
    (0..3)
        .filter(|&c| bright[c] < 245.0 && dim[c] >= 8.0)
        .max_by(|&a, &b| dim[a].total_cmp(&dim[b]))
        .map(ratio)
        .unwrap_or_else(|| (0..3).map(ratio).fold(1.0, f64::max))
}

/// Relit copies of a level made per step, at most.
const RELIT_SAMPLES: usize = 4000;
/// Light step between relit copies (2 %).
const RELIT_STEP: f64 = 0.02;

/// Builds a table from labelled samples (several images under several lighting levels, as
/// the paper does). Per class and channel: in each level, the values seen more often than
/// the outlier fraction of that level's samples, widened by the margin. With interpolation,
/// between each pair of consecutive levels (ordered by light) the dimmer one's samples are
/// relit in 2 % steps up to the brighter one's light and taken the same way, so that no hole
/// opens between sampled brightnesses, clipping included. Returns the table and what the
/// samples showed ([`BuildReport`]).
pub fn build(
    samples: &[ClassSamples],
    opt: BuildOptions,
) -> Result<(ColorTable, BuildReport), BuildError> {
    if samples.is_empty() || samples.len() > MAX_CLASSES {
        return Err(BuildError::ClassCount(samples.len()));
    }
    let mut t = ColorTable::default();
    let (mut gaps, mut holes, mut light) = (Vec::new(), Vec::new(), Vec::new());
    for (i, s) in samples.iter().enumerate() {
        if s.is_empty() {
            return Err(BuildError::NoSamples(s.name.clone()));
        }
        let bit = 1u32 << i;
        let mut levels: Vec<(&[Yuv], [f64; 3])> = s
            .levels
            .iter()
            .filter(|l| !l.is_empty())
            .map(|l| (l.as_slice(), median_rgb(l)))
            .collect();
        levels.sort_by(|a, b| a.1.iter().sum::<f64>().total_cmp(&b.1.iter().sum::<f64>()));
        let mut kept = [[false; 256]; 3];
        for (level, _) in &levels {
            keep_level(&mut kept, level.iter().copied(), &opt);
        }
        let seen = kept;
        let mut rel = vec![1.0];
        for pair in levels.windows(2) {
            let k = light_ratio(&pair[0].1, &pair[1].1).max(1.0);
            rel.push(rel.last().copied().unwrap_or(1.0) * k);
            if !opt.interpolate || k <= 1.0 + RELIT_STEP {
                continue;
            }
            let dim = pair[0].0;
            let stride = dim.len().div_ceil(RELIT_SAMPLES);
            let steps = ((k - 1.0) / RELIT_STEP).ceil() as usize;
            for step in 1..steps {
                let gain = 1.0 + (k - 1.0) * step as f64 / steps as f64;
                let relit_level: Vec<(u8, u8, u8)> = dim
                    .iter()
                    .step_by(stride)
                    .map(|&(y, u, v)| relit(y, u, v, gain))
                    .collect();
                keep_level(&mut kept, relit_level.into_iter(), &opt);
            }
        }
        gaps.push(seen.map(|set| inner_gaps(&set)));
        holes.push(kept.map(|set| inner_gaps(&set)));
        light.push(rel);
        for (ch, target) in [&mut t.y, &mut t.u, &mut t.v].into_iter().enumerate() {
            for (w, _) in target.iter_mut().zip(kept[ch]).filter(|(_, k)| *k) {
                *w |= bit;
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
                    s.all()
                        .filter(|&&(y, u, v)| t.classify(y, u, v) & bit != 0)
                        .count() as f64
                        / s.len() as f64
                })
                .collect()
        })
        .collect();
    Ok((
        t,
        BuildReport {
            confusion,
            gaps,
            holes,
            light,
        },
    ))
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
            levels: vec![
                (0..500)
                    .map(|i| (80 + (i % 10) as u8, 100, 210 + (i % 5) as u8))
                    .collect(),
            ],
        };
        let blue = ClassSamples {
            name: "blue".into(),
            levels: vec![(0..500).map(|i| (60 + (i % 10) as u8, 220, 110)).collect()],
        };
        let (t, report) = build(&[red, blue], BuildOptions::default()).unwrap();
        let conf = report.confusion;
        assert_eq!(conf[0][0], 1.0);
        assert_eq!(conf[1][1], 1.0);
        assert_eq!(conf[0][1], 0.0);
        assert_eq!(t.classify(85, 100, 212), 1);
        assert_eq!(t.classify(85, 128, 128), 0);
    }

    #[test]
    fn lighting_between_the_sampled_levels_is_interpolated_and_the_gaps_reported() {
        use dualcam_model::camera::Rgb;
        use dualcam_model::color::rgb_to_yuv;
        // one red surface under three lights; the brightest clips its red channel
        let under = |gain: f64| -> Vec<(u8, u8, u8)> {
            (0..300)
                .map(|i| {
                    let c = |v: f64| (v * gain + (i % 5) as f64).min(255.0) as u8;
                    rgb_to_yuv(Rgb(c(180.0), c(40.0), c(50.0)))
                })
                .collect()
        };
        let red = ClassSamples {
            name: "red".into(),
            levels: vec![under(1.0), under(0.4), under(1.8)],
        };
        let off = BuildOptions {
            interpolate: false,
            ..BuildOptions::default()
        };
        let (holey, report) = build(std::slice::from_ref(&red), off).unwrap();
        assert!(!report.gaps[0][0].is_empty(), "{:?}", report.gaps);
        assert_eq!(report.gaps, report.holes);
        assert!(
            report.gaps_text(0).starts_with("y="),
            "{}",
            report.gaps_text(0)
        );
        // the light of each level against the dimmest: 1, 2.5, 4.5 (from the unclipped G)
        let l = &report.light[0];
        assert!(
            (l[1] - 2.5).abs() < 0.1 && (l[2] - 4.5).abs() < 0.2,
            "{l:?}"
        );
        let (full, report) = build(&[red], BuildOptions::default()).unwrap();
        assert_eq!(
            report.holes[0],
            [vec![], vec![], vec![]],
            "{:?}",
            report.holes
        );
        // every light between the dimmest and the brightest is taken, the clipped ones too,
        // and the table holds no hole there
        let mut missed_holey = 0;
        for step in 0..=70 {
            let gain = 0.4 + 1.4 * f64::from(step) / 70.0;
            for (y, u, v) in under(gain) {
                assert_eq!(full.classify(y, u, v), 1, "gain {gain}: {:?}", (y, u, v));
                missed_holey += usize::from(holey.classify(y, u, v) == 0);
            }
        }
        assert!(missed_holey > 1000, "{missed_holey}");
        // a far dimmer or a grey surface is not taken
        let (y, u, v) = rgb_to_yuv(Rgb(30, 8, 9));
        assert_eq!(full.classify(y, u, v), 0);
        let (y, u, v) = rgb_to_yuv(Rgb(120, 120, 120));
        assert_eq!(full.classify(y, u, v), 0);
        // a level of few samples is not dropped as the outliers of a large one
        let few = ClassSamples {
            name: "red".into(),
            levels: vec![under(0.4).repeat(20), under(1.8)[..5].to_vec()],
        };
        let (t, _) = build(&[few], BuildOptions::default()).unwrap();
        let (y, u, v) = under(1.8)[0];
        assert_eq!(t.classify(y, u, v), 1);
    }

    #[test]
    fn a_table_is_not_built_from_no_classes_or_a_class_without_samples() {
        let opt = BuildOptions::default();
        assert_eq!(build(&[], opt).unwrap_err(), BuildError::ClassCount(0));
        let empty = ClassSamples {
            name: "blue".into(),
            levels: vec![Vec::new()],
        };
        assert_eq!(
            build(&[empty], opt).unwrap_err(),
            BuildError::NoSamples("blue".into())
        );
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
        assert_eq!((e.blob, e.colour.as_str()), (3, "green"));
        let e = e.to_string();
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
