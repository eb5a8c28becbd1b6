//! The simulated camera: renders what a camera of the [`Rig`] sees as a 640×480 YUYV frame.
//!
//! - Each blob is a 3-D disc; its image is found per pixel by casting the pixel's ray (the
//!   lens distortion removed through a per-pixel map built once) onto the disc's plane, with
//!   `supersample`² rays per pixel, so the blob's outline is the exact perspective ellipse
//!   (bent by the lens) and its area follows the distance. Discs are drawn far to near, so a
//!   nearer one occludes a farther one.
//! - The background is a fixed texture per camera (a tiled ceiling for the ground camera
//!   looking up, a mottled floor for the on-board camera looking down), low in saturation.
//! - Blur widens each disc's edge into a linear ramp `blur_px` wide (defocus); the lighting
//!   gain scales luma and chroma about their neutral points (light on a coloured surface);
//!   sensor noise is Gaussian, per byte, drawn from a precomputed table.
//! - Speed: a pixel is supersampled only near a disc's outline (its centre ray decides the
//!   pixels that lie wholly inside or outside, with a margin of two pixel footprints), and
//!   the lit, noisy background is precomputed as a few independent frames
//!   ([`BACKGROUND_VARIANTS`]), one chosen per frame (never the previous one), so a frame
//!   costs one copy of the background plus the discs. Noise is added to the disc pixels as
//!   they are drawn. A lighting gain set after the variants were made (a lighting wave)
//!   takes the exact path instead: the raw background, then gain and noise over the frame.
//!
//! [`Renderer::render`] also returns the truth: every blob's projected centre, rendered area
//! and coverage-weighted centroid, and whether it is visible, clipped by the border,
//! occluded, or not in view at all.

use dualcam_runtime::huge::HugeBuf;
use std::sync::Arc;

use nalgebra::{Matrix2, Vector2, Vector3};
use serde::Serialize;

use crate::model::{CameraId, Intrinsics, Rig, Rigid};
use crate::yuv::rgb_to_yuv;

/// Spacing of the instants a moving frame's discs are computed at (linear between), s.
const GRID_S: f64 = 0.0005;

/// The vehicle's motion over one frame: constant velocity and body rates.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// Velocity of the centre of gravity, m/s in W.
    pub velocity: Vector3<f64>,
    /// Body rates ω^b, rad/s (in B).
    pub body_rates: Vector3<f64>,
}

impl Motion {
    /// The body pose `tau` s after `body` (B into W).
    pub fn pose_at(&self, body: &Rigid, tau: f64) -> Rigid {
        let turn = nalgebra::Rotation3::new(self.body_rates * tau).into_inner();
        Rigid {
            rotation: body.rotation * turn,
            translation: body.translation + self.velocity * tau,
        }
    }
}

/// How a frame's rows are exposed, from the instant of the pose it is rendered from.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Exposure {
    /// Row 0's exposure starts this long after the pose's instant, s (jitter: ±).
    pub start_s: f64,
    /// Each row integrates this long, s.
    pub exposure_s: f64,
    /// Row 0's start to the last row's, s (0: a global shutter).
    pub readout_s: f64,
}

/// A disc as the rays of its pixels see it (a moving disc: at one instant of a row's
/// exposure).
#[derive(Clone, Copy)]
struct Instant {
    /// Centre, camera frame.
    c: Vector3<f64>,
    /// Unit normal.
    nrm: Vector3<f64>,
    /// n·c (NaN: facing away at this instant).
    nc: f64,
    radius: f64,
    px_per_m: f64,
}

impl Instant {
    /// The disc `d` with unit normal `nrm`, or `None` when it faces away from the camera or
    /// lies behind it.
    fn of(d: &Disc, nrm: Vector3<f64>, fx: f64) -> Option<Self> {
        (nrm.dot(&(-d.centre)) > 0.0 && d.centre.z > 0.0).then(|| Self {
            c: d.centre,
            nrm,
            nc: nrm.dot(&d.centre),
            radius: d.radius,
            px_per_m: fx / d.centre.z,
        })
    }

    /// The coverage summed over the sub-pixel rays `offsets` of the pixel whose centre ray
    /// is (nx, ny, 1): each ray in (1) or out (0), or on a `blur` px wide ramp.
    fn cover(&self, nx: f32, ny: f32, offsets: &[Vector2<f64>], blur: f64) -> f64 {
        let r2 = self.radius * self.radius;
        let mut sum = 0.0;
        for o in offsets {
            let ray = Vector3::new(f64::from(nx) + o.x, f64::from(ny) + o.y, 1.0);
            let den = self.nrm.dot(&ray);
            if den >= 0.0 {
                continue;
            }
            let q = ray * (self.nc / den);
            let d2 = (q - self.c).norm_squared();
            if blur > 0.0 {
                let sd = (self.radius - d2.sqrt()) * self.px_per_m;
                sum += (0.5 + sd / blur).clamp(0.0, 1.0);
            } else if d2 <= r2 {
                sum += 1.0;
            }
        }
        sum
    }
}

/// Settings of the simulated sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderConfig {
    /// Standard deviation of the sensor noise, in 8-bit code values (0: none).
    pub noise_std: f64,
    /// Width of the blurred edge, px (0: a sharp edge).
    pub blur_px: f64,
    /// Lighting gain on luma and chroma (1: nominal).
    pub lighting: f64,
    /// Rays per pixel along each axis.
    pub supersample: u32,
    /// Seed of the background texture and the noise.
    pub seed: u64,
    /// Supersample only the pixels near an outline (false: every pixel of a disc's box;
    /// the image is the same, this is the check of it).
    pub fast_edges: bool,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            noise_std: 2.0,
            blur_px: 0.0,
            lighting: 1.0,
            supersample: 4,
            seed: 1,
            fast_edges: true,
        }
    }
}

/// A disc to draw, in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    /// Paper number of the blob (or any tag).
    pub number: u8,
    /// Colour class.
    pub class: u8,
    /// Colour.
    pub yuv: (u8, u8, u8),
    /// Centre, m, camera frame.
    pub centre: Vector3<f64>,
    /// Normal of the coloured side, camera frame.
    pub normal: Vector3<f64>,
    /// Radius, m.
    pub radius: f64,
}

/// What became of a blob in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum BlobState {
    /// Entirely in the image and not occluded.
    Visible,
    /// Cut by the image border (its outline leaves the image by more than a pixel).
    Clipped,
    /// Whole, or cut by less than a pixel, but within two pixels of the border: a tracker
    /// that drops blobs touching the border may drop it (YUYV pairs share chroma, so an
    /// edge pixel's class depends on its neighbour).
    NearBorder,
    /// Partly or wholly behind a nearer disc.
    Occluded,
    /// Behind the camera, facing away, or outside the image.
    Hidden,
}

/// The truth about one blob in a rendered frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TruthBlob {
    pub number: u8,
    pub class: u8,
    pub state: BlobState,
    /// Projection of the disc's centre, px (NaN when hidden).
    pub u: f64,
    pub v: f64,
    /// Rendered area before occlusion, px² (the sum of the coverage).
    pub area: f64,
    /// Coverage-weighted centroid, px (NaN when hidden).
    pub cu: f64,
    pub cv: f64,
}

struct Footprint {
    disc: Disc,
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
    coverage: Vec<f32>,
    clipped: Option<BlobState>,
}

/// Entries of the Gaussian noise table, as bits: 4096 one-byte samples stay in the L1 cache
/// between frames (65536 did not, and the disc pixels' lookups missed).
const NOISE_BITS: u32 = 12;
const NOISE_MASK: u64 = (1 << NOISE_BITS) - 1;

/// Lit, noisy backgrounds precomputed per renderer (one is picked per frame).
pub const BACKGROUND_VARIANTS: usize = 6;

/// What a reused output buffer holds (see [`Renderer::render_reusing`]): the background
/// variant it was filled from and the boxes (x0, y0, x1, y1, pixels, end exclusive) drawn
/// over it since.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Canvas {
    pub variant: usize,
    pub boxes: Vec<[usize; 4]>,
}

/// A simulated camera.
pub struct Renderer {
    camera: CameraId,
    rig: Rig,
    k: Intrinsics,
    cfg: RenderConfig,
    /// The raw background texture (the exact path starts from it, the variants are made
    /// from it).
    raw: Arc<HugeBuf<u8>>,
    /// Lit, noisy backgrounds, at gain `variants_gain`.
    variants: Vec<Arc<HugeBuf<u8>>>,
    variants_gain: f64,
    /// The variant of the frame being drawn; `None` on the exact path.
    current: Option<usize>,
    /// The boxes drawn by the last frame.
    drawn: Vec<[usize; 4]>,
    /// Undistorted normalised coordinates of each pixel centre (on huge pages: a disc's box
    /// reads a few of its rows, each on another page, from cold caches every frame).
    norm: HugeBuf<[f32; 2]>,
    noise: Vec<i8>,
    rng: u64,
}

fn xorshift(s: &mut u64) -> u64 {
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    *s
}

/// Value noise: a random lattice of `cell` px, bilinearly interpolated, in [0, 1).
fn value_noise(seed: u64, cell: f64, x: f64, y: f64) -> f64 {
    let lattice = |i: i64, j: i64| {
        let mut h = seed
            ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        xorshift(&mut h);
        xorshift(&mut h);
        (h >> 11) as f64 / (1u64 << 53) as f64
    };
    let (fx, fy) = (x / cell, y / cell);
    let (i, j) = (fx.floor() as i64, fy.floor() as i64);
    let (tx, ty) = (fx - fx.floor(), fy - fy.floor());
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(tx), s(ty));
    let a = lattice(i, j) + (lattice(i + 1, j) - lattice(i, j)) * sx;
    let b = lattice(i, j + 1) + (lattice(i + 1, j + 1) - lattice(i, j + 1)) * sx;
    a + (b - a) * sy
}

impl Renderer {
    /// A renderer for `camera` of `rig`.
    pub fn new(camera: CameraId, rig: Rig, cfg: RenderConfig) -> Self {
        let k = *rig.intrinsics(camera);
        let (w, h) = (k.width as usize, k.height as usize);
        let mut norm = HugeBuf::filled(w * h, [0f32; 2]);
        for y in 0..h {
            for x in 0..w {
                let n = k.normalised(x as f64, y as f64).unwrap_or(Vector3::new(
                    f64::NAN,
                    f64::NAN,
                    1.0,
                ));
                norm[y * w + x] = [n.x as f32, n.y as f32];
            }
        }
        let mut r = Self {
            camera,
            rig,
            k,
            cfg,
            raw: Arc::new(HugeBuf::filled(0, 0)),
            variants: Vec::new(),
            variants_gain: f64::NAN,
            current: None,
            drawn: Vec::new(),
            norm,
            noise: Vec::new(),
            rng: cfg.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1,
        };
        r.raw = Arc::new(HugeBuf::from_slice(&r.paint_background()));
        r.set_noise(cfg.noise_std);
        r
    }

    /// Makes the lit, noisy backgrounds for the current gain and noise.
    fn build_variants(&mut self) {
        let count = if self.cfg.noise_std > 0.0 {
            BACKGROUND_VARIANTS
        } else {
            1
        };
        self.variants = (0..count)
            .map(|_| {
                let mut v = (*self.raw).clone();
                self.finish(&mut v);
                Arc::new(v)
            })
            .collect();
        self.variants_gain = self.cfg.lighting;
    }

    /// Starts a frame: the bytes the frame starts from (copy them into the output, then
    /// draw with [`Self::render_over`]).
    pub fn begin_frame(&mut self) -> Arc<HugeBuf<u8>> {
        if self.cfg.lighting == self.variants_gain && !self.variants.is_empty() {
            let n = self.variants.len();
            let next = match self.current {
                // any variant but the previous one: consecutive frames never share noise
                Some(prev) if n > 1 => {
                    (prev + 1 + (xorshift(&mut self.rng) as usize % (n - 1))) % n
                }
                _ => (xorshift(&mut self.rng) as usize) % n,
            };
            self.current = Some(next);
            self.variants[next].clone()
        } else {
            self.current = None;
            self.raw.clone()
        }
    }

    /// Draws a body pose's discs over `out`, which holds the bytes of [`Self::begin_frame`].
    pub fn render_over(&mut self, body: &Rigid, out: &mut [u8]) -> Vec<TruthBlob> {
        let discs = self.discs(body);
        self.compose(&discs, out, None)
    }

    /// Renders a body pose into a buffer that is reused frame after frame (a publisher's
    /// sample pool): `canvas` says what the buffer holds from this renderer's last frame in
    /// it (`None`: unknown). A known buffer only has the boxes drawn last time restored from
    /// its background before the discs are drawn; an unknown one gets the whole background.
    /// The same image as [`Self::render`] on the same background; a buffer keeps its
    /// background (and its noise) while it is reused, and frames come from different
    /// buffers of the pool. Returns the truth and what the buffer now holds (`None` on the
    /// exact lighting path, which repaints every byte).
    pub fn render_reusing(
        &mut self,
        body: &Rigid,
        out: &mut [u8],
        canvas: Option<&Canvas>,
    ) -> (Vec<TruthBlob>, Option<Canvas>) {
        let fast = self.cfg.lighting == self.variants_gain && !self.variants.is_empty();
        let width = self.k.width as usize;
        match canvas {
            Some(c) if fast && c.variant < self.variants.len() => {
                let bg = self.variants[c.variant].clone();
                for &[x0, y0, x1, y1] in &c.boxes {
                    for y in y0..y1 {
                        let (a, b) = ((y * width + x0) * 2, (y * width + x1) * 2);
                        out[a..b].copy_from_slice(&bg[a..b]);
                    }
                }
                self.current = Some(c.variant);
            }
            _ => {
                let start = self.begin_frame();
                out[..start.len()].copy_from_slice(&start);
            }
        }
        let discs = self.discs(body);
        let truth = self.compose(&discs, out, None);
        let canvas = self.current.map(|variant| Canvas {
            variant,
            boxes: self.drawn.clone(),
        });
        (truth, canvas)
    }

    /// The camera.
    pub fn camera(&self) -> CameraId {
        self.camera
    }

    /// The intrinsics.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.k
    }

    /// Bytes of a frame.
    pub fn frame_len(&self) -> usize {
        self.raw.len()
    }

    /// Points the ground camera (its frame into W) from the next frame: a camera on a
    /// pan/tilt head turns.
    pub fn set_ground_in_world(&mut self, g: Rigid) {
        self.rig.ground_in_world = g;
    }

    /// Changes the lighting gain (from the next frame).
    pub fn set_lighting(&mut self, gain: f64) {
        self.cfg.lighting = gain.clamp(0.05, 4.0);
    }

    /// Changes the sensor noise (from the next frame; the backgrounds are made again).
    pub fn set_noise(&mut self, std: f64) {
        self.cfg.noise_std = std.max(0.0);
        let mut s = self.cfg.seed ^ 0xD1B5_4A32_D192_ED03 | 1;
        self.noise = (0..1 << NOISE_BITS)
            .map(|_| {
                // Box–Muller from two uniforms
                let u1 = ((xorshift(&mut s) >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
                let u2 = (xorshift(&mut s) >> 11) as f64 / (1u64 << 53) as f64;
                let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                (z * self.cfg.noise_std).round().clamp(-127.0, 127.0) as i8
            })
            .collect();
        if !self.raw.is_empty() {
            self.build_variants();
        }
    }

    fn paint_background(&self) -> Vec<u8> {
        let (w, h) = (self.k.width as usize, self.k.height as usize);
        let mut background = vec![0u8; w * h * 2];
        let seed = self.cfg.seed ^ ((self.camera as u64 + 1) * 0x51_7CC1_B727_220A);
        for y in 0..h {
            for x in (0..w).step_by(2) {
                let mut px = [0u8; 4];
                for (i, xx) in [x, x + 1].into_iter().enumerate() {
                    let (fx, fy) = (xx as f64, y as f64);
                    let n = 0.6 * value_noise(seed, 48.0, fx, fy)
                        + 0.3 * value_noise(seed ^ 1, 12.0, fx, fy)
                        + 0.1 * value_noise(seed ^ 2, 3.0, fx, fy);
                    let luma = match self.camera {
                        // ceiling tiles: bright, with darker seams every 80 px
                        CameraId::Ground => {
                            let seam = (xx % 80 < 3) || (y % 80 < 3);
                            170.0 + 30.0 * n - if seam { 50.0 } else { 0.0 }
                        }
                        // a mottled floor
                        CameraId::Onboard => 70.0 + 80.0 * n,
                    };
                    px[i * 2] = luma.round().clamp(16.0, 235.0) as u8;
                }
                let c = value_noise(seed ^ 3, 64.0, x as f64, y as f64);
                px[1] = (124.0 + 8.0 * c).round() as u8;
                px[3] = (130.0 - 6.0 * c).round() as u8;
                let at = (y * w + x) * 2;
                background[at..at + 4].copy_from_slice(&px);
            }
        }
        background
    }

    /// The discs this camera can see for a body pose (`body` maps B into W), in its frame.
    pub fn discs(&self, body: &Rigid) -> Vec<Disc> {
        let cam = self.rig.camera_in_world(self.camera, body).inverse();
        self.rig
            .world_blobs(self.camera, body)
            .into_iter()
            .map(|(b, c, n)| Disc {
                number: b.number,
                class: b.class,
                yuv: rgb_to_yuv(b.rgb),
                centre: cam.apply(&c),
                normal: cam.apply_dir(&n),
                radius: self.rig.layout.radius,
            })
            .collect()
    }

    /// Renders the scene for a body pose into `out` (at least [`Self::frame_len`] bytes).
    pub fn render(&mut self, body: &Rigid, out: &mut [u8]) -> Vec<TruthBlob> {
        let discs = self.discs(body);
        self.render_discs(&discs, out)
    }

    /// Renders arbitrary discs (camera frame) over the background into `out`.
    pub fn render_discs(&mut self, discs: &[Disc], out: &mut [u8]) -> Vec<TruthBlob> {
        self.render_labelled(discs, out, None)
    }

    /// [`Self::render_discs`], also writing per pixel `class + 1` of the disc that wholly
    /// covers it (0 for background and mixed edge pixels) into `labels`, one byte per pixel:
    /// the ground truth colour tables are built from.
    pub fn render_labelled(
        &mut self,
        discs: &[Disc],
        out: &mut [u8],
        labels: Option<&mut [u8]>,
    ) -> Vec<TruthBlob> {
        let start = self.begin_frame();
        out[..start.len()].copy_from_slice(&start);
        self.compose(discs, out, labels)
    }

    /// Draws `discs` over `out` (holding the bytes of [`Self::begin_frame`]).
    fn compose(
        &mut self,
        discs: &[Disc],
        out: &mut [u8],
        mut labels: Option<&mut [u8]>,
    ) -> Vec<TruthBlob> {
        if let Some(l) = labels.as_deref_mut() {
            l.fill(0);
        }
        let fps: Vec<Option<Footprint>> = discs.iter().map(|d| self.footprint(d)).collect();
        self.compose_prints(discs, fps, out, labels)
    }

    /// Draws the footprints `fps` of `discs` (one each, `None` for a disc that shows no
    /// pixel) far to near over `out`; returns the truth.
    fn compose_prints(
        &mut self,
        discs: &[Disc],
        mut fps: Vec<Option<Footprint>>,
        out: &mut [u8],
        mut labels: Option<&mut [u8]>,
    ) -> Vec<TruthBlob> {
        self.drawn.clear();
        let mut order: Vec<usize> = (0..discs.len()).collect();
        order.sort_by(|&a, &b| discs[b].centre.norm().total_cmp(&discs[a].centre.norm()));
        let mut truth: Vec<TruthBlob> = discs.iter().map(|d| self.hidden(d)).collect();
        let mut prints: Vec<(usize, Footprint)> = Vec::new();
        for &i in &order {
            if let Some(fp) = fps[i].take() {
                self.composite(&fp, out);
                let width = self.k.width as usize;
                self.drawn.push([
                    fp.x0 & !1,
                    fp.y0,
                    ((fp.x0 + fp.w + 1) & !1).min(width),
                    fp.y0 + fp.h,
                ]);
                if let Some(l) = labels.as_deref_mut() {
                    let width = self.k.width as usize;
                    for yy in 0..fp.h {
                        for xx in 0..fp.w {
                            let c = fp.coverage[yy * fp.w + xx];
                            let at = (fp.y0 + yy) * width + fp.x0 + xx;
                            if c >= 0.999 {
                                l[at] = fp.disc.class + 1;
                            } else if c > 0.0 {
                                l[at] = 0;
                            }
                        }
                    }
                }
                let (mut area, mut su, mut sv) = (0.0, 0.0, 0.0);
                for yy in 0..fp.h {
                    for xx in 0..fp.w {
                        let c = f64::from(fp.coverage[yy * fp.w + xx]);
                        area += c;
                        su += c * (fp.x0 + xx) as f64;
                        sv += c * (fp.y0 + yy) as f64;
                    }
                }
                let t = &mut truth[i];
                if area > 0.0 {
                    t.area = area;
                    t.cu = su / area;
                    t.cv = sv / area;
                    t.state = fp.clipped.unwrap_or(BlobState::Visible);
                }
                prints.push((i, fp));
            }
        }
        // occlusion: a drawn disc covered anywhere by a disc drawn after it (nearer)
        for a in 0..prints.len() {
            for b in a + 1..prints.len() {
                if overlap(&prints[a].1, &prints[b].1) {
                    let i = prints[a].0;
                    if matches!(truth[i].state, BlobState::Visible | BlobState::NearBorder) {
                        truth[i].state = BlobState::Occluded;
                    }
                }
            }
        }
        if self.current.is_none() {
            self.finish(out);
        }
        truth
    }

    fn hidden(&self, d: &Disc) -> TruthBlob {
        let uv = self.k.project(&d.centre);
        TruthBlob {
            number: d.number,
            class: d.class,
            state: BlobState::Hidden,
            u: uv.map_or(f64::NAN, |p| p.x),
            v: uv.map_or(f64::NAN, |p| p.y),
            area: 0.0,
            cu: f64::NAN,
            cv: f64::NAN,
        }
    }

    /// The disc's coverage over its bounding box, or `None` when it shows no pixel.
    fn footprint(&self, d: &Disc) -> Option<Footprint> {
        let c = d.centre;
        let nrm = d.normal.try_normalize(1e-12)?;
        // the coloured side must face the camera
        let disc = Instant::of(d, nrm, self.k.fx)?;
        // the rim, projected, bounds the ellipse
        let [umin, vmin, umax, vmax] = self.rim_box(d, &nrm)?;
        let (x0, y0, bw, bh) = self.pixel_box(&[umin, vmin, umax, vmax])?;
        // normalised coordinates vary almost linearly over a blob: d(norm)/d(pixel) at its
        // centre carries the sub-pixel ray offsets
        let uv0 = self.k.project(&c)?;
        let j = self.jacobian(&uv0)?;
        let ss = self.cfg.supersample.max(1) as usize;
        let offsets: Vec<Vector2<f64>> = (0..ss * ss)
            .map(|i| {
                let (a, b) = ((i % ss) as f64, (i / ss) as f64);
                j * Vector2::new((a + 0.5) / ss as f64 - 0.5, (b + 0.5) / ss as f64 - 0.5)
            })
            .collect();
        let nc = nrm.dot(&c);
        let blur = self.cfg.blur_px;
        let mut coverage = vec![0f32; bw * bh];
        let width = self.k.width as usize;
        // how far a pixel reaches on the disc's plane from its centre ray's hit: the corner
        // rays' hits at the disc's centre pixel, doubled for the change over the bounding box
        let hit = |ray: &Vector3<f64>| {
            let den = nrm.dot(ray);
            (den < 0.0).then(|| ray * (nc / den))
        };
        let centre_ray = Vector3::new(c.x / c.z, c.y / c.z, 1.0);
        let reach = hit(&centre_ray).and_then(|q0| {
            let corners = [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)];
            corners.iter().try_fold(0.0f64, |m, (a, b)| {
                let o = j * Vector2::new(*a, *b);
                hit(&(centre_ray + Vector3::new(o.x, o.y, 0.0))).map(|q| m.max((q - q0).norm()))
            })
        });
        let corner_offsets: Vec<Vector3<f64>> =
            [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)]
                .iter()
                .map(|(a, b)| {
                    let o = j * Vector2::new(*a, *b);
                    Vector3::new(o.x, o.y, 0.0)
                })
                .collect();
        let margin = if blur > 0.0 || !self.cfg.fast_edges {
            None
        } else {
            reach.map(|r| 2.0 * r)
        };
        for yy in 0..bh {
            if yy + 2 < bh {
                let at = (y0 + yy + 2) * width + x0;
                dualcam_runtime::huge::prefetch(&self.norm[at..at + bw]);
            }
            for xx in 0..bw {
                let [nx, ny] = self.norm[(y0 + yy) * width + x0 + xx];
                if !nx.is_finite() {
                    continue;
                }
                if let Some(m) = margin {
                    let ray = Vector3::new(f64::from(nx), f64::from(ny), 1.0);
                    if let Some(q) = hit(&ray) {
                        let dist = (q - c).norm();
                        // far from the outline: the centre ray decides
                        if dist + m < d.radius {
                            coverage[yy * bw + xx] = 1.0;
                            continue;
                        }
                        if dist - m > d.radius {
                            continue;
                        }
                        // near it: this pixel's own corners (the samples lie inside them,
                        // and their hits span a convex patch within `reach` of q)
                        let reach = corner_offsets.iter().try_fold(0.0f64, |acc, o| {
                            hit(&(ray + o)).map(|p| acc.max((p - q).norm()))
                        });
                        if let Some(reach) = reach {
                            if dist + reach < d.radius {
                                coverage[yy * bw + xx] = 1.0;
                                continue;
                            }
                            if dist - reach > d.radius {
                                continue;
                            }
                        }
                    }
                }
                let sum = disc.cover(nx, ny, &offsets, blur);
                coverage[yy * bw + xx] = (sum / offsets.len() as f64) as f32;
            }
        }
        if coverage.iter().all(|&v| v == 0.0) {
            return None;
        }
        let clipped = self.border_state(&[umin, vmin, umax, vmax]);
        Some(Footprint {
            disc: *d,
            x0,
            y0,
            w: bw,
            h: bh,
            coverage,
            clipped,
        })
    }

    /// The pixels a rim's box [umin, vmin, umax, vmax] covers, with the edge blur and a margin,
    /// inside the image: (x0, y0, width, height), or `None` when it misses the image.
    fn pixel_box(&self, b: &[f64; 4]) -> Option<(usize, usize, usize, usize)> {
        let [umin, vmin, umax, vmax] = *b;
        let pad = self.cfg.blur_px / 2.0 + 1.5;
        let (w, h) = (f64::from(self.k.width), f64::from(self.k.height));
        let x0 = (umin - pad).floor().max(0.0);
        let y0 = (vmin - pad).floor().max(0.0);
        let x1 = (umax + pad).ceil().min(w - 1.0);
        let y1 = (vmax + pad).ceil().min(h - 1.0);
        if x1 < x0 || y1 < y0 {
            return None;
        }
        let (x0, y0) = (x0 as usize, y0 as usize);
        Some((x0, y0, x1 as usize - x0 + 1, y1 as usize - y0 + 1))
    }

    /// A rim's box against the image's edges (pixel centres run 0..w−1, so the image spans
    /// −0.5..w−0.5): cut by it, near it, or clear (`None`).
    fn border_state(&self, b: &[f64; 4]) -> Option<BlobState> {
        let [umin, vmin, umax, vmax] = *b;
        let (w, h) = (f64::from(self.k.width), f64::from(self.k.height));
        let edge = [umin + 0.5, vmin + 0.5, w - 0.5 - umax, h - 0.5 - vmax]
            .into_iter()
            .fold(f64::INFINITY, f64::min);
        if edge < -1.0 {
            Some(BlobState::Clipped)
        } else if edge < 2.0 + self.cfg.blur_px / 2.0 {
            Some(BlobState::NearBorder)
        } else {
            None
        }
    }

    /// The projected rim's bounding box [umin, vmin, umax, vmax], px.
    fn rim_box(&self, d: &Disc, nrm: &Vector3<f64>) -> Option<[f64; 4]> {
        let e1 = nrm
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::x);
        let e2 = nrm.cross(&e1);
        let mut b = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        for s in 0..48 {
            let a = f64::from(s) / 48.0 * std::f64::consts::TAU;
            let p = d.centre + d.radius * (a.cos() * e1 + a.sin() * e2);
            let uv = self.k.project(&p)?;
            b = [
                b[0].min(uv.x),
                b[1].min(uv.y),
                b[2].max(uv.x),
                b[3].max(uv.y),
            ];
        }
        Some(b)
    }

    /// Renders a body pose moving by `motion` over a frame exposed as `ex` (motion blur
    /// from each row's integration, a rolling shutter from the rows' staggered starts)
    /// into `out`. The truth's projected centres are at the frame's middle instant
    /// (`ex.start_s` + half the exposure + half the readout); its centroids and areas are
    /// those of the blurred, skewed image. The background does not move (the on-board
    /// camera's floor is not blurred: only the blobs are).
    pub fn render_moving(
        &mut self,
        body: &Rigid,
        motion: &Motion,
        ex: &Exposure,
        out: &mut [u8],
    ) -> Vec<TruthBlob> {
        let span = ex.readout_s + ex.exposure_s;
        let step = GRID_S.min(span.max(GRID_S));
        let n = (span / step).ceil() as usize + 2;
        let grid: Vec<Vec<Disc>> = (0..n)
            .map(|g| self.discs(&motion.pose_at(body, ex.start_s + g as f64 * step)))
            .collect();
        let mid = self.discs(&motion.pose_at(body, ex.start_s + span / 2.0));
        let fps: Vec<Option<Footprint>> = (0..mid.len())
            .map(|i| self.footprint_moving(i, &grid, step, ex))
            .collect();
        let start = self.begin_frame();
        out[..start.len()].copy_from_slice(&start);
        self.compose_prints(&mid, fps, out, None)
    }

    /// Disc `i` at `tau` s after row 0's exposure start, linear between the grid's instants.
    fn disc_at(grid: &[Vec<Disc>], step: f64, i: usize, tau: f64) -> Disc {
        let x = (tau / step).max(0.0);
        let g = (x.floor() as usize).min(grid.len() - 2);
        let f = (x - g as f64).min(1.0);
        let (a, b) = (grid[g][i], grid[g + 1][i]);
        Disc {
            centre: a.centre + (b.centre - a.centre) * f,
            normal: a.normal + (b.normal - a.normal) * f,
            ..a
        }
    }

    /// The coverage of moving disc `i`: per row, the disc at that row's exposure, averaged
    /// over enough instants of the exposure that the disc moves at most half a pixel
    /// between them.
    fn footprint_moving(
        &self,
        i: usize,
        grid: &[Vec<Disc>],
        step: f64,
        ex: &Exposure,
    ) -> Option<Footprint> {
        let h = f64::from(self.k.height);
        let span = ex.readout_s + ex.exposure_s;
        // the box: every instant's rim
        let mut bb = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        let mut any = false;
        for g in grid {
            let d = g[i];
            let Some(nrm) = d.normal.try_normalize(1e-12) else {
                continue;
            };
            if Instant::of(&d, nrm, self.k.fx).is_none() {
                continue;
            }
            if let Some(b) = self.rim_box(&d, &nrm) {
                bb = [
                    bb[0].min(b[0]),
                    bb[1].min(b[1]),
                    bb[2].max(b[2]),
                    bb[3].max(b[3]),
                ];
                any = true;
            }
        }
        if !any {
            return None;
        }
        let (x0, y0, bw, bh) = self.pixel_box(&bb)?;
        let d_mid = Self::disc_at(grid, step, i, span / 2.0);
        let uv_mid = self.k.project(&d_mid.centre)?;
        let jac = self.jacobian(&uv_mid)?;
        // instants per row: the centre's travel over one exposure, in half pixels
        let travel = {
            let a = Self::disc_at(grid, step, i, ex.readout_s / 2.0);
            let b = Self::disc_at(grid, step, i, ex.readout_s / 2.0 + ex.exposure_s);
            match (self.k.project(&a.centre), self.k.project(&b.centre)) {
                (Some(p), Some(q)) => (q - p).norm(),
                _ => 0.0,
            }
        };
        let instants = if ex.exposure_s > 0.0 {
            ((travel / 0.5).ceil() as usize).clamp(1, 48)
        } else {
            1
        };
        let ss = if instants > 1 {
            self.cfg.supersample.clamp(1, 2)
        } else {
            self.cfg.supersample.max(1)
        } as usize;
        let offsets: Vec<Vector2<f64>> = (0..ss * ss)
            .map(|k| {
                let (a, b) = ((k % ss) as f64, (k / ss) as f64);
                jac * Vector2::new((a + 0.5) / ss as f64 - 0.5, (b + 0.5) / ss as f64 - 0.5)
            })
            .collect();
        let line = if self.k.height > 1 {
            ex.readout_s / (h - 1.0)
        } else {
            0.0
        };
        let blur = self.cfg.blur_px;
        let width = self.k.width as usize;
        let mut coverage = vec![0f32; bw * bh];
        // per row, the disc at each instant
        let mut at: Vec<Option<Instant>> = Vec::with_capacity(instants);
        for yy in 0..bh {
            let row = (y0 + yy) as f64;
            at.clear();
            for j in 0..instants {
                let tau = row * line + (j as f64 + 0.5) / instants as f64 * ex.exposure_s;
                let d = Self::disc_at(grid, step, i, tau);
                // facing away at this instant, it adds nothing (but counts in the average)
                if let Some(nrm) = d.normal.try_normalize(1e-12) {
                    at.push(Instant::of(&d, nrm, self.k.fx));
                }
            }
            if at.is_empty() {
                continue;
            }
            let samples = (instants * offsets.len()) as f64;
            for xx in 0..bw {
                let [nx, ny] = self.norm[(y0 + yy) * width + x0 + xx];
                if !nx.is_finite() {
                    continue;
                }
                let sum: f64 = at
                    .iter()
                    .flatten()
                    .map(|i| i.cover(nx, ny, &offsets, blur))
                    .sum();
                coverage[yy * bw + xx] = (sum / samples) as f32;
            }
        }
        if coverage.iter().all(|&v| v == 0.0) {
            return None;
        }
        let clipped = self.border_state(&bb);
        Some(Footprint {
            disc: d_mid,
            x0,
            y0,
            w: bw,
            h: bh,
            coverage,
            clipped,
        })
    }

    /// d(normalised)/d(pixel) at a pixel.
    fn jacobian(&self, uv: &Vector2<f64>) -> Option<Matrix2<f64>> {
        let h = 0.5;
        let a = self.k.normalised(uv.x - h, uv.y)?;
        let b = self.k.normalised(uv.x + h, uv.y)?;
        let c = self.k.normalised(uv.x, uv.y - h)?;
        let d = self.k.normalised(uv.x, uv.y + h)?;
        Some(Matrix2::new(b.x - a.x, d.x - c.x, b.y - a.y, d.y - c.y))
    }

    fn composite(&mut self, fp: &Footprint, out: &mut [u8]) {
        let width = self.k.width as usize;
        let (mut yb, mut ub, mut vb) = (
            f32::from(fp.disc.yuv.0),
            f32::from(fp.disc.yuv.1),
            f32::from(fp.disc.yuv.2),
        );
        // over a lit, noisy background: the disc's colour lit, its pixels given noise
        let lit = self.current.is_some();
        if lit {
            let g = self.cfg.lighting as f32;
            yb = (16.0 + (yb - 16.0) * g).clamp(0.0, 255.0);
            ub = (128.0 + (ub - 128.0) * g).clamp(0.0, 255.0);
            vb = (128.0 + (vb - 128.0) * g).clamp(0.0, 255.0);
        }
        let noisy = lit && self.cfg.noise_std > 0.0;
        let cov = |xx: isize, yy: usize| -> f32 {
            if xx < 0 || xx as usize >= fp.w {
                0.0
            } else {
                fp.coverage[yy * fp.w + xx as usize]
            }
        };
        for yy in 0..fp.h {
            let y = fp.y0 + yy;
            let start = fp.x0 & !1;
            let end = (fp.x0 + fp.w).min(width);
            for x in (start..end).step_by(2) {
                let c0 = cov(x as isize - fp.x0 as isize, yy);
                let c1 = cov(x as isize + 1 - fp.x0 as isize, yy);
                if c0 == 0.0 && c1 == 0.0 {
                    continue;
                }
                let at = (y * width + x) * 2;
                let n = if noisy {
                    let bits = xorshift(&mut self.rng);
                    let at =
                        |k: u32| f32::from(self.noise[((bits >> (k * 16)) & NOISE_MASK) as usize]);
                    [at(0), at(1), at(2), at(3)]
                } else {
                    [0.0; 4]
                };
                let px = &mut out[at..at + 4];
                // the background's noise fades as the disc covers it, the disc's comes in
                // (clamped first, so adding ½ and truncating rounds as `round` does, without
                // the libm call `round` is on baseline x86-64)
                let mix = |bg: u8, fg: f32, c: f32, n: f32| {
                    ((f32::from(bg) + (fg + n - f32::from(bg)) * c).clamp(0.0, 255.0) + 0.5) as u8
                };
                let cm = (c0 + c1) / 2.0;
                px[0] = mix(px[0], yb, c0, n[0]);
                px[1] = mix(px[1], ub, cm, n[1]);
                px[2] = mix(px[2], yb, c1, n[2]);
                px[3] = mix(px[3], vb, cm, n[3]);
            }
        }
    }

    /// Lighting gain and sensor noise over the whole frame.
    fn finish(&mut self, out: &mut [u8]) {
        let gain = self.cfg.lighting;
        let noisy = self.cfg.noise_std > 0.0;
        if (gain - 1.0).abs() < 1e-9 && !noisy {
            return;
        }
        // per code value: neutral + (v − neutral)·gain, as lookup tables
        let mut luma = [0u8; 256];
        let mut chroma = [0u8; 256];
        for v in 0..256 {
            let f = v as f64;
            luma[v] = (16.0 + (f - 16.0) * gain).round().clamp(0.0, 255.0) as u8;
            chroma[v] = (128.0 + (f - 128.0) * gain).round().clamp(0.0, 255.0) as u8;
        }
        let n = self.raw.len();
        let mut bits = 0u64;
        for (i, px) in out[..n].iter_mut().enumerate() {
            let lit = if i % 2 == 0 {
                luma[*px as usize]
            } else {
                chroma[*px as usize]
            };
            *px = if noisy {
                if i % 4 == 0 {
                    bits = xorshift(&mut self.rng);
                }
                let idx = ((bits >> ((i % 4) * 16)) & NOISE_MASK) as usize;
                (i16::from(lit) + i16::from(self.noise[idx])).clamp(0, 255) as u8
            } else {
                lit
            };
        }
    }
}

fn overlap(a: &Footprint, b: &Footprint) -> bool {
    let x0 = a.x0.max(b.x0);
    let x1 = (a.x0 + a.w).min(b.x0 + b.w);
    let y0 = a.y0.max(b.y0);
    let y1 = (a.y0 + a.h).min(b.y0 + b.h);
    for y in y0..y1 {
        for x in x0..x1 {
            let ca = a.coverage[(y - a.y0) * a.w + x - a.x0];
            let cb = b.coverage[(y - b.y0) * b.w + x - b.x0];
            if ca > 0.0 && cb > 0.0 {
                return true;
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::body_pose;

    fn clean() -> RenderConfig {
        RenderConfig {
            noise_std: 0.0,
            ..RenderConfig::default()
        }
    }

    #[test]
    fn a_fronto_parallel_disc_has_the_pinhole_area_and_centre() {
        let rig = Rig {
            ground: Intrinsics::pinhole(640, 480, 48.8),
            ..Rig::default()
        };
        let mut r = Renderer::new(CameraId::Ground, rig.clone(), clean());
        let mut out = vec![0u8; r.frame_len()];
        for (x, y, z) in [(0.0, 0.0, 1.0), (0.13, -0.07, 1.5), (-0.2, 0.1, 2.0)] {
            let d = Disc {
                number: 1,
                class: 0,
                yuv: (81, 90, 240),
                centre: Vector3::new(x, y, z),
                normal: Vector3::new(0.0, 0.0, -1.0),
                radius: 0.025,
            };
            let t = r.render_discs(&[d], &mut out)[0];
            assert_eq!(t.state, BlobState::Visible);
            let f = rig.ground.fx;
            // a disc parallel to the image plane projects by a pure scaling f/z: a circle of
            // radius f·r/z centred on the projection of its centre, wherever it is
            let want = std::f64::consts::PI * (0.025 * f / z).powi(2);
            assert!(
                (t.area / want - 1.0).abs() < 0.02,
                "area {} vs {want}",
                t.area
            );
            assert!(
                (t.cu - t.u).abs() < 0.05 && (t.cv - t.v).abs() < 0.05,
                "{t:?}"
            );
        }
    }

    #[test]
    fn the_hover_scene_shows_five_blobs_up_and_one_down() {
        let rig = Rig::default();
        let body = body_pose([0.25, 0.2, 1.3], [0.4, 0.05, -0.03]);
        let mut g = Renderer::new(CameraId::Ground, rig.clone(), RenderConfig::default());
        let mut out = vec![0u8; g.frame_len()];
        let t = g.render(&body, &mut out);
        assert_eq!(t.len(), 5);
        assert!(t.iter().all(|b| b.state == BlobState::Visible), "{t:?}");
        // area follows distance: at 1.3 m a 2.5 cm disc is about π(0.025·705/1.3)² px²
        assert!(t.iter().all(|b| b.area > 400.0 && b.area < 800.0), "{t:?}");
        let mut o = Renderer::new(CameraId::Onboard, rig, RenderConfig::default());
        let t = o.render(&body, &mut out);
        assert_eq!(t.len(), 1);
        assert_eq!((t[0].number, t[0].state), (2, BlobState::Visible));
    }

    #[test]
    fn nearer_discs_occlude_and_the_border_clips() {
        let mut r = Renderer::new(CameraId::Ground, Rig::default(), clean());
        let mut out = vec![0u8; r.frame_len()];
        let disc = |n, x: f64, z: f64| Disc {
            number: n,
            class: n - 1,
            yuv: (100, 200, 60),
            centre: Vector3::new(x, 0.0, z),
            normal: Vector3::new(0.0, 0.0, -1.0),
            radius: 0.025,
        };
        let t = r.render_discs(
            &[
                disc(1, 0.0, 1.5),
                disc(2, 0.01, 1.0),
                disc(3, 0.44, 1.0),
                disc(4, 5.0, 1.0),
            ],
            &mut out,
        );
        assert_eq!(t[0].state, BlobState::Occluded);
        assert_eq!(t[1].state, BlobState::Visible);
        assert_eq!(t[2].state, BlobState::Clipped);
        assert_eq!(t[3].state, BlobState::Hidden);
    }

    #[test]
    fn supersampling_only_near_the_outline_draws_the_same_image() {
        let exact = RenderConfig {
            fast_edges: false,
            ..clean()
        };
        let mut fast = Renderer::new(CameraId::Ground, Rig::default(), clean());
        let mut slow = Renderer::new(CameraId::Ground, Rig::default(), exact);
        let (mut a, mut b) = (vec![0u8; fast.frame_len()], vec![0u8; fast.frame_len()]);
        let mut s = 7u64;
        let mut uniform = || (xorshift(&mut s) >> 11) as f64 / (1u64 << 53) as f64;
        for _ in 0..40 {
            // discs near and far, tilted up to 80°, across the view
            let z = 0.15 + 1.5 * uniform();
            let centre = Vector3::new((uniform() - 0.5) * z * 0.8, (uniform() - 0.5) * z * 0.6, z);
            let tilt = 80f64.to_radians() * uniform();
            let az = std::f64::consts::TAU * uniform();
            let normal = Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), -tilt.cos());
            let disc = Disc {
                number: 1,
                class: 0,
                yuv: (200, 60, 190),
                centre,
                normal,
                radius: 0.025,
            };
            let ta = fast.render_discs(&[disc], &mut a);
            let tb = slow.render_discs(&[disc], &mut b);
            // (NaN fields of a hidden blob compare unequal: compare the printed truth)
            assert_eq!(format!("{ta:?}"), format!("{tb:?}"), "{disc:?}");
            assert!(a == b, "the images differ for {disc:?}");
        }
    }

    #[test]
    fn a_reused_buffer_is_repaired_to_the_image_a_fresh_one_gets() {
        let mut r = Renderer::new(CameraId::Ground, Rig::default(), RenderConfig::default());
        let mut reused = vec![0u8; r.frame_len()];
        let mut canvas = None;
        for k in 0..12 {
            let t = f64::from(k) * 0.4;
            let body = crate::model::body_pose(
                [0.2 * t.sin(), 0.15 * t.cos(), 0.9 + 0.05 * t],
                [t, 0.1, -0.1],
            );
            let (truth, next) = r.render_reusing(&body, &mut reused, canvas.as_ref());
            let c = next.expect("the fast path keeps a canvas");
            // the same frame drawn from scratch on the same background
            let mut fresh = r.variants[c.variant].to_vec();
            r.current = Some(c.variant);
            let again = r.render_over(&body, &mut fresh);
            assert_eq!(format!("{truth:?}"), format!("{again:?}"));
            // the disc pixels carry fresh noise each time: compare outside the boxes
            let width = r.k.width as usize;
            let inside = |i: usize| {
                let (x, y) = ((i / 2) % width, (i / 2) / width);
                c.boxes
                    .iter()
                    .any(|b| x >= b[0] && x < b[2] && y >= b[1] && y < b[3])
            };
            let differ = (0..fresh.len())
                .filter(|&i| !inside(i) && fresh[i] != reused[i])
                .count();
            assert_eq!(
                differ, 0,
                "frame {k}: {differ} bytes outside the discs differ"
            );
            assert!(!c.boxes.is_empty());
            canvas = Some(c);
        }
    }

    #[test]
    fn lighting_scales_about_neutral_and_noise_has_its_spread() {
        let mut r = Renderer::new(
            CameraId::Onboard,
            Rig::default(),
            RenderConfig {
                noise_std: 3.0,
                ..RenderConfig::default()
            },
        );
        let mut a = vec![0u8; r.frame_len()];
        let mut b = vec![0u8; r.frame_len()];
        r.render_discs(&[], &mut a);
        r.render_discs(&[], &mut b);
        let diffs: Vec<f64> = a
            .iter()
            .zip(&b)
            .map(|(x, y)| f64::from(*x) - f64::from(*y))
            .collect();
        let var = diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64;
        // the difference of two independent noises has twice the variance
        assert!(
            (var / 2.0).sqrt() > 2.7 && (var / 2.0).sqrt() < 3.3,
            "noise std {}",
            (var / 2.0).sqrt()
        );
        r.set_noise(0.0);
        r.render_discs(&[], &mut a);
        r.set_lighting(0.5);
        r.render_discs(&[], &mut b);
        let (ya, yb) = (f64::from(a[1000]), f64::from(b[1000]));
        assert!(((yb - 16.0) - (ya - 16.0) * 0.5).abs() <= 1.0);
    }

    /// Coverage-weighted mean and variance of x, and the per-row centroid, of a footprint.
    fn moments(fp: &Footprint) -> (f64, f64, Vec<(f64, f64)>) {
        let (mut a, mut sx, mut sxx) = (0.0, 0.0, 0.0);
        let mut rows = Vec::new();
        for yy in 0..fp.h {
            let (mut ra, mut rx) = (0.0, 0.0);
            for xx in 0..fp.w {
                let c = f64::from(fp.coverage[yy * fp.w + xx]);
                let x = (fp.x0 + xx) as f64;
                a += c;
                sx += c * x;
                sxx += c * x * x;
                ra += c;
                rx += c * x;
            }
            if ra > 1.0 {
                rows.push(((fp.y0 + yy) as f64, rx / ra));
            }
        }
        let m = sx / a;
        (m, sxx / a - m * m, rows)
    }

    /// The footprints of blob `i` for a body moving at `v` (W, m/s) exposed as `ex`.
    fn moving_print(v: Vector3<f64>, ex: Exposure) -> (Footprint, f64) {
        let r = Renderer::new(CameraId::Ground, Rig::default(), clean());
        let body = body_pose([0.1, 0.05, 1.5], [0.0, 0.0, 0.0]);
        let motion = Motion {
            velocity: v,
            body_rates: Vector3::zeros(),
        };
        let span = ex.readout_s + ex.exposure_s;
        let n = (span / GRID_S).ceil() as usize + 2;
        let grid: Vec<Vec<Disc>> = (0..n)
            .map(|g| r.discs(&motion.pose_at(&body, ex.start_s + g as f64 * GRID_S)))
            .collect();
        let fp = r.footprint_moving(0, &grid, GRID_S, &ex).unwrap();
        // the disc centre's image speed, px/s (along x)
        let a = r.k.project(&grid[0][0].centre).unwrap();
        let b = r.k.project(&grid[n - 1][0].centre).unwrap();
        let speed = (b.x - a.x) / ((n - 1) as f64 * GRID_S);
        (fp, speed)
    }

    #[test]
    fn motion_blur_spreads_a_disc_by_its_speed_times_the_exposure() {
        let v = Vector3::new(1.0, 0.0, 0.0);
        let still = Exposure::default();
        let ex = Exposure {
            exposure_s: 0.010,
            ..still
        };
        let (fp0, _) = moving_print(v, still);
        let (fp1, speed) = moving_print(v, ex);
        let blur = speed * ex.exposure_s;
        assert!(blur > 4.0, "{blur} px: the test needs a visible streak");
        // blurring is a convolution with a box `blur` px long along the motion: the
        // variance along x grows by blur²/12, the area stays
        let (m0, var0, _) = moments(&fp0);
        let (m1, var1, _) = moments(&fp1);
        let grown = var1 - var0;
        assert!(
            (grown / (blur * blur / 12.0) - 1.0).abs() < 0.05,
            "variance grew by {grown} px², a {blur} px box adds {}",
            blur * blur / 12.0
        );
        // and the centroid is the centre's mean position over the exposure
        assert!(
            (m1 - m0 - blur / 2.0).abs() < 0.05,
            "{m0} → {m1}, blur {blur}"
        );
        let area = |fp: &Footprint| fp.coverage.iter().map(|&c| f64::from(c)).sum::<f64>();
        assert!((area(&fp1) / area(&fp0) - 1.0).abs() < 0.01);
    }

    #[test]
    fn a_rolling_shutter_skews_a_moving_disc_by_the_readout_time() {
        let v = Vector3::new(3.0, 0.0, 0.0);
        let ex = Exposure {
            readout_s: 0.030,
            ..Exposure::default()
        };
        let slope_of = |fp: &Footprint| {
            let (_, _, rows) = moments(fp);
            let n = rows.len() as f64;
            let (my, mx) = (
                rows.iter().map(|r| r.0).sum::<f64>() / n,
                rows.iter().map(|r| r.1).sum::<f64>() / n,
            );
            rows.iter().map(|r| (r.0 - my) * (r.1 - mx)).sum::<f64>()
                / rows.iter().map(|r| (r.0 - my).powi(2)).sum::<f64>()
        };
        let (fp, speed) = moving_print(v, ex);
        let (still, _) = moving_print(v, Exposure::default());
        // each row is seen readout/(H − 1) later than the one above: its centroid moves on
        // by speed × that (the lens bends a still disc's rows a little: that is taken off)
        let want = speed * ex.readout_s / 479.0;
        let (skew, bent) = (slope_of(&fp), slope_of(&still));
        assert!(bent.abs() < 0.1 * want, "a global shutter's skew {bent}");
        assert!(
            ((skew - bent) / want - 1.0).abs() < 0.05,
            "skew {skew} px/row, readout × motion gives {want}"
        );
    }

    #[test]
    fn a_still_frame_through_the_moving_path_is_the_plain_image() {
        let body = body_pose([0.25, 0.2, 1.3], [0.4, 0.05, -0.03]);
        let mut r = Renderer::new(CameraId::Ground, Rig::default(), clean());
        let mut a = vec![0u8; r.frame_len()];
        let mut b = vec![0u8; r.frame_len()];
        let ta = r.render(&body, &mut a);
        let tb = r.render_moving(&body, &Motion::default(), &Exposure::default(), &mut b);
        let worst = a.iter().zip(&b).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
        assert!(worst <= 1, "differs by {worst} code values");
        for (x, y) in ta.iter().zip(&tb) {
            assert_eq!(x.state, y.state);
            assert!((x.area - y.area).abs() < 1e-3 * x.area && (x.cu - y.cu).abs() < 1e-3);
        }
    }
}
