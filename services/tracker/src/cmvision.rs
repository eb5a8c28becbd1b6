//! A CMVision-class colour-blob tracker working directly on YUYV.
//!
//! Per frame: (1) classify every pixel by three table lookups and a bitwise AND (the pair of
//! pixels sharing U and V shares the `u & v` word, and a pair whose chroma belongs to no class
//! costs two loads); (2) run-length encode each row into runs of one class; (3) join runs of
//! the same class that overlap in consecutive rows with union-find (4-connectivity); (4) sum
//! each region's area, first and second moments and bounding box; (5) keep regions that pass
//! the class's minimum area, do not touch the image border (a cut blob's centroid is biased,
//! so it is reported missing rather than wrong), and are shaped like a filled ellipse (a blob
//! merged with another of its colour, or torn by an occluder, is not), then the largest
//! `max_per_class` per class, in class order, at most [`MAX_BLOBS`].
//!
//! A pixel in several classes counts for the lowest-numbered one. Nothing allocates per frame
//! once the buffers have grown to the frame's needs.

use dualcam_ipc::{BLOB_OCCLUDED, Blob, MAX_BLOBS, PIXEL_FORMAT_YUYV};

use crate::prefilter::Prefilter;
use crate::table::ColorTable;

/// The default [`TrackerConfig::max_asymmetry`]. A region is flagged as occluded when its
/// [`asymmetry`] is above this plus [`PIXEL_ASYMMETRY`]/√area: a whole disc's own pixel grid
/// makes it asymmetric by up to about 7/area^0.75 (0.52 at r = 3 px, 0.20 at 6 px, 0.066 at
/// 12 px, 0.014 at 40 px), and the bound stays above that at every radius of 2.5–40 px.
/// The rest is for the background: a disc drawn by OpenCV on a textured background, blurred,
/// has its anti-aliased edge pixels taken or not by what lies behind them, up to 0.12 above
/// the pixel term (its centroid then up to 0.8 px off). A disc cut by a chord at 0.6 r from
/// its centre (its centroid 0.13 r off) is flagged from r = 8 px, one cut at 0.8 r (0.048 r
/// off) at r = 40 px (see the tests here and in `dualcam`'s `drawn`).
pub const MAX_ASYMMETRY: f64 = 0.2;

/// The pixel-grid term of the occlusion bound: [`MAX_ASYMMETRY`] + this/√area.
pub const PIXEL_ASYMMETRY: f64 = 3.5;

/// Tracker settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// Blobs kept per class (the largest first).
    pub max_per_class: usize,
    /// Drop regions touching the image border.
    pub reject_border: bool,
    /// Largest relative departure of a region's area from that of the ellipse of the same
    /// second moments (0 disables the shape tests).
    pub shape_tolerance: f64,
    /// Largest ratio of a region's long axis to its short axis. A disc seen 51° off its
    /// normal is 1.6 times longer than wide; beyond that (or for two blobs of one colour
    /// run together) the centroid is no longer the disc's centre.
    pub max_aspect: f64,
    /// Largest [`asymmetry`] of a large region not flagged as occluded; the bound grows by
    /// [`PIXEL_ASYMMETRY`]/√area for small ones (0 disables the flag).
    pub max_asymmetry: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            max_per_class: 1,
            reject_border: true,
            shape_tolerance: 0.10,
            max_aspect: 1.6,
            max_asymmetry: MAX_ASYMMETRY,
        }
    }
}

/// A frame the tracker refuses, with what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("pixel format {0:#010x} is not YUYV")]
    Format(u32),
    #[error("frame size {width}x{height}: need an even width and both in 2..=4096")]
    Size { width: u32, height: u32 },
    #[error("stride {stride} is less than 2 x width {width}")]
    Stride { stride: u32, width: u32 },
    #[error("frame holds {len} bytes, stride x height needs {need}")]
    Length { len: usize, need: usize },
}

/// A connected region of one class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub class: u8,
    pub area: u32,
    /// Centroid, px (pixel centres at integer coordinates).
    pub u: f64,
    pub v: f64,
    /// First column, first row, last column, last row.
    pub bbox: [u16; 4],
    /// Area over the area of the ellipse of the same second moments (1 for a filled ellipse).
    pub fill: f64,
    /// Departure from central symmetry ([`asymmetry`]; 0 for an ellipse).
    pub asymmetry: f64,
    /// The region is an ellipse with a part cut away: a disc partly hidden by something in
    /// front of it, or partly outside its colour's range. Its centroid is not the disc's
    /// centre, so it is listed with [`BLOB_OCCLUDED`] set and the estimator does not use it.
    pub occluded: bool,
}

impl Region {
    /// The IPC form.
    pub fn to_blob(&self) -> Blob {
        Blob {
            class: self.class,
            u: self.u as f32,
            v: self.v as f32,
            area: self.area,
            bbox: self.bbox,
            flags: if self.occluded { BLOB_OCCLUDED } else { 0 },
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Run {
    x0: u16,
    x1: u16,
    y: u16,
    class: u8,
}

#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    area: u64,
    sx: u64,
    sy: u64,
    sxx: u64,
    syy: u64,
    sxy: u64,
    sxxx: u64,
    sxxy: u64,
    sxyy: u64,
    syyy: u64,
    x0: u16,
    y0: u16,
    x1: u16,
    y1: u16,
}

/// Statistics of a frame's tracking, for diagnostics and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameStats {
    pub runs: usize,
    pub regions: usize,
    pub rejected_small: usize,
    pub rejected_border: usize,
    pub rejected_shape: usize,
    /// Regions kept but flagged as partly occluded.
    pub flagged_occluded: usize,
}

/// The tracker: a colour table and reusable buffers.
pub struct Tracker {
    table: ColorTable,
    cfg: TrackerConfig,
    runs: Vec<Run>,
    parent: Vec<u32>,
    acc: Vec<Acc>,
    regions: Vec<Region>,
    /// The chroma prefilter, where the CPU runs it (see [`crate::prefilter`]).
    prefilter: Option<Prefilter>,
    /// Statistics of the last frame.
    pub stats: FrameStats,
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

/// Sum of x² for x in 0..=n.
fn sq_sum(n: u64) -> u64 {
    n * (n + 1) * (2 * n + 1) / 6
}

/// Sum of x³ for x in 0..=n.
fn cube_sum(n: u64) -> u64 {
    let t = n * (n + 1) / 2;
    t * t
}

/// How far a region is from central symmetry, from its second central moments `cov`
/// (xx, yy, xy, pixel extent included) and third central moments `third` (xxx, xxy, xyy,
/// yyy): once the region is whitened (z = Σ^(-1/2)·(p − μ), as a complex number), the length
/// of its first and third circular harmonics E[z·|z|²] and E[z³] together.
///
/// It is 0 for any centrally symmetric shape, and it is unchanged by an affine map.  So a
/// disc has 0 whatever its size and slant, and so do an ellipse, a motion-blurred disc and a
/// sheared one.  A disc with a part cut away by an occluder does not: a disc cut by a chord
/// at 0.9 r from its centre gives 0.12 (its centroid 0.018 r off), at 0.8 r 0.28 (0.048 r
/// off), at 0.6 r 0.59 (0.13 r off), and half a disc 1.2 (0.42 r off).
pub fn asymmetry(cov: [f64; 3], third: [f64; 4]) -> f64 {
    let [cxx, cyy, cxy] = cov;
    // Σ^(-1/2) from Σ's eigen-decomposition
    let half = (cxx + cyy) / 2.0;
    let spread = (((cxx - cyy) / 2.0).powi(2) + cxy * cxy).sqrt();
    let (l1, l2) = (half + spread, half - spread);
    if l2.is_nan() || l2 <= 1e-12 {
        return f64::INFINITY;
    }
    let theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let (c, s) = (theta.cos(), theta.sin());
    let (a, b) = (1.0 / l1.sqrt(), 1.0 / l2.sqrt());
    let w = [
        [a * c * c + b * s * s, (a - b) * c * s],
        [(a - b) * c * s, a * s * s + b * c * c],
    ];
    let t = |i: usize, j: usize, k: usize| third[i + j + k];
    let mut out = [[[0.0f64; 2]; 2]; 2];
    for (p, plane) in out.iter_mut().enumerate() {
        for (q, row) in plane.iter_mut().enumerate() {
            for (r, cell) in row.iter_mut().enumerate() {
                let mut sum = 0.0;
                for i in 0..2 {
                    for j in 0..2 {
                        for k in 0..2 {
                            sum += w[p][i] * w[q][j] * w[r][k] * t(i, j, k);
                        }
                    }
                }
                *cell = sum;
            }
        }
    }
    let (xxx, xxy, xyy, yyy) = (out[0][0][0], out[0][0][1], out[0][1][1], out[1][1][1]);
    // the first and the third circular harmonics: E[z·|z|²] and E[z³] (z as a complex number)
    let first = (xxx + xyy).hypot(xxy + yyy);
    let third = (xxx - 3.0 * xyy).hypot(3.0 * xxy - yyy);
    first.hypot(third)
}

impl Tracker {
    /// A tracker with `table`.
    pub fn new(table: ColorTable, cfg: TrackerConfig) -> Self {
        Self {
            prefilter: Prefilter::usable(&table),
            table,
            cfg,
            runs: Vec::with_capacity(16_384),
            parent: Vec::with_capacity(16_384),
            acc: Vec::new(),
            regions: Vec::with_capacity(64),
            stats: FrameStats::default(),
        }
    }

    /// Turns the chroma prefilter off (or back on, where the CPU runs it): the output is the
    /// same either way; benchmarks and tests compare the two.
    pub fn set_prefilter(&mut self, on: bool) {
        self.prefilter = if on {
            Prefilter::usable(&self.table)
        } else {
            None
        };
    }

    /// Whether the chroma prefilter is in use.
    pub fn prefilter_active(&self) -> bool {
        self.prefilter.is_some()
    }

    /// The table.
    pub fn table(&self) -> &ColorTable {
        &self.table
    }

    /// Checks a frame's description against its bytes.
    pub fn check_frame(
        pixel_format: u32,
        width: u32,
        height: u32,
        stride: u32,
        len: usize,
    ) -> Result<(), FrameError> {
        if pixel_format != PIXEL_FORMAT_YUYV {
            return Err(FrameError::Format(pixel_format));
        }
        if !width.is_multiple_of(2) || !(2..=4096).contains(&width) || !(2..=4096).contains(&height)
        {
            return Err(FrameError::Size { width, height });
        }
        if stride < width * 2 {
            return Err(FrameError::Stride { stride, width });
        }
        let need = stride as usize * height as usize;
        if len < need {
            return Err(FrameError::Length { len, need });
        }
        Ok(())
    }

    /// Tracks one YUYV frame; returns the blobs kept, in class order.
    pub fn track(
        &mut self,
        data: &[u8],
        width: u32,
        height: u32,
        stride: u32,
    ) -> Result<&[Region], FrameError> {
        Self::check_frame(PIXEL_FORMAT_YUYV, width, height, stride, data.len())?;
        self.runs.clear();
        self.regions.clear();
        self.stats = FrameStats::default();
        let (w, h, stride) = (width as usize, height as usize, stride as usize);
        let (ty, tu, tv) = (&self.table.y, &self.table.u, &self.table.v);
        // 1–2: classify and run-length encode; outside a run, chunks the chroma prefilter
        // clears are skipped whole (they hold no class pixel)
        let pre = self.prefilter.as_ref();
        let pairs = w / 2;
        const AHEAD: usize = 2;
        for row in 0..h {
            let line = &data[row * stride..row * stride + w * 2];
            if pre.is_some() && row + AHEAD < h {
                let r = row + AHEAD;
                // a frame arrives cold (another process wrote it, or a DMA), and the
                // hardware prefetcher does not cross 4 KiB pages
                dualcam_runtime::huge::prefetch(&data[r * stride..r * stride + w * 2]);
            }
            let mut current = 0u8;
            let mut start = 0usize;
            let mut pair = 0usize;
            while pair < pairs {
                if let (0, Some(p)) = (current, pre) {
                    pair = p.skip(line, pair, pairs);
                    if pair >= pairs {
                        break;
                    }
                }
                let end = (pair + 8).min(pairs);
                for (k, px) in line[pair * 4..end * 4].chunks_exact(4).enumerate() {
                    let uv = tu[px[1] as usize] & tv[px[3] as usize];
                    let (c0, c1) = if uv == 0 {
                        (0u8, 0u8)
                    } else {
                        let m0 = ty[px[0] as usize] & uv;
                        let m1 = ty[px[2] as usize] & uv;
                        let c = |m: u32| {
                            if m == 0 {
                                0
                            } else {
                                m.trailing_zeros() as u8 + 1
                            }
                        };
                        (c(m0), c(m1))
                    };
                    for (j, c) in [c0, c1].into_iter().enumerate() {
                        let x = (pair + k) * 2 + j;
                        if c != current {
                            if current != 0 {
                                self.runs.push(Run {
                                    x0: start as u16,
                                    x1: (x - 1) as u16,
                                    y: row as u16,
                                    class: current - 1,
                                });
                            }
                            current = c;
                            start = x;
                        }
                    }
                }
                pair = end;
            }
            if current != 0 {
                self.runs.push(Run {
                    x0: start as u16,
                    x1: (w - 1) as u16,
                    y: row as u16,
                    class: current - 1,
                });
            }
        }
        self.stats.runs = self.runs.len();
        // 3: union-find over overlapping runs of consecutive rows
        let n = self.runs.len();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        let mut prev_start = 0;
        let mut i = 0;
        while i < n {
            let y = self.runs[i].y;
            let mut end = i;
            while end < n && self.runs[end].y == y {
                end += 1;
            }
            // runs of the row above are [prev_start, i) when they are on row y − 1
            if i > 0 && self.runs[i - 1].y + 1 == y {
                let (mut a, mut b) = (prev_start, i);
                while a < i && b < end {
                    let (ra, rb) = (self.runs[a], self.runs[b]);
                    if ra.x1 >= rb.x0 && rb.x1 >= ra.x0 && ra.class == rb.class {
                        let (pa, pb) = (
                            find(&mut self.parent, a as u32),
                            find(&mut self.parent, b as u32),
                        );
                        if pa != pb {
                            let (lo, hi) = (pa.min(pb), pa.max(pb));
                            self.parent[hi as usize] = lo;
                        }
                    }
                    if ra.x1 < rb.x1 {
                        a += 1;
                    } else {
                        b += 1;
                    }
                }
            }
            prev_start = i;
            i = end;
        }
        // 4: moments per root
        self.acc.clear();
        self.acc.resize(n, Acc::default());
        for k in 0..n {
            let root = find(&mut self.parent, k as u32) as usize;
            let r = self.runs[k];
            let len = u64::from(r.x1 - r.x0) + 1;
            let (x0, x1, y) = (u64::from(r.x0), u64::from(r.x1), u64::from(r.y));
            let sx = (x0 + x1) * len / 2;
            let sq = sq_sum(x1) - if x0 > 0 { sq_sum(x0 - 1) } else { 0 };
            let cube = cube_sum(x1) - if x0 > 0 { cube_sum(x0 - 1) } else { 0 };
            let a = &mut self.acc[root];
            if a.area == 0 {
                a.x0 = r.x0;
                a.x1 = r.x1;
                a.y0 = r.y;
                a.y1 = r.y;
            }
            a.area += len;
            a.sx += sx;
            a.sy += y * len;
            a.sxx += sq;
            a.syy += y * y * len;
            a.sxy += y * sx;
            a.sxxx += cube;
            a.sxxy += y * sq;
            a.sxyy += y * y * sx;
            a.syyy += y * y * y * len;
            a.x0 = a.x0.min(r.x0);
            a.x1 = a.x1.max(r.x1);
            a.y0 = a.y0.min(r.y);
            a.y1 = a.y1.max(r.y);
        }
        // 5: filter
        for k in 0..n {
            if self.parent[k] as usize != k {
                continue;
            }
            let a = self.acc[k];
            let class = self.runs[k].class;
            self.stats.regions += 1;
            let min_area = self
                .table
                .classes
                .get(class as usize)
                .map_or(1, |c| c.min_area.max(1));
            if a.area < u64::from(min_area) {
                self.stats.rejected_small += 1;
                continue;
            }
            if self.cfg.reject_border
                && (a.x0 == 0
                    || a.y0 == 0
                    || usize::from(a.x1) == w - 1
                    || usize::from(a.y1) == h - 1)
            {
                self.stats.rejected_border += 1;
                continue;
            }
            let area = a.area as f64;
            let (mu, mv) = (a.sx as f64 / area, a.sy as f64 / area);
            // pixel-extent correction: a pixel is a unit square, not a point
            let cxx = a.sxx as f64 / area - mu * mu + 1.0 / 12.0;
            let cyy = a.syy as f64 / area - mv * mv + 1.0 / 12.0;
            let cxy = a.sxy as f64 / area - mu * mv;
            let det = (cxx * cyy - cxy * cxy).max(0.0);
            let fill = area / (4.0 * std::f64::consts::PI * det.sqrt()).max(1e-9);
            let (ex2, ey2, exy) = (
                a.sxx as f64 / area,
                a.syy as f64 / area,
                a.sxy as f64 / area,
            );
            let third = [
                a.sxxx as f64 / area - 3.0 * mu * ex2 + 2.0 * mu.powi(3),
                a.sxxy as f64 / area - 2.0 * mu * exy - mv * ex2 + 2.0 * mu * mu * mv,
                a.sxyy as f64 / area - 2.0 * mv * exy - mu * ey2 + 2.0 * mu * mv * mv,
                a.syyy as f64 / area - 3.0 * mv * ey2 + 2.0 * mv.powi(3),
            ];
            let asymmetry = asymmetry([cxx, cyy, cxy], third);
            if self.cfg.shape_tolerance > 0.0 {
                // an ellipse: its area is that of the ellipse of its moments, its long axis
                // at most max_aspect times the short one, and it fills its bounding box less
                // than a rectangle does (π/4 when aligned with the axes)
                let half = (cxx + cyy) / 2.0;
                let spread = (((cxx - cyy) / 2.0).powi(2) + cxy * cxy).sqrt();
                let aspect = ((half + spread) / (half - spread).max(1e-9)).sqrt();
                let (bw, bh) = (f64::from(a.x1 - a.x0) + 1.0, f64::from(a.y1 - a.y0) + 1.0);
                let box_fill = area / (bw * bh);
                if (fill - 1.0).abs() > self.cfg.shape_tolerance
                    || aspect > self.cfg.max_aspect
                    || box_fill > 0.9
                    || bw.min(bh) < 3.0
                {
                    self.stats.rejected_shape += 1;
                    continue;
                }
            }
            self.regions.push(Region {
                class,
                area: a.area as u32,
                u: mu,
                v: mv,
                bbox: [a.x0, a.y0, a.x1, a.y1],
                fill,
                asymmetry,
                occluded: self.cfg.max_asymmetry > 0.0
                    && asymmetry > self.cfg.max_asymmetry + PIXEL_ASYMMETRY / area.sqrt(),
            });
            self.stats.flagged_occluded +=
                usize::from(self.regions.last().is_some_and(|r| r.occluded));
        }
        self.regions
            .sort_by(|a, b| a.class.cmp(&b.class).then(b.area.cmp(&a.area)));
        let mut kept = 0usize;
        let mut last_class = u8::MAX;
        let mut in_class = 0usize;
        let cap = self.cfg.max_per_class.max(1);
        self.regions.retain(|r| {
            if r.class != last_class {
                last_class = r.class;
                in_class = 0;
            }
            in_class += 1;
            let keep = in_class <= cap && kept < MAX_BLOBS;
            kept += usize::from(keep);
            keep
        });
        Ok(&self.regions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> ColorTable {
        ColorTable::parse(
            "dualcam-colortable 1\nmin-area 4\nclass red y=0-255 u=80-100 v=200-255\nclass blue y=0-255 u=200-255 v=100-120\n",
            "t",
        )
        .unwrap()
    }

    /// A 64×48 grey frame with filled squares painted in.
    fn frame(squares: &[(usize, usize, usize, (u8, u8))]) -> Vec<u8> {
        let (w, h) = (64, 48);
        let mut f = vec![128u8; w * h * 2];
        for &(x0, y0, size, (u, v)) in squares {
            for y in y0..y0 + size {
                for x in (x0..x0 + size).step_by(2) {
                    let at = (y * w + x) * 2;
                    f[at + 1] = u;
                    f[at + 3] = v;
                }
            }
        }
        f
    }

    #[test]
    fn regions_have_their_area_centroid_and_box_in_class_order() {
        let mut t = Tracker::new(
            table(),
            TrackerConfig {
                shape_tolerance: 0.0,
                ..TrackerConfig::default()
            },
        );
        let f = frame(&[(30, 10, 8, (220, 110)), (4, 20, 6, (90, 220))]);
        let r = t.track(&f, 64, 48, 128).unwrap().to_vec();
        assert_eq!(r.len(), 2);
        assert_eq!((r[0].class, r[0].area), (0, 36));
        assert_eq!((r[0].u, r[0].v), (6.5, 22.5));
        assert_eq!(r[0].bbox, [4, 20, 9, 25]);
        assert_eq!((r[1].class, r[1].area), (1, 64));
        assert_eq!((r[1].u, r[1].v), (33.5, 13.5));
    }

    #[test]
    fn a_u_shape_is_one_region_and_border_blobs_are_dropped() {
        let mut t = Tracker::new(
            table(),
            TrackerConfig {
                shape_tolerance: 0.0,
                max_per_class: 4,
                ..TrackerConfig::default()
            },
        );
        // two columns joined at the bottom: they meet only in the last row
        let red = (90, 220);
        let f = frame(&[
            (10, 10, 2, red),
            (10, 12, 2, red),
            (10, 14, 2, red),
            (18, 10, 2, red),
            (18, 12, 2, red),
            (18, 14, 2, red),
            (10, 16, 10, red),
            (0, 0, 4, red),
        ]);
        let r = t.track(&f, 64, 48, 128).unwrap().to_vec();
        assert_eq!(r.len(), 1, "{r:?}");
        assert_eq!(r[0].bbox, [10, 10, 19, 25]);
        assert_eq!(t.stats.rejected_border, 1);
    }

    #[test]
    fn bad_frames_are_refused() {
        let mut t = Tracker::new(table(), TrackerConfig::default());
        assert!(matches!(
            t.track(&[0; 10], 64, 48, 128),
            Err(FrameError::Length { .. })
        ));
        assert!(matches!(
            t.track(&[0; 6144], 63, 48, 128),
            Err(FrameError::Size { .. })
        ));
        assert!(matches!(
            t.track(&[0; 6144], 64, 48, 100),
            Err(FrameError::Stride { .. })
        ));
        assert!(matches!(
            t.track(&[], 0, 0, 0),
            Err(FrameError::Size { .. })
        ));
        assert!(matches!(
            Tracker::check_frame(7, 64, 48, 128, 6144),
            Err(FrameError::Format(7))
        ));
    }

    /// A 160×120 grey frame with a red disc (pixel centres within `r` of the centre), less
    /// the part beyond a chord at `cut`·r from the centre, across the direction `angle`.
    fn disc_frame(cx: f64, cy: f64, r: f64, cut: Option<(f64, f64)>) -> Vec<u8> {
        let (w, h) = (160usize, 120usize);
        let mut f = vec![128u8; w * h * 2];
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                let inside = dx.hypot(dy) <= r
                    && cut.is_none_or(|(d, a)| dx * a.cos() + dy * a.sin() <= d * r);
                if inside {
                    let at = (y * w + x) * 2;
                    f[at] = 100;
                    // chroma is shared by a pair: paint the pair's chroma when either is in
                    let pair = (y * w + (x & !1)) * 2;
                    f[pair + 1] = 90;
                    f[pair + 3] = 220;
                }
            }
        }
        // keep only the pixels themselves in the class: Y outside the table elsewhere
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                let inside = dx.hypot(dy) <= r
                    && cut.is_none_or(|(d, a)| dx * a.cos() + dy * a.sin() <= d * r);
                if !inside {
                    f[(y * w + x) * 2] = 250;
                }
            }
        }
        f
    }

    fn red_only() -> Tracker {
        let t = ColorTable::parse(
            "dualcam-colortable 1\nmin-area 4\nclass red y=0-200 u=80-100 v=200-255\n",
            "t",
        )
        .unwrap();
        Tracker::new(t, TrackerConfig::default())
    }

    #[test]
    fn whole_discs_are_symmetric_and_cut_discs_are_flagged_as_occluded() {
        let mut t = red_only();
        let track = |t: &mut Tracker, r: f64, k: usize, cut: Option<(f64, f64)>| {
            let (cx, cy) = (
                80.0 + (0.37 * k as f64) % 1.0,
                60.0 + (0.61 * k as f64) % 1.0,
            );
            let regions = t.track(&disc_frame(cx, cy, r, cut), 160, 120, 320).unwrap();
            assert_eq!(regions.len(), 1, "r {r}, centre ({cx}, {cy}), cut {cut:?}");
            regions[0]
        };
        for &r in &[
            2.5, 3.0, 3.5, 4.2, 5.0, 6.0, 8.0, 9.5, 12.0, 15.0, 25.0, 40.0,
        ] {
            for k in 0..40 {
                let whole = track(&mut t, r, k, None);
                assert!(!whole.occluded, "r {r}, {k}: {whole:?}");
                assert_eq!(whole.to_blob().flags, 0);
            }
            for k in 0..8 {
                let angle = k as f64 * 0.7;
                if r >= 8.0 {
                    let cut = track(&mut t, r, k, Some((0.6, angle)));
                    assert!(cut.occluded, "r {r}, cut at 0.6 r, {angle} rad: {cut:?}");
                    assert_eq!(cut.to_blob().flags, BLOB_OCCLUDED);
                }
                if r >= 40.0 {
                    let cut = track(&mut t, r, k, Some((0.8, angle)));
                    assert!(cut.occluded, "r {r}, cut at 0.8 r, {angle} rad: {cut:?}");
                }
            }
        }
        assert!(t.stats.flagged_occluded == 1);
    }

    #[test]
    fn asymmetry_is_zero_for_symmetric_moments_and_unchanged_by_scale() {
        assert_eq!(asymmetry([4.0, 1.0, 0.5], [0.0; 4]), 0.0);
        let a = asymmetry([4.0, 1.0, 0.5], [1.0, -0.3, 0.2, 0.4]);
        // scaling every coordinate by 3 scales the second moments by 9 and the third by 27
        let b = asymmetry([36.0, 9.0, 4.5], [27.0, -8.1, 5.4, 10.8]);
        assert!((a - b).abs() < 1e-12 && a > 0.0, "{a} {b}");
        assert!(asymmetry([1.0, 0.0, 0.0], [0.0; 4]).is_infinite());
    }
}
