//! How real the simulation is: the `[sim.camera]` and `[sim.plant]` sections of a rig file
//! (and of a `dualcam sim` scenario). Every effect is off by default, so a rig without the
//! sections simulates what it always did; `deploy/rigs/sim-real.toml` turns them on at levels
//! taken from real parts, and says where each figure comes from.
//!
//! ```toml
//! [sim.camera]
//! full-well-e = 6000        # electrons at a white pixel (0: the code-value noise of old)
//! read-noise-e = 12         # electrons, rms
//! exposure-ms = 8           # each row integrates this long: motion blur
//! readout-ms = 28           # first row to last: a rolling shutter (0: global)
//! vignetting = 0.3          # light lost at the image corner (cos⁴-like falloff)
//! lighting-gradient = 0.2   # light changes by this fraction from the left edge to the right
//! lighting-steps = [[10.0, 0.7], [20.0, 1.0]]   # at t s the light becomes this gain
//! auto-exposure = { time-constant-s = 0.5 }   # absent: locked (target-luma: the first frame's)
//! white-balance-drift = 0.02   # rms of the red/blue gains' slow wander (0: locked)
//! jitter-ms = 1.5           # rms of the exposure's true instant about its stamp
//! drop-rate = 0.01          # a frame is lost with this probability
//! delivery-ms = 30          # capture to delivery (a USB/V4L2 path), mean …
//! delivery-jitter-ms = 4    # … and rms
//! calibration-error = { focal = 0.005, centre-px = 2, k1 = 0.005, mount-mm = 2, mount-deg = 0.3 }
//! seed = 1
//!
//! [sim.plant]
//! motor-time-constant-s = 0.05      # first-order rotor lag (0: none)
//! wind = { mean = [0.5, 0.0, 0.0], intensity = 0.4, length-scale = 2.0 }
//! tether = { anchor = [-1.0, 0.0, 0.0], length = 2.5, density = 0.03 }
//! battery = { cells = 3, capacity-mah = 1300, resistance-ohm = 0.06, hover-current-a = 8.0 }
//! seed = 1
//! ```

use serde::Deserialize;

use crate::config::ConfigError;

/// The `[sim]` section: camera and plant realism.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct SimSection {
    pub camera: CameraRealism,
    pub plant: PlantRealism,
    pub imu: ImuRealism,
}

/// Rotor vibration as the IMU feels it: a sinusoid at the rotors' rate per axis, its
/// amplitude growing with the thrust.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Vibration {
    /// Accelerometer amplitude at hover thrust, m/s².
    pub accel: f64,
    /// Gyro amplitude at hover thrust, rad/s.
    pub gyro: f64,
    /// The rotors' rate at hover, Hz (it follows √(thrust/hover)).
    pub hz: f64,
}

/// The simulated MEMS IMU (`[sim.imu]`): every error off by default (a perfect IMU).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct ImuRealism {
    /// Samples per second (500 to 4000; the plant's dynamics step once a sample).
    pub rate_hz: f64,
    /// Gyro white noise density, rad/s/√Hz.
    pub gyro_noise: f64,
    /// Accelerometer white noise density, m/s²/√Hz.
    pub accel_noise: f64,
    /// Standard deviation of the gyro's bias at power-on, rad/s.
    pub gyro_bias: f64,
    /// Standard deviation of the accelerometer's bias at power-on, m/s².
    pub accel_bias: f64,
    /// Gyro bias random walk, rad/s/√s.
    pub gyro_bias_walk: f64,
    /// Accelerometer bias random walk, m/s²/√s.
    pub accel_bias_walk: f64,
    /// Standard deviation of each axis' scale-factor error (a fraction).
    pub scale_error: f64,
    pub vibration: Option<Vibration>,
    /// Seed of the noise and the biases.
    pub seed: u64,
}

impl Default for ImuRealism {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            gyro_noise: 0.0,
            accel_noise: 0.0,
            gyro_bias: 0.0,
            accel_bias: 0.0,
            gyro_bias_walk: 0.0,
            accel_bias_walk: 0.0,
            scale_error: 0.0,
            vibration: None,
            seed: 1,
        }
    }
}

impl ImuRealism {
    fn check(&self) -> Result<(), (String, String)> {
        let range = |key: &str, v: f64, lo: f64, hi: f64, unit: &str| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err((key.to_string(), format!("{v}: {lo} to {hi} {unit}")))
            }
        };
        range("rate-hz", self.rate_hz, 500.0, 4000.0, "Hz")?;
        range("gyro-noise", self.gyro_noise, 0.0, 1.0, "rad/s/√Hz")?;
        range("accel-noise", self.accel_noise, 0.0, 10.0, "m/s²/√Hz")?;
        range("gyro-bias", self.gyro_bias, 0.0, 1.0, "rad/s")?;
        range("accel-bias", self.accel_bias, 0.0, 5.0, "m/s²")?;
        range("gyro-bias-walk", self.gyro_bias_walk, 0.0, 0.1, "rad/s/√s")?;
        range("accel-bias-walk", self.accel_bias_walk, 0.0, 1.0, "m/s²/√s")?;
        range("scale-error", self.scale_error, 0.0, 0.2, "(a fraction)")?;
        if let Some(v) = self.vibration {
            range("vibration", v.accel, 0.0, 50.0, "m/s² (accel)")?;
            range("vibration", v.gyro, 0.0, 5.0, "rad/s (gyro)")?;
            range("vibration", v.hz, 1.0, 2000.0, "Hz (hz)")?;
        }
        Ok(())
    }
}

/// An automatic exposure: the gain follows the frame's mean luma toward a target.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct AutoExposure {
    /// Mean Y the loop aims at, code values (20–230); absent: the first frame's (the
    /// exposure was right for the scene when the camera was set up, and the loop holds it).
    #[serde(default)]
    pub target_luma: Option<f64>,
    /// How fast it gets there, s (the gain closes 63 % of its log error in this time).
    pub time_constant_s: f64,
}

/// How far the rig file's calibration is from the cameras the simulator really renders
/// (rms of each seeded error): a calibration is never exact, and the estimator only knows
/// the rig file.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct CalibrationError {
    /// Focal lengths, a fraction.
    pub focal: f64,
    /// Principal point, px per axis.
    pub centre_px: f64,
    /// Radial distortion k1.
    pub k1: f64,
    /// Each camera's mounting: position, mm per axis, and rotation, degrees per axis.
    pub mount_mm: f64,
    pub mount_deg: f64,
}

impl Default for CalibrationError {
    fn default() -> Self {
        Self {
            focal: 0.0,
            centre_px: 0.0,
            k1: 0.0,
            mount_mm: 0.0,
            mount_deg: 0.0,
        }
    }
}

impl CalibrationError {
    /// The cameras as they really are: `rig` with each error drawn from `seed`.
    pub fn true_rig(&self, rig: &crate::camera::Rig, seed: u64) -> crate::camera::Rig {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0xCA11_B4A7_E000_0000);
        let mut draw = |sd: f64| {
            Normal::new(0.0, sd.max(0.0))
                .map(|n| n.sample(&mut rng))
                .unwrap_or(0.0)
        };
        let mut out = rig.clone();
        for k in [&mut out.ground, &mut out.onboard] {
            let f = 1.0 + draw(self.focal);
            k.fx *= f;
            k.fy *= f;
            k.cx += draw(self.centre_px);
            k.cy += draw(self.centre_px);
            k.dist[0] += draw(self.k1);
        }
        for m in [&mut out.ground_in_world, &mut out.onboard_in_body] {
            let turn = nalgebra::Rotation3::new(nalgebra::Vector3::new(
                draw(self.mount_deg.to_radians()),
                draw(self.mount_deg.to_radians()),
                draw(self.mount_deg.to_radians()),
            ));
            m.rotation = turn.into_inner() * m.rotation;
            m.translation += nalgebra::Vector3::new(
                draw(self.mount_mm * 1e-3),
                draw(self.mount_mm * 1e-3),
                draw(self.mount_mm * 1e-3),
            );
        }
        out
    }

    fn check(&self) -> Result<(), (String, String)> {
        let ok = |v: f64, hi: f64| v.is_finite() && (0.0..=hi).contains(&v);
        if !(ok(self.focal, 0.2)
            && ok(self.centre_px, 50.0)
            && ok(self.k1, 0.5)
            && ok(self.mount_mm, 100.0)
            && ok(self.mount_deg, 20.0))
        {
            return Err((
                "calibration-error".into(),
                format!(
                    "{self:?}: rms errors, none negative (focal ≤ 0.2, centre-px ≤ 50, k1 ≤ 0.5, mount-mm ≤ 100, mount-deg ≤ 20)"
                ),
            ));
        }
        Ok(())
    }
}

/// The simulated camera's imperfections (`[sim.camera]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct CameraRealism {
    /// Electrons a pixel holds at white; 0 keeps the old code-value noise model.
    pub full_well_e: f64,
    /// Read noise, electrons rms.
    pub read_noise_e: f64,
    /// Exposure time of a row, ms (0: an instant).
    pub exposure_ms: f64,
    /// Time from the first row's exposure start to the last row's, ms (0: global shutter).
    pub readout_ms: f64,
    /// Fraction of the light lost at the image corner.
    pub vignetting: f64,
    /// Fractional change of the light from the left edge to the right.
    pub lighting_gradient: f64,
    /// `[t_s, gain]` pairs: from t s on, the light is this gain (ascending times).
    pub lighting_steps: Vec<[f64; 2]>,
    /// An automatic exposure (absent: locked).
    pub auto_exposure: Option<AutoExposure>,
    /// Rms of the red and blue gains' slow wander (an auto white balance hunting).
    pub white_balance_drift: f64,
    /// Rms of the exposure's true instant about the frame's stamp, ms.
    pub jitter_ms: f64,
    /// Probability that a frame is lost.
    pub drop_rate: f64,
    /// Capture-to-delivery delay, ms: mean and rms.
    pub delivery_ms: f64,
    pub delivery_jitter_ms: f64,
    /// The rig file's calibration against the true cameras.
    pub calibration_error: Option<CalibrationError>,
    /// Seed of every random effect.
    pub seed: u64,
}

impl Default for CameraRealism {
    fn default() -> Self {
        Self {
            full_well_e: 0.0,
            read_noise_e: 0.0,
            exposure_ms: 0.0,
            readout_ms: 0.0,
            vignetting: 0.0,
            lighting_gradient: 0.0,
            lighting_steps: Vec::new(),
            auto_exposure: None,
            white_balance_drift: 0.0,
            jitter_ms: 0.0,
            drop_rate: 0.0,
            delivery_ms: 0.0,
            delivery_jitter_ms: 0.0,
            calibration_error: None,
            seed: 1,
        }
    }
}

impl CameraRealism {
    /// True when any effect on the image's light is on (the photometric pass runs).
    pub fn photometric(&self) -> bool {
        self.full_well_e > 0.0
            || self.vignetting > 0.0
            || self.lighting_gradient != 0.0
            || !self.lighting_steps.is_empty()
            || self.auto_exposure.is_some()
            || self.white_balance_drift > 0.0
    }

    /// True when the image depends on the motion during the frame.
    pub fn temporal(&self) -> bool {
        self.exposure_ms > 0.0 || self.readout_ms > 0.0
    }

    /// True when nothing is on: the frames are what they were before this section existed.
    pub fn is_off(&self) -> bool {
        !self.photometric()
            && !self.temporal()
            && self.jitter_ms == 0.0
            && self.drop_rate == 0.0
            && self.delivery_ms == 0.0
            && self.delivery_jitter_ms == 0.0
            && self.calibration_error.is_none()
    }

    /// The light's gain at `t` s from the steps (1 before the first).
    pub fn lighting_at(&self, t: f64) -> f64 {
        self.lighting_steps
            .iter()
            .take_while(|s| s[0] <= t)
            .last()
            .map_or(1.0, |s| s[1])
    }

    fn check(&self) -> Result<(), (String, String)> {
        let range = |key: &str, v: f64, lo: f64, hi: f64, what: &str| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err((key.to_string(), format!("{v}: {what} ({lo} to {hi})")))
            }
        };
        range(
            "full-well-e",
            self.full_well_e,
            0.0,
            1e6,
            "electrons at white",
        )?;
        range("read-noise-e", self.read_noise_e, 0.0, 1e4, "electrons rms")?;
        if self.read_noise_e > 0.0 && self.full_well_e == 0.0 {
            return Err((
                "read-noise-e".into(),
                "read noise is in electrons: give full-well-e too".into(),
            ));
        }
        range("exposure-ms", self.exposure_ms, 0.0, 1000.0, "ms")?;
        range("readout-ms", self.readout_ms, 0.0, 1000.0, "ms")?;
        range(
            "vignetting",
            self.vignetting,
            0.0,
            0.95,
            "a fraction of the light",
        )?;
        range(
            "lighting-gradient",
            self.lighting_gradient,
            -0.95,
            0.95,
            "a fraction of the light",
        )?;
        let mut last = f64::NEG_INFINITY;
        for s in &self.lighting_steps {
            range("lighting-steps", s[0], 0.0, 1e6, "a time in s")?;
            range("lighting-steps", s[1], 0.05, 4.0, "a gain")?;
            if s[0] <= last {
                return Err((
                    "lighting-steps".into(),
                    format!(
                        "{:?}: list the steps in ascending time",
                        self.lighting_steps
                    ),
                ));
            }
            last = s[0];
        }
        if let Some(ae) = self.auto_exposure {
            if let Some(t) = ae.target_luma {
                range(
                    "auto-exposure",
                    t,
                    20.0,
                    230.0,
                    "target-luma, a Y code value",
                )?;
            }
            range(
                "auto-exposure",
                ae.time_constant_s,
                0.01,
                60.0,
                "time-constant-s, s",
            )?;
        }
        range(
            "white-balance-drift",
            self.white_balance_drift,
            0.0,
            0.5,
            "a fraction of the gain",
        )?;
        range("jitter-ms", self.jitter_ms, 0.0, 100.0, "ms rms")?;
        range("drop-rate", self.drop_rate, 0.0, 0.9, "a probability")?;
        range("delivery-ms", self.delivery_ms, 0.0, 1000.0, "ms")?;
        range(
            "delivery-jitter-ms",
            self.delivery_jitter_ms,
            0.0,
            500.0,
            "ms rms",
        )?;
        if let Some(c) = self.calibration_error {
            c.check()?;
        }
        Ok(())
    }
}

/// Wind: a steady part plus Dryden gusts (see `dualcam_plant::disturb`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Wind {
    /// Steady wind in W, m/s.
    pub mean: [f64; 3],
    /// Rms of the gusts on each axis, m/s.
    pub intensity: f64,
    /// Turbulence length scale, m.
    pub length_scale: f64,
}

/// A tether from an anchor on the floor to the vehicle (a power cable, as in the paper's
/// flights).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Tether {
    /// Where the cable leaves the floor, W, m (z is the floor's height).
    pub anchor: [f64; 3],
    /// Cable length, m.
    pub length: f64,
    /// Linear density, kg/m.
    pub density: f64,
    /// Pull per metre of stretch once the cable is taut, N/m.
    #[serde(default = "default_stiffness")]
    pub stiffness: f64,
}

fn default_stiffness() -> f64 {
    200.0
}

/// A battery whose voltage sags with the current drawn and the charge spent.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Battery {
    /// Lithium-polymer cells in series (4.2 V full, 3.5 V empty each).
    pub cells: u32,
    /// Capacity, mAh.
    pub capacity_mah: f64,
    /// Internal resistance of the pack, Ω.
    pub resistance_ohm: f64,
    /// Current drawn in hover, A (the current scales with thrust^1.5).
    pub hover_current_a: f64,
    /// Charge at the start, 0–1.
    #[serde(default = "default_charge")]
    pub charge: f64,
}

fn default_charge() -> f64 {
    1.0
}

/// The simulated plant's imperfections (`[sim.plant]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct PlantRealism {
    /// First-order time constant of the rotors' thrust, s (0: instant).
    pub motor_time_constant_s: f64,
    pub wind: Option<Wind>,
    pub tether: Option<Tether>,
    pub battery: Option<Battery>,
    /// Seed of the gusts.
    pub seed: u64,
}

impl Default for PlantRealism {
    fn default() -> Self {
        Self {
            motor_time_constant_s: 0.0,
            wind: None,
            tether: None,
            battery: None,
            seed: 1,
        }
    }
}

impl PlantRealism {
    /// True when nothing is on.
    pub fn is_off(&self) -> bool {
        self.motor_time_constant_s == 0.0
            && self.wind.is_none()
            && self.tether.is_none()
            && self.battery.is_none()
    }

    fn check(&self) -> Result<(), (String, String)> {
        let bad = |key: &str, msg: String| Err((key.to_string(), msg));
        let t = self.motor_time_constant_s;
        if !(t.is_finite() && (0.0..=2.0).contains(&t)) {
            return bad("motor-time-constant-s", format!("{t}: 0 to 2 s"));
        }
        if let Some(w) = self.wind {
            if w.mean.iter().any(|v| !v.is_finite() || v.abs() > 30.0) {
                return bad("wind", format!("mean {:?}: finite m/s within 30", w.mean));
            }
            if !(w.intensity.is_finite() && (0.0..=10.0).contains(&w.intensity)) {
                return bad("wind", format!("intensity {}: 0 to 10 m/s", w.intensity));
            }
            if !(w.length_scale.is_finite() && (0.1..=1000.0).contains(&w.length_scale)) {
                return bad(
                    "wind",
                    format!("length-scale {}: 0.1 to 1000 m", w.length_scale),
                );
            }
        }
        if let Some(c) = self.tether {
            if c.anchor.iter().any(|v| !v.is_finite() || v.abs() > 1000.0) {
                return bad("tether", format!("anchor {:?}: finite metres", c.anchor));
            }
            if !(c.length.is_finite() && (0.1..=100.0).contains(&c.length)) {
                return bad("tether", format!("length {}: 0.1 to 100 m", c.length));
            }
            if !(c.density.is_finite() && (0.0..=1.0).contains(&c.density)) {
                return bad("tether", format!("density {}: 0 to 1 kg/m", c.density));
            }
            if !(c.stiffness.is_finite() && (1.0..=1e6).contains(&c.stiffness)) {
                return bad("tether", format!("stiffness {}: 1 to 1e6 N/m", c.stiffness));
            }
        }
        if let Some(b) = self.battery {
            if !(1..=12).contains(&b.cells) {
                return bad("battery", format!("cells {}: 1 to 12", b.cells));
            }
            if !(b.capacity_mah.is_finite() && (10.0..=1e5).contains(&b.capacity_mah)) {
                return bad(
                    "battery",
                    format!("capacity-mah {}: 10 to 100000", b.capacity_mah),
                );
            }
            if !(b.resistance_ohm.is_finite() && (0.0..=2.0).contains(&b.resistance_ohm)) {
                return bad(
                    "battery",
                    format!("resistance-ohm {}: 0 to 2 Ω", b.resistance_ohm),
                );
            }
            if !(b.hover_current_a.is_finite() && (0.0..=500.0).contains(&b.hover_current_a)) {
                return bad(
                    "battery",
                    format!("hover-current-a {}: 0 to 500 A", b.hover_current_a),
                );
            }
            if !(b.charge.is_finite() && (0.0..=1.0).contains(&b.charge)) {
                return bad("battery", format!("charge {}: 0 to 1", b.charge));
            }
        }
        Ok(())
    }
}

impl SimSection {
    /// Checks the values; errors name `prefix.camera.KEY` or `prefix.plant.KEY` at its line.
    pub fn check(&self, prefix: &str, text: &str, file: &str) -> Result<(), ConfigError> {
        let at = |section: &str, (key, msg): (String, String)| {
            let path = if prefix.is_empty() {
                format!("{section}.{key}")
            } else {
                format!("{prefix}.{section}.{key}")
            };
            ConfigError::at(file, text, &path, msg)
        };
        self.camera.check().map_err(|e| at("camera", e))?;
        self.imu.check().map_err(|e| at("imu", e))?;
        self.plant.check().map_err(|e| at("plant", e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SimSection, ConfigError> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct F {
            #[serde(default)]
            sim: SimSection,
        }
        let f: F = crate::config::parse(text, "t.toml")?;
        f.sim.check("sim", text, "t.toml")?;
        Ok(f.sim)
    }

    #[test]
    fn absent_sections_leave_every_effect_off() {
        let s = parse("").unwrap();
        assert!(s.camera.is_off() && s.plant.is_off());
        assert_eq!(s.camera.lighting_at(100.0), 1.0);
    }

    #[test]
    fn a_bad_value_names_its_key_and_line() {
        let e = parse("[sim.camera]\nexposure-ms = 8\ndrop-rate = 1.5\n").unwrap_err();
        assert_eq!(e.key, "sim.camera.drop-rate");
        assert_eq!(e.line, 3);
        assert!(e.message.contains("probability"), "{e}");
        let e = parse("[sim.camera]\nread-noise-e = 5\n").unwrap_err();
        assert!(e.message.contains("full-well-e"), "{e}");
        let e = parse("[sim.plant]\ntether = { anchor = [0, 0, 0], length = 0, density = 0.1 }\n")
            .unwrap_err();
        assert_eq!(e.key, "sim.plant.tether");
        let e = parse("[sim.camera]\nlighting-steps = [[5, 1.0], [2, 0.5]]\n").unwrap_err();
        assert!(e.message.contains("ascending"), "{e}");
        let e = parse("[sim.camera]\nshutter = 3\n").unwrap_err();
        assert!(e.to_string().contains("shutter"), "{e}");
    }

    #[test]
    fn calibration_errors_have_their_rms_and_their_seed() {
        let e = CalibrationError {
            focal: 0.01,
            centre_px: 2.0,
            k1: 0.0,
            mount_mm: 3.0,
            mount_deg: 0.5,
        };
        let rig = crate::camera::Rig::default();
        let n = 2000;
        let (mut f2, mut c2, mut m2, mut a2) = (0.0, 0.0, 0.0, 0.0);
        for seed in 0..n {
            let t = e.true_rig(&rig, seed);
            f2 += (t.ground.fx / rig.ground.fx - 1.0).powi(2);
            c2 += (t.ground.cx - rig.ground.cx).powi(2);
            m2 += (t.onboard_in_body.translation - rig.onboard_in_body.translation).norm_squared();
            let r = t.ground_in_world.rotation * rig.ground_in_world.rotation.transpose();
            a2 += nalgebra::Rotation3::from_matrix_unchecked(r)
                .angle()
                .powi(2);
        }
        let rms = |s: f64, k: f64| (s / (n as f64 * k)).sqrt();
        assert!((rms(f2, 1.0) - 0.01).abs() < 0.001);
        assert!((rms(c2, 1.0) - 2.0).abs() < 0.2);
        assert!((rms(m2, 3.0) - 0.003).abs() < 0.0003);
        assert!((rms(a2, 3.0) - 0.5f64.to_radians()).abs() < 0.05f64.to_radians());
        assert_eq!(e.true_rig(&rig, 5), e.true_rig(&rig, 5));
        assert_ne!(e.true_rig(&rig, 5), e.true_rig(&rig, 6));
        // no error: the rig itself
        assert_eq!(CalibrationError::default().true_rig(&rig, 5), rig);
    }

    #[test]
    fn lighting_steps_hold_from_their_time_on() {
        let s = parse("[sim.camera]\nlighting-steps = [[2.0, 0.5], [4.0, 1.5]]\n").unwrap();
        assert_eq!(s.camera.lighting_at(1.99), 1.0);
        assert_eq!(s.camera.lighting_at(2.0), 0.5);
        assert_eq!(s.camera.lighting_at(3.0), 0.5);
        assert_eq!(s.camera.lighting_at(10.0), 1.5);
        assert!(s.camera.photometric() && !s.camera.is_off());
    }

    #[test]
    fn the_imu_section_is_checked_and_absent_is_a_perfect_imu() {
        let s = parse("").unwrap();
        assert_eq!(s.imu, ImuRealism::default());
        assert_eq!(s.imu.gyro_noise, 0.0);
        let s = parse(
            "[sim.imu]\ngyro-noise = 9e-5\nvibration = { accel = 1.5, gyro = 0.03, hz = 160 }\n",
        )
        .unwrap();
        assert_eq!(s.imu.vibration.unwrap().hz, 160.0);
        for (text, key) in [
            ("[sim.imu]\nrate-hz = 100\n", "sim.imu.rate-hz"),
            ("[sim.imu]\naccel-bias = -1\n", "sim.imu.accel-bias"),
            (
                "[sim.imu]\nvibration = { accel = 1.0, gyro = 0.0, hz = 0.0 }\n",
                "sim.imu.vibration",
            ),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains("t.toml:2"), "{e}");
        }
        assert!(
            parse("[sim.imu]\ngyro_noise = 1\n").is_err(),
            "a mistyped key is refused"
        );
    }
}
