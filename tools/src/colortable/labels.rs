//! Labelled regions of frames: where a colour class's samples come from in real footage.
//!
//! A labels file is TOML, one `[[label]]` per region:
//!
//! ```toml
//! [[label]]
//! class = "red"               # the colour class (the rig's blob colours: red, magenta, …)
//! file = "footage/dim.mp4"    # a video or an image, relative to this file
//! frame = 30                  # the video's frame, from 0 (default 0; 0 for an image)
//! rect = [312, 200, 10, 8]    # x, y, width, height in pixels, inside one blob …
//! # circle = [317, 204, 5]    # … or a centre and a radius
//! level = "dim"               # optional: the lighting level (default: the file and frame)
//! ```

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use dualcam_camera::source::Capture;
use dualcam_tracker::table::ClassSamples;
use serde::Deserialize;

/// One labelled region.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Label {
    /// The colour class.
    pub class: String,
    /// The video or image.
    pub file: PathBuf,
    /// The video's frame, from 0.
    #[serde(default)]
    pub frame: u32,
    /// x, y, width, height, px.
    pub rect: Option<[u32; 4]>,
    /// Centre x, y and radius, px.
    pub circle: Option<[f64; 3]>,
    /// The lighting level (default: the file and the frame).
    pub level: Option<String>,
    /// Where it was written, for errors (`labels.toml label 3`, `--sample …`).
    #[serde(skip)]
    pub origin: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LabelsFile {
    label: Vec<Label>,
}

impl Label {
    /// `CLASS:FILE[#FRAME]:X,Y,W,H` or `CLASS:FILE[#FRAME]:@X,Y,R`.
    pub fn parse_spec(spec: &str) -> anyhow::Result<Label> {
        let origin = format!("--sample {spec}");
        let mut parts = spec.splitn(2, ':');
        let (Some(class), Some(rest)) = (parts.next(), parts.next()) else {
            bail!("{origin}: write CLASS:FILE[#FRAME]:X,Y,W,H or CLASS:FILE[#FRAME]:@X,Y,R");
        };
        let Some((file, region)) = rest.rsplit_once(':') else {
            bail!("{origin}: write CLASS:FILE[#FRAME]:X,Y,W,H or CLASS:FILE[#FRAME]:@X,Y,R");
        };
        let (file, frame) = match file.rsplit_once('#') {
            Some((f, n)) => (
                f,
                n.parse::<u32>().with_context(|| {
                    format!("{origin}: the frame after # must be a whole number from 0")
                })?,
            ),
            None => (file, 0),
        };
        let mut label = Label {
            class: class.to_string(),
            file: file.into(),
            frame,
            rect: None,
            circle: None,
            level: None,
            origin: origin.clone(),
        };
        if let Some(circle) = region.strip_prefix('@') {
            let nums: Vec<f64> = circle
                .split(',')
                .map(|v| v.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("{origin}: @X,Y,R must be numbers"))?;
            let [x, y, r] = nums[..] else {
                bail!("{origin}: a circle needs three numbers @X,Y,R");
            };
            label.circle = Some([x, y, r]);
        } else {
            let nums: Vec<u32> = region
                .split(',')
                .map(|v| v.trim().parse::<u32>())
                .collect::<Result<_, _>>()
                .with_context(|| format!("{origin}: X,Y,W,H must be whole numbers from 0"))?;
            let [x, y, w, h] = nums[..] else {
                bail!("{origin}: the rectangle needs four numbers X,Y,W,H");
            };
            label.rect = Some([x, y, w, h]);
        }
        label.check()?;
        Ok(label)
    }

    fn check(&self) -> anyhow::Result<()> {
        let o = &self.origin;
        if self.class.is_empty() {
            bail!(
                "{o}: the class is empty: name a colour (red, magenta, green, blue, yellow, cyan)"
            );
        }
        match (self.rect, self.circle) {
            (Some(_), Some(_)) | (None, None) => {
                bail!("{o}: give either rect = [x, y, w, h] or circle = [x, y, r]")
            }
            (Some([_, _, w, h]), None) if w == 0 || h == 0 => {
                bail!("{o}: the rectangle is empty (width and height from 1)")
            }
            (None, Some(c)) if c.iter().any(|v| !v.is_finite()) || c[2] <= 0.0 => {
                bail!("{o}: the circle needs finite numbers and a positive radius")
            }
            _ => Ok(()),
        }
    }

    /// The pixels of a `width`×`height` frame inside the region, or why there are none.
    fn pixels(&self, width: u32, height: u32) -> anyhow::Result<Vec<(u32, u32)>> {
        let o = &self.origin;
        let mut out = Vec::new();
        if let Some([x, y, w, h]) = self.rect {
            if u64::from(x) + u64::from(w) > u64::from(width)
                || u64::from(y) + u64::from(h) > u64::from(height)
            {
                bail!(
                    "{o}: the rectangle {x},{y} {w}x{h} is outside the {width}x{height} frame of {}",
                    self.file.display()
                );
            }
            for row in y..y + h {
                out.extend((x..x + w).map(|col| (col, row)));
            }
        }
        if let Some([cx, cy, r]) = self.circle {
            if cx - r < 0.0
                || cy - r < 0.0
                || cx + r > f64::from(width) - 1.0
                || cy + r > f64::from(height) - 1.0
            {
                bail!(
                    "{o}: the circle at {cx},{cy} of radius {r} is outside the {width}x{height} frame of {}",
                    self.file.display()
                );
            }
            for row in (cy - r).floor() as u32..=(cy + r).ceil() as u32 {
                for col in (cx - r).floor() as u32..=(cx + r).ceil() as u32 {
                    if (f64::from(col) - cx).hypot(f64::from(row) - cy) <= r {
                        out.push((col, row));
                    }
                }
            }
            if out.is_empty() {
                bail!("{o}: the circle holds no pixel centre; make it larger");
            }
        }
        Ok(out)
    }

    fn level_key(&self) -> String {
        self.level
            .clone()
            .unwrap_or_else(|| format!("{}#{}", self.file.display(), self.frame))
    }
}

/// Reads a labels file; the files it names are taken relative to its directory.
pub fn load(path: &Path) -> anyhow::Result<Vec<Label>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the labels file {}", path.display()))?;
    let parsed: LabelsFile = toml::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "labels file {}: {e}\nwrite one [[label]] per region: class, file, frame, rect = [x, y, w, h] or circle = [x, y, r], level",
            path.display()
        )
    })?;
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut labels = parsed.label;
    if labels.is_empty() {
        bail!("labels file {} holds no [[label]]", path.display());
    }
    for (i, l) in labels.iter_mut().enumerate() {
        l.origin = format!(
            "labels file {} label {} ({})",
            path.display(),
            i + 1,
            l.class
        );
        if l.file.is_relative() {
            l.file = dir.join(&l.file);
        }
        l.check()?;
    }
    Ok(labels)
}

/// The samples of every label, by class (in order of first appearance) and level, read
/// through the camera service's own `file:` source.
pub fn samples(labels: &[Label]) -> anyhow::Result<Vec<ClassSamples>> {
    let mut classes: Vec<ClassSamples> = Vec::new();
    let mut levels: HashMap<String, usize> = HashMap::new();
    // file → frame → the labels on it
    let mut by_file: BTreeMap<&Path, BTreeMap<u32, Vec<&Label>>> = BTreeMap::new();
    for l in labels {
        by_file
            .entry(&l.file)
            .or_default()
            .entry(l.frame)
            .or_default()
            .push(l);
    }
    let mut buf = vec![0u8; 640 * 480 * 2];
    for (file, frames) in by_file {
        let image = Capture::is_image(file);
        let mut src = if image {
            Capture::images(vec![file.to_path_buf()])
        } else {
            Capture::file(file, None, false)
        }
        .map_err(|e| {
            anyhow::anyhow!(
                "{}: {e}",
                frames.values().flatten().next().map_or("", |l| &l.origin)
            )
        })?;
        let last = *frames
            .keys()
            .next_back()
            .expect("a file is listed with a frame");
        if image && last > 0 {
            let l = frames[&last][0];
            bail!(
                "{}: {} is an image: its only frame is 0",
                l.origin,
                file.display()
            );
        }
        for n in 0..=last {
            let got = src.read(&mut buf, 0)?;
            let Some(c) = got else {
                let l = frames[&last][0];
                bail!(
                    "{}: {} has only {n} frames; frame {last} is past its end",
                    l.origin,
                    file.display()
                );
            };
            let Some(on_frame) = frames.get(&n) else {
                continue;
            };
            let w = c.width as usize;
            for l in on_frame {
                let level = {
                    let next = levels.len();
                    *levels.entry(l.level_key()).or_insert(next)
                };
                let entry = match classes.iter().position(|s| s.name == l.class) {
                    Some(i) => &mut classes[i],
                    None => {
                        classes.push(ClassSamples {
                            name: l.class.clone(),
                            levels: Vec::new(),
                        });
                        classes.last_mut().expect("just pushed")
                    }
                };
                let out = entry.level(level);
                for (x, y) in l.pixels(c.width, c.height)? {
                    let (x, y) = (x as usize, y as usize);
                    let pair = (y * w + (x & !1)) * 2;
                    out.push((buf[(y * w + x) * 2], buf[pair + 1], buf[pair + 3]));
                }
            }
        }
    }
    Ok(classes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_what_to_write() {
        let r = Label::parse_spec("red:clip.mp4#12:10,20,5,6").unwrap();
        assert_eq!(
            (r.class.as_str(), r.frame, r.rect),
            ("red", 12, Some([10, 20, 5, 6]))
        );
        let c = Label::parse_spec("blue:a.png:@30,40,4.5").unwrap();
        assert_eq!((c.frame, c.circle), (0, Some([30.0, 40.0, 4.5])));
        for (bad, says) in [
            ("red", "write CLASS:FILE"),
            ("red:a.png:1,2,3", "four numbers"),
            ("red:a.png#x:1,2,3,4", "whole number"),
            ("red:a.png:1,2,0,4", "empty"),
            ("red:a.png:@1,2,-3", "positive radius"),
            (":a.png:1,2,3,4", "class is empty"),
        ] {
            let e = Label::parse_spec(bad).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn regions_outside_the_frame_are_refused_and_circles_take_their_pixels() {
        let c = Label::parse_spec("red:a.png:@10,10,2").unwrap();
        let px = c.pixels(64, 48).unwrap();
        assert_eq!(px.len(), 13);
        assert!(px.contains(&(12, 10)) && !px.contains(&(12, 11)));
        let e = Label::parse_spec("red:a.png:60,40,8,4")
            .unwrap()
            .pixels(64, 48);
        assert!(
            e.unwrap_err()
                .to_string()
                .contains("outside the 64x48 frame")
        );
    }

    #[test]
    fn a_labels_file_resolves_its_paths_and_names_its_bad_entries() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("labels.toml");
        std::fs::write(
            &p,
            "[[label]]\nclass = \"red\"\nfile = \"a.png\"\nrect = [1, 2, 3, 4]\n\n[[label]]\nclass = \"blue\"\nfile = \"b.mp4\"\nframe = 3\ncircle = [5, 6, 2]\nlevel = \"dim\"\n",
        )
        .unwrap();
        let l = load(&p).unwrap();
        assert_eq!(l[0].file, dir.path().join("a.png"));
        assert_eq!((l[1].frame, l[1].level_key()), (3, "dim".to_string()));
        std::fs::write(&p, "[[label]]\nclass = \"red\"\nfile = \"a.png\"\n").unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("label 1 (red)") && e.contains("rect"), "{e}");
        std::fs::write(
            &p,
            "[[label]]\nclass = \"red\"\nfile = \"a.png\"\nrectangle = [1, 2, 3, 4]\n",
        )
        .unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("rectangle") && e.contains("labels.toml"), "{e}");
        let e = samples(&[Label::parse_spec("red:/nonexistent/clip.mp4#2:1,1,2,2").unwrap()]);
        assert!(e.unwrap_err().to_string().contains("/nonexistent/clip.mp4"));
    }
}
