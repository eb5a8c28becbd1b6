//! The one definition of the cameras' geometry and the blobs, shared by the renderer, the
//! trackers' tests and the pose estimators.
//!
//! **Frames.** World W: z up, origin at the ground camera's optical centre. Body B: at the
//! centre of gravity, z up. Camera frames follow OpenCV (x right, y down, z along the optical
//! axis). [`Rigid`] maps a child frame into its parent: `p_parent = R · p_child + t`.
//!
//! - The ground camera looks straight up: its frame *is* W (x_c = x_W, y_c = y_W,
//!   z_c = z_W), so [`Rig::ground_in_world`] is the identity.
//! - The on-board camera sits under the body at `(0, 0, −ONBOARD_DROP)` and looks straight
//!   down: x_c = x_B, y_c = −y_B, z_c = −z_B.
//!
//! **Intrinsics** (eq. 33's A1 and A2, plus Brown–Conrady distortion k1, k2, p1, p2, k3 as in
//! OpenCV). Defaults: the ground camera is like the paper's Sony EVI-D30 at its wide end,
//! 48.8° horizontal field of view on 640×480 (fx = 320 / tan 24.4° = 705.1 px) with mild
//! barrel distortion; the on-board camera is a small CCD board camera with a 70° lens
//! (fx = 320 / tan 35° = 457.0 px) and stronger barrel distortion.
//!
//! **Blobs** (§4.1, Fig. 11): discs of 2.5 cm radius, numbered as the paper does. Blobs 1 and
//! 3–6 are on the quadrotor's underside, in the plane z_B = −ONBOARD_DROP, facing down: blob 1
//! around the on-board camera's lens (so its centroid is the camera's optical centre), blobs
//! 3–6 under the four arms at distance `L` = [`BLOB_SEPARATION`] from the centre (blob 3 on
//! +x_B, 4 on +y_B, 5 on −x_B, 6 on −y_B; opposite blobs are 2L apart, "the distance between
//! blobs" of Fig. 12). Blob 2 is around the ground camera's lens, facing up, so its
//! centroid is W's origin. Each blob has its own colour, and its colour class is its paper
//! number − 1.

use nalgebra::{Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Blob radius, m (§4.1).
pub const BLOB_RADIUS: f64 = 0.025;
/// Distance from the body centre to each arm blob (3–6), m: the paper's blob separation L.
pub const BLOB_SEPARATION: f64 = 0.20;
/// Depth of the blob plane and of the on-board camera's optical centre under the centre of
/// gravity, m.
pub const ONBOARD_DROP: f64 = 0.04;
/// Number of blobs (paper numbering 1..=6).
pub const BLOB_COUNT: usize = 6;

/// Pinhole intrinsics with OpenCV's distortion model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image size, px.
    pub width: u32,
    pub height: u32,
    /// Focal lengths and principal point, px.
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3.
    pub dist: [f64; 5],
}

impl Intrinsics {
    /// A pinhole camera of horizontal field of view `hfov_deg` on `width`×`height`, square
    /// pixels, principal point at the centre, no distortion.
    pub fn pinhole(width: u32, height: u32, hfov_deg: f64) -> Self {
        let f = f64::from(width) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
            dist: [0.0; 5],
        }
    }

    /// The ground camera (A1): 48.8° HFOV, 640×480, mild barrel distortion.
    pub fn ground() -> Self {
        Self {
            dist: [-0.04, 0.01, 0.0, 0.0, 0.0],
            ..Self::pinhole(640, 480, 48.8)
        }
    }

    /// The on-board camera (A2): 70° HFOV, 640×480, stronger barrel distortion.
    pub fn onboard() -> Self {
        Self {
            dist: [-0.12, 0.02, 0.0, 0.0, 0.0],
            ..Self::pinhole(640, 480, 70.0)
        }
    }

    /// The same camera without distortion (for methods that assume a pinhole).
    pub fn undistorted(&self) -> Self {
        Self {
            dist: [0.0; 5],
            ..*self
        }
    }

    /// The matrix A of eq. (33).
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Applies the distortion to normalised coordinates.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Removes the distortion from distorted normalised coordinates (Newton's method on the
    /// 2×2 system; converges to 1e-12 in a few steps inside the image). `None` when it does
    /// not converge (far outside the image).
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if self.dist == [0.0; 5] {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex * ex + ey * ey < 1e-24 {
                return Some((x, y));
            }
            // numerical Jacobian of the distortion
            let h = 1e-7;
            let (ax, ay) = self.distort(x + h, y);
            let (bx, by) = self.distort(x, y + h);
            let (j11, j21, j12, j22) = ((ax - fx) / h, (ay - fy) / h, (bx - fx) / h, (by - fy) / h);
            let det = j11 * j22 - j12 * j21;
            if det.abs() < 1e-12 {
                return None;
            }
            x -= (j22 * ex - j12 * ey) / det;
            y -= (-j21 * ex + j11 * ey) / det;
        }
        let (fx, fy) = self.distort(x, y);
        ((fx - xd).powi(2) + (fy - yd).powi(2) < 1e-18).then_some((x, y))
    }

    /// Projects a point in the camera frame to pixels; `None` behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z <= 1e-9 || !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (xd, yd) = self.distort(p.x / p.z, p.y / p.z);
        Some(Vector2::new(self.fx * xd + self.cx, self.fy * yd + self.cy))
    }

    /// The normalised, undistorted coordinates (x, y, 1) of a pixel.
    pub fn normalised(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let (x, y) = self.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy)?;
        Some(Vector3::new(x, y, 1.0))
    }

    /// The unit ray through a pixel, in the camera frame: the w of eq. (33), with the
    /// distortion removed first.
    pub fn ray(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        self.normalised(u, v).map(|n| n.normalize())
    }

    /// True when the pixel is inside the image.
    pub fn contains(&self, uv: &Vector2<f64>) -> bool {
        uv.x >= -0.5
            && uv.y >= -0.5
            && uv.x < f64::from(self.width) - 0.5
            && uv.y < f64::from(self.height) - 0.5
    }
}

/// A rigid transform from a child frame to its parent: `p_parent = rotation · p_child +
/// translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Rigid {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }
    /// Maps a point of the child frame into the parent.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }
    /// Maps a direction of the child frame into the parent.
    pub fn apply_dir(&self, d: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * d
    }
    /// The inverse transform (parent into child).
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }
    /// `self ∘ child`: maps the child's child into self's parent.
    pub fn compose(&self, child: &Rigid) -> Self {
        Self {
            rotation: self.rotation * child.rotation,
            translation: self.rotation * child.translation + self.translation,
        }
    }
}

/// A blob colour in 8-bit sRGB; [`crate::yuv`] converts it to the cameras' YUV.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rgb(pub u8, pub u8, pub u8);

/// One blob of the layout.
#[derive(Debug, Clone, PartialEq)]
pub struct BlobSpec {
    /// Paper number, 1..=6: the blob's role (1 around the on-board lens, 2 around the ground
    /// camera's lens, 3–6 under the arms).
    pub number: u8,
    /// Its index on the wire (`Blob::class` of a `BlobList`): number − 1. The tracker assigns
    /// it by the colour class's *name*, never by the class's place in the table.
    pub class: u8,
    /// Colour name: the class name in the colour tables.
    pub name: String,
    /// Colour.
    pub rgb: Rgb,
    /// True for the blobs on the quadrotor (body frame), false for the ground blob (world).
    pub on_body: bool,
    /// Centre, in B for body blobs and in W for the ground blob, m.
    pub centre: Vector3<f64>,
    /// Outward normal of the disc (the side that carries the colour), same frame.
    pub normal: Vector3<f64>,
}

/// The blobs and their size.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// In paper order 1..=6.
    pub blobs: Vec<BlobSpec>,
    /// Disc radius, m.
    pub radius: f64,
}

impl Default for Layout {
    fn default() -> Self {
        Self::paper()
    }
}

impl Layout {
    /// The blob layout of Fig. 11, in paper order 1..=6.
    pub fn paper() -> Self {
        let down = Vector3::new(0.0, 0.0, -1.0);
        let z = -ONBOARD_DROP;
        let l = BLOB_SEPARATION;
        let body = |number: u8, name: &str, rgb, x, y| BlobSpec {
            number,
            class: number - 1,
            name: name.into(),
            rgb,
            on_body: true,
            centre: Vector3::new(x, y, z),
            normal: down,
        };
        Self {
            blobs: vec![
                body(1, "red", Rgb(215, 35, 35), 0.0, 0.0),
                BlobSpec {
                    number: 2,
                    class: 1,
                    name: "magenta".into(),
                    rgb: Rgb(205, 40, 200),
                    on_body: false,
                    centre: Vector3::zeros(),
                    normal: Vector3::new(0.0, 0.0, 1.0),
                },
                body(3, "green", Rgb(40, 175, 50), l, 0.0),
                body(4, "blue", Rgb(35, 70, 215), 0.0, l),
                body(5, "yellow", Rgb(225, 210, 40), -l, 0.0),
                body(6, "cyan", Rgb(40, 195, 210), 0.0, -l),
            ],
            radius: BLOB_RADIUS,
        }
    }

    /// The blob of a paper number (1..=6).
    pub fn blob(&self, number: u8) -> Option<&BlobSpec> {
        self.blobs.iter().find(|b| b.number == number)
    }

    /// The blob whose colour class is `name`.
    pub fn by_name(&self, name: &str) -> Option<&BlobSpec> {
        self.blobs.iter().find(|b| b.name == name)
    }

    /// The centre of a body blob in B.
    pub fn body_point(&self, number: u8) -> Option<Vector3<f64>> {
        self.blob(number).filter(|b| b.on_body).map(|b| b.centre)
    }

    /// The blobs on the quadrotor, in paper order.
    pub fn body_blobs(&self) -> impl Iterator<Item = &BlobSpec> {
        self.blobs.iter().filter(|b| b.on_body)
    }
}

/// The two cameras, where they are, and the blobs they look for.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Ground camera intrinsics (A1).
    pub ground: Intrinsics,
    /// On-board camera intrinsics (A2).
    pub onboard: Intrinsics,
    /// Ground camera frame into W (the identity: W is defined by this camera).
    pub ground_in_world: Rigid,
    /// On-board camera frame into B.
    pub onboard_in_body: Rigid,
    /// The blobs.
    pub layout: Layout,
    /// A second ground camera (the stereo method's), its frame into W; the ground camera's
    /// intrinsics. `None`: the estimators' own default place.
    pub stereo_in_world: Option<Rigid>,
    /// The pan/tilt head under the ground camera, if it has one; `ground_in_world` is then
    /// the camera at home (see [`crate::head`]).
    pub head: Option<crate::head::HeadMount>,
}

impl Default for Rig {
    fn default() -> Self {
        Self {
            ground: Intrinsics::ground(),
            onboard: Intrinsics::onboard(),
            ground_in_world: Rigid::identity(),
            onboard_in_body: Rigid {
                rotation: Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
                translation: Vector3::new(0.0, 0.0, -ONBOARD_DROP),
            },
            layout: Layout::paper(),
            stereo_in_world: None,
            head: None,
        }
    }
}

/// Which camera.
pub use dualcam_ipc::CameraId;

impl Rig {
    /// The intrinsics of a camera.
    pub fn intrinsics(&self, camera: CameraId) -> &Intrinsics {
        match camera {
            CameraId::Ground => &self.ground,
            CameraId::Onboard => &self.onboard,
        }
    }

    /// The ground camera's frame into W with its head at `angles` (the rig's fixed pose for a
    /// camera without a head or angles of status `NONE`).
    pub fn ground_pointing(&self, angles: &crate::head::HeadAngles) -> Rigid {
        if self.head.is_some() && angles.status != crate::head::HeadAngles::NONE {
            crate::head::turned(&self.ground_in_world, angles.pan_deg, angles.tilt_deg)
        } else {
            self.ground_in_world
        }
    }

    /// The camera's frame into W for a body pose (`body` maps B into W).
    pub fn camera_in_world(&self, camera: CameraId, body: &Rigid) -> Rigid {
        match camera {
            CameraId::Ground => self.ground_in_world,
            CameraId::Onboard => body.compose(&self.onboard_in_body),
        }
    }

    /// The blobs a camera can see at all (the ground camera sees the body blobs, the on-board
    /// camera the ground blob), each with its centre and normal in W.
    pub fn world_blobs(
        &self,
        camera: CameraId,
        body: &Rigid,
    ) -> Vec<(BlobSpec, Vector3<f64>, Vector3<f64>)> {
        self.layout
            .blobs
            .iter()
            .filter(|b| b.on_body == (camera == CameraId::Ground))
            .map(|b| {
                if b.on_body {
                    (b.clone(), body.apply(&b.centre), body.apply_dir(&b.normal))
                } else {
                    (b.clone(), b.centre, b.normal)
                }
            })
            .collect()
    }

    /// Where each blob a camera can see projects (its centre), for a body pose; `None` for a
    /// blob behind the camera, facing away or outside the image.
    pub fn project_blobs(
        &self,
        camera: CameraId,
        body: &Rigid,
    ) -> Vec<(BlobSpec, Option<Vector2<f64>>)> {
        let cam = self.camera_in_world(camera, body).inverse();
        let k = self.intrinsics(camera);
        self.world_blobs(camera, body)
            .into_iter()
            .map(|(b, c, n)| {
                let pc = cam.apply(&c);
                let nc = cam.apply_dir(&n);
                let facing = nc.dot(&(-pc)) > 0.0;
                let uv = k.project(&pc).filter(|uv| facing && k.contains(uv));
                (b, uv)
            })
            .collect()
    }
}

/// What the cameras see of a vehicle hovering level at a place ([`Rig::view_at`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HoverView {
    /// The body blobs the ground camera sees (its head turned the best way within its
    /// travel, when it has one), and those it does not.
    pub ground_seen: Vec<u8>,
    pub ground_unseen: Vec<u8>,
    /// Whether the on-board camera sees every ground blob.
    pub onboard_sees: bool,
}

impl Rig {
    /// What both cameras see of the vehicle hovering level at `position` (m, W) with heading
    /// `yaw` (rad); a head is tried over its travel in 5° steps, the best view kept.
    pub fn view_at(&self, position: [f64; 3], yaw: f64) -> HoverView {
        let body = body_pose(position, [yaw, 0.0, 0.0]);
        let split = |rig: &Rig, camera: CameraId| -> (Vec<u8>, Vec<u8>) {
            let (seen, unseen): (Vec<_>, Vec<_>) = rig
                .project_blobs(camera, &body)
                .into_iter()
                .partition(|(_, uv)| uv.is_some());
            (
                seen.into_iter().map(|(b, _)| b.number).collect(),
                unseen.into_iter().map(|(b, _)| b.number).collect(),
            )
        };
        let onboard_sees = split(self, CameraId::Onboard).1.is_empty();
        let (mut ground_seen, mut ground_unseen) = split(self, CameraId::Ground);
        if let Some(head) = &self.head {
            let steps = |limit: f64| {
                let n = (limit / 5.0).floor() as i32;
                (-n..=n).map(|k| f64::from(k) * 5.0)
            };
            for pan in steps(head.pan_limit_deg) {
                for tilt in steps(head.tilt_limit_deg) {
                    let mut turned = self.clone();
                    turned.ground_in_world = crate::head::turned(&self.ground_in_world, pan, tilt);
                    let (seen, unseen) = split(&turned, CameraId::Ground);
                    if seen.len() > ground_seen.len() {
                        (ground_seen, ground_unseen) = (seen, unseen);
                    }
                }
            }
        }
        HoverView {
            ground_seen,
            ground_unseen,
            onboard_sees,
        }
    }
}

/// The body pose from a position (m, W) and yaw, pitch, roll (rad) of eq. (1).
pub fn body_pose(position: [f64; 3], yaw_pitch_roll: [f64; 3]) -> Rigid {
    let [yaw, pitch, roll] = yaw_pitch_roll;
    Rigid {
        rotation: crate::frames::rotation(yaw, pitch, roll),
        translation: Vector3::from(position),
    }
}

/// A random pose in the working volume the cameras cover: x, y in [−0.3, 0.6] m, altitude
/// 0.8–2.0 m, any yaw, pitch and roll within ±0.3 rad.
pub fn random_pose(rng: &mut impl rand::Rng) -> ([f64; 3], [f64; 3]) {
    (
        [
            rng.gen_range(-0.3..0.6),
            rng.gen_range(-0.3..0.6),
            rng.gen_range(0.8..2.0),
        ],
        [
            rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
            rng.gen_range(-0.3..0.3),
            rng.gen_range(-0.3..0.3),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn both_cameras_see_a_hover_overhead_and_not_one_far_to_the_side() {
        let rig = Rig::default();
        let v = rig.view_at([0.0, 0.0, 1.0], 0.0);
        assert!(v.ground_unseen.is_empty() && v.onboard_sees, "{v:?}");
        let v = rig.view_at([2.5, 0.0, 1.0], 0.0);
        assert!(v.ground_seen.is_empty() && !v.onboard_sees, "{v:?}");
        // a head widens the ground camera's view (not the on-board camera's)
        let with_head = Rig {
            head: Some(crate::head::HeadMount::EVI_D30),
            ..Rig::default()
        };
        let far = [0.8, 0.0, 1.0];
        let fixed = rig.view_at(far, 0.0);
        let turned = with_head.view_at(far, 0.0);
        assert!(
            fixed.ground_seen.len() < turned.ground_seen.len(),
            "{fixed:?} {turned:?}"
        );
        assert!(turned.ground_unseen.is_empty(), "{turned:?}");
    }

    #[test]
    fn the_default_ground_camera_has_the_evi_d30_field_of_view() {
        let k = Intrinsics::ground();
        let hfov = 2.0 * (320.0 / k.fx).atan();
        assert!((hfov.to_degrees() - 48.8).abs() < 1e-9);
        assert_eq!((k.width, k.height), (640, 480));
    }

    proptest! {
        #[test]
        fn undistort_inverts_distort(x in -0.5f64..0.5, y in -0.4f64..0.4) {
            for k in [Intrinsics::ground(), Intrinsics::onboard()] {
                let (xd, yd) = k.distort(x, y);
                let (xu, yu) = k.undistort(xd, yd).unwrap();
                prop_assert!((xu - x).abs() < 1e-10 && (yu - y).abs() < 1e-10);
            }
        }

        #[test]
        fn a_pixel_ray_projects_back_to_the_pixel(u in 0.0f64..639.0, v in 0.0f64..479.0, depth in 0.3f64..5.0) {
            let k = Intrinsics::onboard();
            let ray = k.ray(u, v).unwrap();
            let back = k.project(&(ray * depth)).unwrap();
            prop_assert!((back.x - u).abs() < 1e-6 && (back.y - v).abs() < 1e-6);
        }
    }

    #[test]
    fn the_cameras_see_each_others_blob_when_hovering_above() {
        let rig = Rig::default();
        let body = body_pose([0.3, 0.2, 1.2], [0.3, 0.05, -0.04]);
        let g = rig.project_blobs(CameraId::Ground, &body);
        assert_eq!(g.len(), 5);
        assert!(g.iter().all(|(_, uv)| uv.is_some()), "{g:?}");
        let o = rig.project_blobs(CameraId::Onboard, &body);
        assert_eq!(o.len(), 1);
        assert_eq!(o[0].0.number, 2);
        assert!(o[0].1.is_some());
        // the ground camera looks up: a point above and at +x is right of centre
        let k = rig.ground;
        assert!(k.project(&Vector3::new(0.1, 0.0, 1.0)).unwrap().x > k.cx);
        // upside down, no blob faces the ground camera
        let flipped = body_pose([0.3, 0.2, 1.2], [0.0, 0.0, std::f64::consts::PI]);
        assert!(
            rig.project_blobs(CameraId::Ground, &flipped)
                .iter()
                .all(|(_, uv)| uv.is_none())
        );
    }

    #[test]
    fn rigid_inverse_and_compose_agree() {
        let a = body_pose([1.0, 2.0, 3.0], [0.4, -0.2, 0.1]);
        let p = Vector3::new(0.3, -0.7, 0.2);
        let back = a.inverse().apply(&a.apply(&p));
        assert!((back - p).norm() < 1e-12);
        let id = a.compose(&a.inverse());
        assert!(
            (id.rotation - Matrix3::identity()).norm() < 1e-12 && id.translation.norm() < 1e-12
        );
    }
}
