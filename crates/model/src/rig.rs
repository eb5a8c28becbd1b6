//! The rig file: the cameras, their mounting, the blobs and the vehicle of one set, in TOML.
//!
//! ```toml
//! [vehicle]                      # optional; the paper's parameters by default
//! mass = 0.56                    # any key of QuadParams, kebab-case
//!
//! [ground-camera]                # A1: its pose in W
//! width = 640                    # px
//! height = 480
//! pixel-format = "yuyv"          # the frames' format (YUYV 4:2:2, the only one)
//! hfov-deg = 48.8                # a pinhole of this field of view, centred …
//! # fx = 705.1  fy = 705.1  cx = 319.5  cy = 239.5   # … or the calibrated intrinsics
//! distortion = [-0.04, 0.01, 0.0, 0.0, 0.0]          # k1 k2 p1 p2 k3 (OpenCV)
//! position = [0.0, 0.0, 0.0]     # optical centre in W, m
//! rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]       # camera axes into W, rows …
//! # look-at = [0.41, 0.41, 1.42] # … or a point it looks at (its x axis near x_W)
//!
//! [ground-camera.head]           # optional: the camera is on a pan/tilt head, and the
//! model = "evi-d30"              # pose above is its home (see `crate::head`); travel
//! # pan-limit-deg = 100          # either side of home, at most the head's own
//! # tilt-limit-deg = 25
//!
//! [onboard-camera]               # A2: its mounting in B (same keys)
//! position = [0.0, 0.0, -0.04]
//! rotation = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
//!
//! [stereo-camera]                # optional: a second ground camera (the stereo method);
//! position = [0.6, 0.0, 0.0]     # the ground camera's intrinsics, only its mounting here
//! rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
//!
//! [blobs]
//! radius = 0.025                 # m
//! [[blobs.blob]]
//! number = 1                     # the paper's role: 1 around the on-board lens, 2 around
//! class = "red"                  # the ground camera's, 3–6 under the arms; `class` is the
//! on = "body"                    # colour table's class name (blobs are matched by it)
//! position = [0.0, 0.0, -0.04]   # in B for `body`, in W for `ground`
//! rgb = [215, 35, 35]            # what the simulated cameras paint
//!
//! [rover]                        # optional: the ground camera rides a robot (see
//! camera-height = 0.30           # `crate::rover`); W above is then its frame R
//!
//! [sim.camera]                   # optional: the simulated camera's imperfections, and
//! exposure-ms = 8                # [sim.plant] the plant's (see `crate::realism`)
//! ```
//!
//! [`load`] checks the file whole: unknown keys, old spellings, impossible geometry (a
//! rotation that is not one, a camera that faces away from the other side, a principal point
//! outside the image), and a layout the two-camera methods cannot use (blob 1 away from the
//! on-board lens, blob 2 away from the ground camera's, a role given twice). Each error
//! names the file, the line and the key. `deploy/rigs/sim.toml` is the simulated rig, the
//! defaults of [`Rig::default`] to the bit.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

use crate::camera::{BlobSpec, Intrinsics, Layout, Rgb, Rig, Rigid};
use crate::config::{self, ConfigError};
use crate::realism::SimSection;
use crate::vehicle::QuadParams;

/// A rig, checked: the cameras and blobs, and the vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct RigFile {
    /// The cameras, their mounting and the blobs.
    pub rig: Rig,
    /// The vehicle.
    pub vehicle: QuadParams,
    /// How real the simulation of this rig is (`[sim.camera]`, `[sim.plant]`; all off when
    /// absent).
    pub sim: SimSection,
    /// The ground robot that carries the ground camera (`[rover]`), if it rides one.
    pub rover: Option<crate::rover::RoverSpec>,
    /// Where it came from (for messages).
    pub source: String,
}

impl Default for RigFile {
    /// The simulated rig (what `deploy/rigs/sim.toml` holds).
    fn default() -> Self {
        Self {
            rig: Rig::default(),
            vehicle: QuadParams::PAPER,
            sim: SimSection::default(),
            rover: None,
            source: "the built-in simulated rig".into(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct File {
    #[serde(default)]
    vehicle: QuadParams,
    ground_camera: CameraSection,
    onboard_camera: CameraSection,
    stereo_camera: Option<Mount>,
    blobs: BlobsSection,
    #[serde(default)]
    sim: SimSection,
    rover: Option<crate::rover::RoverSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct CameraSection {
    width: u32,
    height: u32,
    pixel_format: String,
    hfov_deg: Option<f64>,
    fx: Option<f64>,
    fy: Option<f64>,
    cx: Option<f64>,
    cy: Option<f64>,
    #[serde(default)]
    distortion: [f64; 5],
    position: [f64; 3],
    rotation: Option<[[f64; 3]; 3]>,
    look_at: Option<[f64; 3]>,
    head: Option<HeadSection>,
}

/// `[ground-camera.head]`: the camera is on a pan/tilt head; its pose above is at home.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct HeadSection {
    /// Only the Sony EVI-D30 (VISCA) is driven today.
    model: String,
    pan_limit_deg: Option<f64>,
    tilt_limit_deg: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct Mount {
    position: [f64; 3],
    rotation: Option<[[f64; 3]; 3]>,
    look_at: Option<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct BlobsSection {
    radius: f64,
    blob: Vec<BlobEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
struct BlobEntry {
    number: u8,
    class: String,
    on: Side,
    position: [f64; 3],
    normal: Option<[f64; 3]>,
    rgb: [u8; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
enum Side {
    Body,
    Ground,
}

/// Reads and checks a rig file.
pub fn load(path: &Path) -> Result<RigFile, ConfigError> {
    let (file, text): (File, String) = config::load(path)?;
    check(file, &text, &path.display().to_string())
}

/// Parses and checks a rig text; `name` names it in errors.
pub fn parse(text: &str, name: &str) -> Result<RigFile, ConfigError> {
    check(config::parse(text, name)?, text, name)
}

/// A clap value parser for `--rig FILE`.
pub fn parse_arg(s: &str) -> Result<RigFile, String> {
    let path = Path::new(s);
    if !path.exists() {
        return Err(format!(
            "rig file {s} does not exist: for your own rig, copy deploy/rigs/sim.toml to {s} and calibrate its cameras into it (`dualcam calibrate intrinsics … --rig {s}`; docs/hardware.md: Real cameras)"
        ));
    }
    load(path).map_err(|e| e.to_string())
}

/// `--rig FILE`, shared by every service and command that needs geometry. Without it, the
/// built-in simulated rig (`deploy/rigs/sim.toml`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct RigArg {
    /// The rig file (TOML: cameras, mounting, blobs, vehicle; see deploy/rigs/sim.toml),
    /// read and checked as it is parsed. Default: the simulated rig.
    #[arg(long = "rig", env = "DUALCAM_RIG", value_parser = parse_arg)]
    pub rig: Option<RigFile>,
}

impl RigArg {
    /// The rig given, or the simulated one.
    pub fn get(&self) -> RigFile {
        self.rig.clone().unwrap_or_default()
    }

    /// The rig given has a `[rover]`: a robot carries the ground camera.
    pub fn has_rover(&self) -> bool {
        self.rig.as_ref().is_some_and(|r| r.rover.is_some())
    }
}

/// A point a camera looks at: the frame whose z axis aims at it and whose x axis is as near
/// the parent's x as the aim allows.
pub fn looking_at(position: Vector3<f64>, target: Vector3<f64>) -> Option<Rigid> {
    let d = target - position;
    if d.norm().is_nan() || d.norm() <= 1e-9 {
        return None;
    }
    let aim = d.normalize();
    let x = Vector3::x() - aim * aim.x;
    if x.norm() < 1e-9 {
        return None;
    }
    let x = x.normalize();
    let y = aim.cross(&x);
    Some(Rigid {
        rotation: Matrix3::from_columns(&[x, y, aim]),
        translation: position,
    })
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn mount(m: &Mount, section: &str, text: &str, name: &str) -> Result<Rigid, ConfigError> {
    let err =
        |key: &str, msg: String| ConfigError::at(name, text, &format!("{section}.{key}"), msg);
    if !finite(&m.position) || m.position.iter().any(|p| p.abs() > 1000.0) {
        return Err(err("position", "give finite metres within 1000".into()));
    }
    let position = Vector3::from(m.position);
    match (m.rotation, m.look_at) {
        (Some(_), Some(_)) => Err(err(
            "look-at",
            "give `rotation` or `look-at`, not both".into(),
        )),
        (None, None) => Err(err(
            "rotation",
            "give the camera's orientation: `rotation` (its axes into the parent frame, as rows) or `look-at` (a point it looks at)".into(),
        )),
        (Some(r), None) => {
            let m = Matrix3::from_row_slice(&r.concat());
            if !finite(m.as_slice()) {
                return Err(err("rotation", "the numbers must be finite".into()));
            }
            let off = (m.transpose() * m - Matrix3::identity()).abs().max();
            if off > 1e-6 || (m.determinant() - 1.0).abs() > 1e-6 {
                return Err(err(
                    "rotation",
                    format!(
                        "not a rotation (orthonormal rows, determinant +1): RᵀR is off the identity by {off:.2e}, det = {:.4}",
                        m.determinant()
                    ),
                ));
            }
            Ok(Rigid {
                rotation: m,
                translation: position,
            })
        }
        (None, Some(t)) => {
            if !finite(&t) {
                return Err(err("look-at", "the numbers must be finite".into()));
            }
            looking_at(position, Vector3::from(t)).ok_or_else(|| {
                err(
                    "look-at",
                    "the point must be away from the camera and not straight along its parent's x axis".into(),
                )
            })
        }
    }
}

fn intrinsics(
    c: &CameraSection,
    section: &str,
    text: &str,
    name: &str,
) -> Result<Intrinsics, ConfigError> {
    let err =
        |key: &str, msg: String| ConfigError::at(name, text, &format!("{section}.{key}"), msg);
    if !c.pixel_format.eq_ignore_ascii_case("yuyv") {
        return Err(err(
            "pixel-format",
            format!(
                "{:?}: the frames are YUYV 4:2:2; write \"yuyv\"",
                c.pixel_format
            ),
        ));
    }
    let max = (dualcam_ipc::FRAME_WIDTH, dualcam_ipc::FRAME_HEIGHT);
    if !(16..=max.0).contains(&c.width) || !c.width.is_multiple_of(2) {
        return Err(err(
            "width",
            format!(
                "{}: an even number of px from 16 to {} (YUYV pairs pixels)",
                c.width, max.0
            ),
        ));
    }
    if !(16..=max.1).contains(&c.height) {
        return Err(err("height", format!("{}: 16 to {} px", c.height, max.1)));
    }
    let mut k = match (c.hfov_deg, c.fx, c.fy) {
        (Some(h), None, None) => {
            if !(h.is_finite() && h > 1.0 && h < 170.0) {
                return Err(err(
                    "hfov-deg",
                    format!("{h}: a field of view from 1 to 170 degrees"),
                ));
            }
            Intrinsics::pinhole(c.width, c.height, h)
        }
        (None, Some(fx), Some(fy)) => {
            for (key, f) in [("fx", fx), ("fy", fy)] {
                if !(f.is_finite() && f > 1.0 && f < 100_000.0) {
                    return Err(err(key, format!("{f}: a focal length in px, 1 to 100000")));
                }
            }
            Intrinsics {
                fx,
                fy,
                ..Intrinsics::pinhole(c.width, c.height, 60.0)
            }
        }
        (Some(_), _, _) => {
            return Err(err(
                "hfov-deg",
                "give `hfov-deg` or `fx` and `fy`, not both".into(),
            ));
        }
        _ => {
            return Err(err(
                "fx",
                "give the focal lengths `fx` and `fy` (px), or `hfov-deg`".into(),
            ));
        }
    };
    if let Some(cx) = c.cx {
        if !(cx.is_finite() && (0.0..f64::from(c.width)).contains(&cx)) {
            return Err(err(
                "cx",
                format!(
                    "{cx}: the principal point must be inside the image (0 to {})",
                    c.width
                ),
            ));
        }
        k.cx = cx;
    }
    if let Some(cy) = c.cy {
        if !(cy.is_finite() && (0.0..f64::from(c.height)).contains(&cy)) {
            return Err(err(
                "cy",
                format!(
                    "{cy}: the principal point must be inside the image (0 to {})",
                    c.height
                ),
            ));
        }
        k.cy = cy;
    }
    if !finite(&c.distortion) || c.distortion.iter().any(|d| d.abs() > 10.0) {
        return Err(err(
            "distortion",
            "k1 k2 p1 p2 k3: finite, each within ±10".into(),
        ));
    }
    k.dist = c.distortion;
    Ok(k)
}

fn check(f: File, text: &str, name: &str) -> Result<RigFile, ConfigError> {
    let at = |key: &str, msg: String| ConfigError::at(name, text, key, msg);
    let v = f.vehicle;
    for (key, x) in [
        ("mass", v.mass),
        ("arm", v.arm),
        ("ix", v.ix),
        ("iy", v.iy),
        ("iz", v.iz),
        ("c", v.c),
        ("g", v.g),
        ("fmax", v.fmax),
    ] {
        if !(x.is_finite() && x > 0.0 && x < 1e4) {
            return Err(at(
                &format!("vehicle.{key}"),
                format!("{x}: a positive number"),
            ));
        }
    }
    if !finite(&v.drag) || v.drag.iter().any(|d| *d < 0.0) {
        return Err(at(
            "vehicle.drag",
            "three finite coefficients, none negative".into(),
        ));
    }
    if 4.0 * v.fmax <= v.mass * v.g {
        return Err(at(
            "vehicle.fmax",
            format!(
                "four rotors of {} N cannot lift {} kg: fmax must exceed m·g/4 = {:.2} N",
                v.fmax,
                v.mass,
                v.mass * v.g / 4.0
            ),
        ));
    }
    let ground = intrinsics(&f.ground_camera, "ground-camera", text, name)?;
    let onboard = intrinsics(&f.onboard_camera, "onboard-camera", text, name)?;
    let mount_of = |c: &CameraSection| Mount {
        position: c.position,
        rotation: c.rotation,
        look_at: c.look_at,
    };
    let ground_in_world = mount(&mount_of(&f.ground_camera), "ground-camera", text, name)?;
    if f.onboard_camera.head.is_some() {
        return Err(at(
            "onboard-camera.head",
            "only the ground camera can be on a pan/tilt head; remove [onboard-camera.head]".into(),
        ));
    }
    let head = f
        .ground_camera
        .head
        .as_ref()
        .map(|h| head_mount(h, &at))
        .transpose()?;
    let onboard_in_body = mount(&mount_of(&f.onboard_camera), "onboard-camera", text, name)?;
    // the cameras see each other: the ground camera looks up into the flight volume, the
    // on-board camera down
    let up = ground_in_world.rotation.column(2).z;
    if up <= 0.05 {
        return Err(at(
            "ground-camera.rotation",
            format!(
                "the ground camera's optical axis points {up:.2} up (z in W): it would not see the vehicle above it; its axis (the rotation's third column) must point up"
            ),
        ));
    }
    let down = onboard_in_body.rotation.column(2).z;
    if down >= -0.05 {
        return Err(at(
            "onboard-camera.rotation",
            format!(
                "the on-board camera's optical axis points {:.2} down (z in B): it would not see the ground camera; its axis must point down",
                -down
            ),
        ));
    }
    let stereo_in_world = f
        .stereo_camera
        .as_ref()
        .map(|m| mount(m, "stereo-camera", text, name))
        .transpose()?;
    if let Some(s) = stereo_in_world {
        if (s.translation - ground_in_world.translation).norm() < 0.01 {
            return Err(at(
                "stereo-camera.position",
                "the second ground camera must be at least 1 cm from the first (a baseline)".into(),
            ));
        }
        if s.rotation.column(2).z <= 0.05 {
            return Err(at(
                "stereo-camera.rotation",
                "the second ground camera must look up, like the first".into(),
            ));
        }
    }
    let layout = layout(&f.blobs, text, name)?;
    // the two-camera method's geometry: blob 1's centroid is the on-board camera's optical
    // centre, blob 2's the ground camera's
    let b1 = layout.body_point(1).unwrap_or_default();
    if (b1 - onboard_in_body.translation).norm() > 0.005 {
        return Err(at(
            "onboard-camera.position",
            format!(
                "blob 1 is at {:?} in B but the on-board camera at {:?}: blob 1 must ring the on-board lens (within 5 mm) for the two-camera methods",
                b1.as_slice(),
                onboard_in_body.translation.as_slice()
            ),
        ));
    }
    let b2 = layout.blob(2).map(|b| b.centre).unwrap_or_default();
    if (b2 - ground_in_world.translation).norm() > 0.005 {
        return Err(at(
            "ground-camera.position",
            format!(
                "blob 2 is at {:?} in W but the ground camera at {:?}: blob 2 must ring the ground camera's lens (within 5 mm)",
                b2.as_slice(),
                ground_in_world.translation.as_slice()
            ),
        ));
    }
    f.sim.check("sim", text, name)?;
    if let Some(r) = &f.rover {
        r.check("rover", text, name)?;
    }
    Ok(RigFile {
        rig: Rig {
            ground,
            onboard,
            ground_in_world,
            onboard_in_body,
            layout,
            stereo_in_world,
            head,
        },
        vehicle: v,
        sim: f.sim,
        rover: f.rover,
        source: name.into(),
    })
}

fn head_mount(
    h: &HeadSection,
    at: &dyn Fn(&str, String) -> ConfigError,
) -> Result<crate::head::HeadMount, ConfigError> {
    if h.model != "evi-d30" {
        return Err(at(
            "ground-camera.head.model",
            format!(
                "unknown head {:?}: the one driven is \"evi-d30\" (Sony VISCA)",
                h.model
            ),
        ));
    }
    let d = crate::head::HeadMount::EVI_D30;
    let limit = |v: Option<f64>, max: f64, key: &str| match v {
        None => Ok(max),
        Some(x) if x.is_finite() && x > 0.0 && x <= max => Ok(x),
        Some(x) => Err(at(
            &format!("ground-camera.head.{key}"),
            format!("{x}: give degrees in (0, {max}], the head's own travel"),
        )),
    };
    Ok(crate::head::HeadMount {
        pan_limit_deg: limit(h.pan_limit_deg, d.pan_limit_deg, "pan-limit-deg")?,
        tilt_limit_deg: limit(h.tilt_limit_deg, d.tilt_limit_deg, "tilt-limit-deg")?,
    })
}

fn layout(b: &BlobsSection, text: &str, name: &str) -> Result<Layout, ConfigError> {
    let at = |key: &str, msg: String| ConfigError::at(name, text, key, msg);
    if !(b.radius.is_finite() && b.radius > 0.001 && b.radius <= 0.5) {
        return Err(at(
            "blobs.radius",
            format!("{}: a radius from 1 mm to 0.5 m", b.radius),
        ));
    }
    let mut blobs: Vec<BlobSpec> = Vec::new();
    for (i, e) in b.blob.iter().enumerate() {
        let key = |k: &str| format!("blobs.blob[{i}].{k}");
        if !(1..=6).contains(&e.number) {
            return Err(at(
                &key("number"),
                format!("{}: blob roles are 1 to 6 (the paper's numbers)", e.number),
            ));
        }
        if blobs.iter().any(|o| o.number == e.number) {
            return Err(at(
                &key("number"),
                format!("blob {} is given twice", e.number),
            ));
        }
        let ok_name = !e.class.is_empty()
            && e.class.len() <= 31
            && e.class
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok_name {
            return Err(at(
                &key("class"),
                format!(
                    "{:?}: a colour class name (letters, digits, - or _, up to 31)",
                    e.class
                ),
            ));
        }
        if blobs.iter().any(|o| o.name == e.class) {
            return Err(at(
                &key("class"),
                format!(
                    "class {:?} is given to two blobs: the tracker tells blobs apart by their colour class",
                    e.class
                ),
            ));
        }
        let want = if e.number == 2 {
            Side::Ground
        } else {
            Side::Body
        };
        if e.on != want {
            return Err(at(
                &key("on"),
                format!(
                    "blob {} is on the {}: blob 2 rings the ground camera's lens, every other blob is on the vehicle",
                    e.number,
                    if want == Side::Body { "body" } else { "ground" }
                ),
            ));
        }
        if !finite(&e.position) || e.position.iter().any(|p| p.abs() > 100.0) {
            return Err(at(&key("position"), "finite metres within 100".into()));
        }
        let normal = match e.normal {
            Some(n) => {
                let n = Vector3::from(n);
                if !finite(n.as_slice()) || n.norm() < 1e-6 {
                    return Err(at(&key("normal"), "a non-zero direction".into()));
                }
                n.normalize()
            }
            None if e.on == Side::Body => Vector3::new(0.0, 0.0, -1.0),
            None => Vector3::new(0.0, 0.0, 1.0),
        };
        blobs.push(BlobSpec {
            number: e.number,
            class: e.number - 1,
            name: e.class.clone(),
            rgb: Rgb(e.rgb[0], e.rgb[1], e.rgb[2]),
            on_body: e.on == Side::Body,
            centre: Vector3::from(e.position),
            normal,
        });
    }
    for n in 1..=6u8 {
        if !blobs.iter().any(|b| b.number == n) {
            return Err(at(
                "blobs.blob",
                format!(
                    "blob {n} is missing: the methods use all six (1 and 3–6 on the vehicle, 2 at the ground camera)"
                ),
            ));
        }
    }
    blobs.sort_by_key(|b| b.number);
    // the arm blobs must not be collinear with blob 1 (the rigid fits need a plane)
    let c1 = blobs[0].centre;
    let arms: Vec<Vector3<f64>> = blobs[2..].iter().map(|b| b.centre - c1).collect();
    let spread = arms
        .iter()
        .flat_map(|a| arms.iter().map(move |b| a.cross(b).norm()))
        .fold(0.0, f64::max);
    if spread < 1e-4 {
        return Err(at("blobs.blob", "blobs 1 and 3–6 are collinear (or coincide): the vehicle's pose cannot be fitted to them".into()));
    }
    Ok(Layout {
        blobs,
        radius: b.radius,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim_text() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/rigs/sim.toml"
        ))
        .unwrap()
    }

    #[test]
    fn the_shipped_sim_rig_is_the_built_in_default_to_the_bit() {
        let r = parse(&sim_text(), "sim.toml").unwrap();
        let d = RigFile::default();
        assert_eq!(r.rig, d.rig);
        assert_eq!(r.vehicle, d.vehicle);
        // bit for bit, not only ==
        assert_eq!(r.rig.ground.fx.to_bits(), d.rig.ground.fx.to_bits());
        assert_eq!(r.rig.onboard.cy.to_bits(), d.rig.onboard.cy.to_bits());
    }

    fn refused(from: &str, to: &str) -> ConfigError {
        let text = sim_text();
        assert!(text.contains(from), "the sim rig holds {from:?}");
        parse(&text.replacen(from, to, 1), "r.toml").unwrap_err()
    }

    #[test]
    fn impossible_rigs_are_refused_with_the_line_and_key() {
        let text = sim_text();
        let line_of = |s: &str| text.lines().position(|l| l.contains(s)).unwrap() + 1;
        let cases: &[(&str, &str, &str, &str)] = &[
            ("width = 640", "widht = 640", "widht", "unknown field"),
            (
                "pixel-format = \"yuyv\"",
                "pixel-format = \"mjpg\"",
                "ground-camera.pixel-format",
                "yuyv",
            ),
            (
                "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
                "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]",
                "ground-camera.rotation",
                "not a rotation",
            ),
            (
                "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
                "rotation = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]",
                "ground-camera.rotation",
                "would not see the vehicle",
            ),
            ("radius = 0.025", "radius = -1", "blobs.radius", "radius"),
            (
                "class = \"green\"",
                "class = \"red\"",
                "blobs.blob[2].class",
                "two blobs",
            ),
            ("number = 6", "number = 5", "blobs.blob[5].number", "twice"),
            (
                "hfov-deg = 48.8",
                "hfov-deg = 48.8\ncx = 900",
                "ground-camera.cx",
                "inside the image",
            ),
            ("mass = 0.56", "mass = 5.0", "vehicle.fmax", "cannot lift"),
        ];
        for (from, to, key, want) in cases {
            let e = refused(from, to);
            assert!(e.message.contains(want), "{to}: {e}");
            if !key.is_empty() {
                assert!(e.key.ends_with(key) || e.key == *key, "{to}: {e}");
            }
            assert!(e.line > 0, "{to}: a line: {e}");
            assert!(e.to_string().starts_with("r.toml:"), "{e}");
            if *key == "widht" {
                assert_eq!(e.line, line_of("width = 640"), "{e}");
            }
            if *from == "number = 6" {
                assert_eq!(e.line, line_of("number = 6"), "the sixth blob's line: {e}");
            }
        }
        // blob 1 moved off the on-board lens: the two-camera method cannot use the layout
        let e = refused(
            "class = \"red\"\non = \"body\"\nposition = [0.0, 0.0, -0.04]",
            "class = \"red\"\non = \"body\"\nposition = [0.0, 0.05, -0.04]",
        );
        assert!(e.message.contains("ring the on-board lens"), "{e}");
        // snake_case is the old spelling
        let e = refused("pixel-format", "pixel_format");
        assert!(e.message.contains("`pixel-format`"), "{e}");
    }

    #[test]
    fn a_tilted_ground_camera_and_a_stereo_pair_can_be_described() {
        let text = sim_text()
            .replacen(
                "rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
                "look-at = [0.41, 0.41, 1.42]",
                1,
            )
            .replacen(
                "# [stereo-camera]\n# position = [0.6, 0.0, 0.0]\n# rotation",
                "[stereo-camera]\nposition = [0.6, 0.0, 0.0]\nrotation",
                1,
            );
        let r = parse(&text, "tilted.toml").unwrap();
        let axis = r.rig.ground_in_world.rotation.column(2).into_owned();
        assert!((axis - Vector3::new(0.41, 0.41, 1.42).normalize()).norm() < 1e-12);
        assert!(r.rig.stereo_in_world.is_some());
    }

    #[test]
    fn a_ground_camera_on_a_pan_tilt_head_is_described_at_home() {
        let with = |head: &str| {
            sim_text().replacen(
                "[onboard-camera]",
                &format!("[ground-camera.head]\n{head}\n\n[onboard-camera]"),
                1,
            )
        };
        let r = parse(&with("model = \"evi-d30\""), "h.toml").unwrap();
        assert_eq!(r.rig.head, Some(crate::head::HeadMount::EVI_D30));
        assert_eq!(r.rig.ground_in_world, Rigid::identity(), "the pose is home");
        let r = parse(
            &with("model = \"evi-d30\"\npan-limit-deg = 60\ntilt-limit-deg = 10"),
            "h.toml",
        )
        .unwrap();
        let h = r.rig.head.unwrap();
        assert_eq!((h.pan_limit_deg, h.tilt_limit_deg), (60.0, 10.0));
        for (head, key, says) in [
            ("model = \"ptu-46\"", "ground-camera.head.model", "evi-d30"),
            (
                "model = \"evi-d30\"\ntilt-limit-deg = 40",
                "ground-camera.head.tilt-limit-deg",
                "(0, 25]",
            ),
            ("model = \"evi-d30\"\nspeed = 3", "speed", "unknown field"),
        ] {
            let e = parse(&with(head), "h.toml").unwrap_err().to_string();
            assert!(e.contains(key) && e.contains(says), "{head}: {e}");
        }
        let on_board = sim_text().replacen(
            "[blobs]",
            "[onboard-camera.head]\nmodel = \"evi-d30\"\n\n[blobs]",
            1,
        );
        let e = parse(&on_board, "h.toml").unwrap_err().to_string();
        assert!(e.contains("onboard-camera.head"), "{e}");
        assert_eq!(parse(&sim_text(), "s.toml").unwrap().rig.head, None);
    }
}
