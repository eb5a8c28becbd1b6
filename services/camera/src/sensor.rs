//! The simulated sensor's light and timing (`[sim.camera]` of a rig; see
//! `dualcam_model::realism`): what a real camera does to the clean image the renderer draws,
//! and when its frames arrive. The geometric effects of the exposure (motion blur, the
//! rolling shutter) are the renderer's ([`crate::render::Renderer::render_moving`]).
//!
//! **Light** ([`Sensor::expose`]), per pixel of a clean YUYV frame:
//! 1. decode BT.601 to R′G′B′, and each channel to linear light through a 2.2 power law (the
//!    stand-in for the camera's tone curve);
//! 2. multiply by the light falling on it: the lighting steps, the gradient across the image,
//!    the vignetting (a cos⁴-law falloff, 1/(1 + k·r²)², with k set by the loss at the corner),
//!    the exposure's gain (fixed when locked, else an auto-exposure loop that moves the gain
//!    toward the target mean luma with the time constant given, in linear light), and the white balance's
//!    red and blue gains, which wander as an Ornstein–Uhlenbeck process of the rms given and a
//!    5 s time constant;
//! 3. in electrons (a white pixel fills the well): add shot noise (Gaussian of variance equal
//!    to the signal, Poisson's) and read noise, clip to the well;
//! 4. encode back through the power law and BT.601, the pair's chroma averaged (4:2:2).
//!
//! **Timing** ([`FrameTiming`]): a frame is lost with the drop rate; its exposure starts off its
//! stamp by Gaussian jitter; it is delivered after the capture-to-delivery delay (Gaussian,
//! never negative, and never before the frame before it: a USB/V4L2 queue keeps its order).

use dualcam_model::realism::CameraRealism;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

/// Time constant of the white balance's wander, s.
pub const WB_TIME_CONSTANT_S: f64 = 5.0;

/// The tone curve's exponent.
pub const GAMMA: f32 = 2.2;

const ENCODE_STEPS: usize = 4096;

fn xorshift(s: &mut u64) -> u64 {
    *s ^= *s << 13;
    *s ^= *s >> 7;
    *s ^= *s << 17;
    *s
}

/// One camera's light path, with its state (the exposure loop, the white balance).
pub struct Sensor {
    cfg: CameraRealism,
    width: usize,
    height: usize,
    /// Gradient × vignetting per pixel.
    field: Vec<f32>,
    /// Code value (0–255) to linear light.
    decode: [f32; 256],
    /// Linear light on ENCODE_STEPS steps to code value.
    encode: Vec<f32>,
    normals: Vec<f32>,
    bits: u64,
    rng: StdRng,
    gain: f64,
    wb: [f64; 2],
    last_t: Option<f64>,
    mean_luma: f64,
    /// The exposure loop's target luma (set by the first frame when not configured).
    target: Option<f64>,
}

impl Sensor {
    /// The light path of `cfg` for frames of `width`×`height`; `stream` tells the cameras'
    /// random streams apart under one seed.
    pub fn new(cfg: &CameraRealism, width: usize, height: usize, stream: u64) -> Self {
        let seed = cfg.seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut rng = StdRng::seed_from_u64(seed);
        let normals = (0..1 << 16)
            .map(|_| {
                let z: f64 = StandardNormal.sample(&mut rng);
                z as f32
            })
            .collect();
        let (w, h) = (width as f64, height as f64);
        let (cx, cy) = ((w - 1.0) / 2.0, (h - 1.0) / 2.0);
        let corner2 = cx * cx + cy * cy;
        // cos⁴ law: 1/(1 + k·ρ²)², ρ the radius over the corner's, (1 + k)⁻² = 1 − loss
        let k = (1.0 - cfg.vignetting).powf(-0.5) - 1.0;
        let g = cfg.lighting_gradient;
        let mut field = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                let rho2 = (dx * dx + dy * dy) / corner2.max(1e-9);
                let v = 1.0 / (1.0 + k * rho2).powi(2);
                let ramp = 1.0 + g * (x as f64 / (w - 1.0).max(1.0) - 0.5);
                field.push((v * ramp) as f32);
            }
        }
        let decode = std::array::from_fn(|c| (c as f32 / 255.0).powf(GAMMA));
        let encode = (0..=ENCODE_STEPS)
            .map(|i| 255.0 * (i as f32 / ENCODE_STEPS as f32).powf(1.0 / GAMMA))
            .collect();
        Self {
            cfg: cfg.clone(),
            width,
            height,
            field,
            decode,
            encode,
            normals,
            bits: rng.r#gen::<u64>() | 1,
            rng,
            gain: 1.0,
            wb: [0.0; 2],
            last_t: None,
            mean_luma: f64::NAN,
            target: None,
        }
    }

    /// The exposure's gain now (1 at the start; fixed when locked).
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// The white balance's red and blue gains now.
    pub fn white_balance(&self) -> [f64; 2] {
        [1.0 + self.wb[0], 1.0 + self.wb[1]]
    }

    /// The last frame's mean luma, code values.
    pub fn mean_luma(&self) -> f64 {
        self.mean_luma
    }

    /// Applies the light, exposure and noise to the clean frame `frame` (YUYV), taken at
    /// `t_s` s of the run, under the extra lighting gain `lighting` (1: nominal).
    pub fn expose(&mut self, frame: &mut [u8], t_s: f64, lighting: f64) {
        let dt = self.last_t.map_or(0.0, |l| (t_s - l).max(0.0));
        self.last_t = Some(t_s);
        if self.cfg.white_balance_drift > 0.0 && dt > 0.0 {
            let a = (-dt / WB_TIME_CONSTANT_S).exp();
            let s = self.cfg.white_balance_drift * (1.0 - a * a).sqrt();
            for d in &mut self.wb {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                *d = *d * a + s * n;
            }
        }
        let light = (self.cfg.lighting_at(t_s) * lighting * self.gain) as f32;
        let wb = [self.wb[0] as f32, self.wb[1] as f32];
        let gains = [light * (1.0 + wb[0]), light, light * (1.0 + wb[1])];
        let fw = self.cfg.full_well_e as f32;
        let inv_fw = if fw > 0.0 { 1.0 / fw } else { 0.0 };
        let read2 = (self.cfg.read_noise_e * self.cfg.read_noise_e) as f32;
        let noisy = fw > 0.0;
        let (w, h) = (self.width, self.height);
        let (decode, encode, normals, field) = (
            &self.decode,
            &self.encode[..],
            &self.normals[..],
            &self.field[..],
        );
        let mut bits = self.bits;
        let steps = ENCODE_STEPS as f32;
        let mut luma_sum = 0u64;
        // a row at a time, in stages the compiler can vectorise: decode to linear light,
        // the light and the noise, encode
        let mut lin = [vec![0f32; w], vec![0f32; w], vec![0f32; w]];
        let mut noise = [vec![0f32; w], vec![0f32; w], vec![0f32; w]];
        let mut codes = [vec![0u16; w], vec![0u16; w], vec![0u16; w]];
        for (y, row) in frame.chunks_exact_mut(w * 2).take(h).enumerate() {
            let frow = &field[y * w..(y + 1) * w];
            for (pair, px) in row.chunks_exact(4).enumerate() {
                let u = f32::from(px[1]) - 128.0;
                let v = f32::from(px[3]) - 128.0;
                let (cr, cg, cb) = (1.596_027 * v, -0.391_762 * u - 0.812_968 * v, 2.017_232 * u);
                for k in 0..2 {
                    let yy = (f32::from(px[k * 2]) - 16.0) * 1.164_383;
                    let x = pair * 2 + k;
                    let q = |c: f32| (c.clamp(0.0, 255.0) + 0.5) as u8;
                    codes[0][x] = u16::from(q(yy + cr));
                    codes[1][x] = u16::from(q(yy + cg));
                    codes[2][x] = u16::from(q(yy + cb));
                }
            }
            for c in 0..3 {
                let g = gains[c];
                for ((l, &code), &f) in lin[c].iter_mut().zip(&codes[c]).zip(frow) {
                    *l = decode[usize::from(code) & 255] * f * g;
                }
            }
            if noisy {
                let [n0, n1, n2] = &mut noise;
                for ((a, b), c) in n0.iter_mut().zip(n1.iter_mut()).zip(n2.iter_mut()) {
                    let r = xorshift(&mut bits);
                    *a = normals[(r & 0xFFFF) as usize];
                    *b = normals[((r >> 16) & 0xFFFF) as usize];
                    *c = normals[((r >> 32) & 0xFFFF) as usize];
                }
                for c in 0..3 {
                    for (l, &n) in lin[c].iter_mut().zip(&noise[c]) {
                        let e = *l * fw;
                        *l = (e + n * (e.max(0.0) + read2).sqrt()) * inv_fw;
                    }
                }
            }
            for c in 0..3 {
                for (code, &l) in codes[c].iter_mut().zip(&lin[c]) {
                    *code = (l.clamp(0.0, 1.0) * steps + 0.5) as u16;
                }
            }
            for (pair, px) in row.chunks_exact_mut(4).enumerate() {
                let (mut su, mut sv) = (0.0f32, 0.0f32);
                for k in 0..2 {
                    let x = pair * 2 + k;
                    let at = |c: usize| encode[usize::from(codes[c][x]).min(ENCODE_STEPS)];
                    let (r, g, b) = (at(0), at(1), at(2));
                    let ynew = 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
                    su += (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
                    sv += (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
                    let yq = (ynew.clamp(0.0, 255.0) + 0.5) as u8;
                    px[k * 2] = yq;
                    luma_sum += u64::from(yq);
                }
                px[1] = ((128.0 + su / 2.0).clamp(0.0, 255.0) + 0.5) as u8;
                px[3] = ((128.0 + sv / 2.0).clamp(0.0, 255.0) + 0.5) as u8;
            }
        }
        self.bits = bits;
        self.mean_luma = luma_sum as f64 / (w * h).max(1) as f64;
        if let Some(ae) = self.cfg.auto_exposure {
            let target = *self
                .target
                .get_or_insert(ae.target_luma.unwrap_or(self.mean_luma));
            if dt > 0.0 && self.mean_luma > 16.5 {
                // the log of the gain closes on the log of the correction at 1/τ, in linear
                // light (through the tone curve)
                let want = ((target - 16.0) / (self.mean_luma - 16.0)).powf(f64::from(GAMMA));
                let step = want.ln() * (1.0 - (-dt / ae.time_constant_s).exp());
                self.gain = (self.gain * step.exp()).clamp(1.0 / 32.0, 32.0);
            }
        }
    }
}

/// What becomes of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fate {
    /// Lost on the way (never delivered).
    pub dropped: bool,
    /// The exposure's true start from the frame's stamp, s.
    pub start_s: f64,
    /// Delivered this long after its stamp, s.
    pub delivery_s: f64,
}

/// The timing of one camera's frames.
pub struct FrameTiming {
    cfg: CameraRealism,
    rng: StdRng,
    last_delivery: f64,
}

impl FrameTiming {
    /// The timing of `cfg`; `stream` tells the cameras apart under one seed.
    pub fn new(cfg: &CameraRealism, stream: u64) -> Self {
        Self {
            cfg: cfg.clone(),
            rng: StdRng::seed_from_u64(
                cfg.seed ^ 0x7155_0000 ^ stream.wrapping_mul(0xA24B_AED4_963E_E407),
            ),
            last_delivery: f64::NEG_INFINITY,
        }
    }

    /// The fate of the frame stamped `stamp_s` (frames in stamp order).
    pub fn fate(&mut self, stamp_s: f64) -> Fate {
        let c = &self.cfg;
        let dropped = c.drop_rate > 0.0 && self.rng.r#gen::<f64>() < c.drop_rate;
        let gauss = |rng: &mut StdRng, sd: f64| {
            if sd > 0.0 {
                let n: f64 = StandardNormal.sample(rng);
                n * sd
            } else {
                0.0
            }
        };
        let start_s = gauss(&mut self.rng, c.jitter_ms * 1e-3);
        let delay =
            (c.delivery_ms * 1e-3 + gauss(&mut self.rng, c.delivery_jitter_ms * 1e-3)).max(0.0);
        let at = (stamp_s + delay).max(self.last_delivery);
        if !dropped {
            self.last_delivery = at;
        }
        Fate {
            dropped,
            start_s,
            delivery_s: at - stamp_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualcam_model::realism::AutoExposure;

    const W: usize = 160;
    const H: usize = 120;

    /// A flat grey frame of luma `y`.
    fn grey(y: u8) -> Vec<u8> {
        [y, 128, y, 128].repeat(W * H / 2)
    }

    fn linear(y: u8) -> f64 {
        // grey: R′ = G′ = B′ = 1.164·(Y − 16)
        let c = ((f64::from(y) - 16.0) * 1.164_383).clamp(0.0, 255.0) / 255.0;
        c.powf(f64::from(GAMMA))
    }

    fn lumas(f: &[u8]) -> Vec<f64> {
        f.chunks_exact(2).map(|p| f64::from(p[0])).collect()
    }

    fn stats(v: &[f64]) -> (f64, f64) {
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        (m, v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n)
    }

    #[test]
    fn noise_in_linear_light_is_shot_plus_read_noise() {
        let fw = 1500.0;
        let read = 8.0;
        let cfg = CameraRealism {
            full_well_e: fw,
            read_noise_e: read,
            ..Default::default()
        };
        // Y′ = Σ w_c·C′_c: per channel noise adds Σ w_c² of it (w in Y′ per C′, BT.601)
        let w2: f64 = [65.481f64, 128.553, 24.966]
            .iter()
            .map(|w| (w / 255.0).powi(2))
            .sum();
        for y0 in [70u8, 140] {
            let mut s = Sensor::new(&cfg, W, H, 0);
            let mut f = grey(y0);
            s.expose(&mut f, 0.0, 1.0);
            let ys = lumas(&f);
            let (my, vy) = stats(&ys);
            // back through the tone curve's slope at the mean: electrons' variance
            let lin = linear(y0);
            let slope = 255.0 * f64::from(GAMMA).recip() * lin.powf(1.0 / f64::from(GAMMA) - 1.0);
            let var_lin = (vy - 1.0 / 12.0) / (w2 * slope * slope);
            let var_e = var_lin * fw * fw;
            let want = lin * fw + read * read;
            assert!(
                (var_e / want - 1.0).abs() < 0.1,
                "Y {y0}: variance {var_e:.0} e², shot + read give {want:.0}"
            );
            assert!((my - f64::from(y0)).abs() < 1.0, "mean {my} vs {y0}");
        }
    }

    #[test]
    fn vignetting_and_the_gradient_shape_the_light_as_defined() {
        let cfg = CameraRealism {
            vignetting: 0.4,
            ..Default::default()
        };
        let mut s = Sensor::new(&cfg, W, H, 0);
        let mut f = grey(180);
        s.expose(&mut f, 0.0, 1.0);
        let at = |f: &[u8], x: usize, y: usize| linear(f[(y * W + x) * 2]);
        let centre = (at(&f, W / 2, H / 2) + at(&f, W / 2 - 1, H / 2 - 1)) / 2.0;
        let corner = at(&f, 0, 0);
        assert!((corner / centre - 0.6).abs() < 0.02, "{}", corner / centre);
        let cfg = CameraRealism {
            lighting_gradient: 0.3,
            ..Default::default()
        };
        let mut s = Sensor::new(&cfg, W, H, 0);
        let mut f = grey(150);
        s.expose(&mut f, 0.0, 1.0);
        let ratio = at(&f, W - 1, H / 2) / at(&f, 0, H / 2);
        assert!((ratio - 1.15 / 0.85).abs() < 0.03, "{ratio}");
    }

    #[test]
    fn auto_exposure_recovers_a_lighting_step_with_its_time_constant_and_a_locked_one_does_not() {
        let ae = AutoExposure {
            target_luma: Some(120.0),
            time_constant_s: 0.5,
        };
        let run = |auto: Option<AutoExposure>| {
            let cfg = CameraRealism {
                lighting_steps: vec![[1.0, 0.5]],
                auto_exposure: auto,
                ..Default::default()
            };
            let mut s = Sensor::new(&cfg, W, H, 0);
            let mut trace = Vec::new();
            for i in 0..=90 {
                let t = f64::from(i) / 30.0;
                let mut f = grey(120);
                s.expose(&mut f, t, 1.0);
                trace.push((t, s.gain(), s.mean_luma()));
            }
            trace
        };
        let auto = run(Some(ae));
        // before the step the scene is at the target: the gain stays 1
        assert!((auto[29].1 - 1.0).abs() < 0.01, "{:?}", auto[29]);
        // one time constant after the step the log gain has closed most of ln 2 (a frame
        // late: the loop measures the frame it has just made)
        let at = auto.iter().find(|s| s.0 >= 1.5 + 1.0 / 30.0).unwrap();
        let closed = at.1.ln() / 2f64.ln();
        assert!(closed > 0.5 && closed < 0.75, "closed {closed} of the step");
        assert!(auto.last().unwrap().2 > 110.0, "{:?}", auto.last());
        // without a target, the first frame's brightness is held
        let held = run(Some(AutoExposure {
            target_luma: None,
            ..ae
        }));
        assert!(
            (held.last().unwrap().2 - 120.0).abs() < 10.0,
            "{:?}",
            held.last()
        );
        let locked = run(None);
        assert!(locked.iter().all(|s| s.1 == 1.0));
        assert!(locked.last().unwrap().2 < 100.0, "{:?}", locked.last());
    }

    #[test]
    fn the_same_seed_gives_the_same_frame_and_defaults_change_nothing() {
        let cfg = CameraRealism {
            full_well_e: 5000.0,
            read_noise_e: 10.0,
            white_balance_drift: 0.05,
            ..Default::default()
        };
        let frame = |cfg: &CameraRealism, stream| {
            let mut s = Sensor::new(cfg, W, H, stream);
            let mut f = grey(100);
            s.expose(&mut f, 0.0, 1.0);
            s.expose(&mut f, 0.1, 1.0);
            f
        };
        assert_eq!(frame(&cfg, 0), frame(&cfg, 0));
        assert_ne!(frame(&cfg, 0), frame(&cfg, 1));
        // no effect on: the light path returns the clean frame (a grey within rounding)
        let off = frame(&CameraRealism::default(), 0);
        assert!(
            off.chunks_exact(2)
                .all(|p| p[0].abs_diff(100) <= 1 && p[1].abs_diff(128) <= 1)
        );
    }

    #[test]
    fn the_white_balance_wanders_with_its_rms_and_time_constant() {
        let cfg = CameraRealism {
            white_balance_drift: 0.03,
            ..Default::default()
        };
        let mut s = Sensor::new(&cfg, 2, 2, 0);
        let mut f = [100u8, 128, 100, 128].repeat(2);
        let dt = 0.1;
        let reds: Vec<f64> = (0..40_000)
            .map(|i| {
                s.expose(&mut f, f64::from(i) * dt, 1.0);
                s.white_balance()[0] - 1.0
            })
            .collect();
        let (m, v) = stats(&reds[1000..]);
        assert!(
            m.abs() < 0.01 && (v.sqrt() / 0.03 - 1.0).abs() < 0.15,
            "{m} {}",
            v.sqrt()
        );
        // an Ornstein–Uhlenbeck wander: correlation e⁻¹ after its time constant
        let lag = (WB_TIME_CONSTANT_S / dt) as usize;
        let x = &reds[1000..];
        let r = (0..x.len() - lag)
            .map(|i| (x[i] - m) * (x[i + lag] - m))
            .sum::<f64>()
            / (x.len() - lag) as f64
            / v;
        assert!((r - (-1f64).exp()).abs() < 0.1, "r(τ) = {r}");
    }

    #[test]
    fn frames_drop_jitter_and_arrive_late_in_order() {
        let cfg = CameraRealism {
            drop_rate: 0.1,
            jitter_ms: 2.0,
            delivery_ms: 30.0,
            delivery_jitter_ms: 20.0,
            ..Default::default()
        };
        let mut t = FrameTiming::new(&cfg, 0);
        let n = 20_000;
        let fates: Vec<(f64, Fate)> = (0..n)
            .map(|i| {
                let stamp = f64::from(i) / 30.0;
                (stamp, t.fate(stamp))
            })
            .collect();
        let dropped = fates.iter().filter(|f| f.1.dropped).count() as f64 / f64::from(n);
        assert!((dropped - 0.1).abs() < 0.01, "{dropped}");
        let (mj, vj) = stats(&fates.iter().map(|f| f.1.start_s).collect::<Vec<_>>());
        assert!(
            mj.abs() < 1e-4 && (vj.sqrt() - 0.002).abs() < 1e-4,
            "{mj} {vj}"
        );
        let kept: Vec<f64> = fates
            .iter()
            .filter(|f| !f.1.dropped)
            .map(|f| f.0 + f.1.delivery_s)
            .collect();
        assert!(
            kept.windows(2).all(|w| w[1] >= w[0]),
            "delivered out of order"
        );
        let (md, _) = stats(
            &fates
                .iter()
                .filter(|f| !f.1.dropped)
                .map(|f| f.1.delivery_s)
                .collect::<Vec<_>>(),
        );
        // the mean delay, a little more for the clipping at 0 and the queue's order
        assert!(md > 0.030 && md < 0.036, "{md}");
    }
}
