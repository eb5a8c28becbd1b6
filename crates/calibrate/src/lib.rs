//! Camera calibration (`dualcam calibrate`, the one crate that uses OpenCV's calib3d and
//! aruco for it): a camera's intrinsics from views of a chessboard or a ChArUco board,
//! and its pose (the ground camera's in W, the on-board camera's mounting in B) from one view
//! of a board at a known place.
//!
//! - `intrinsics`: views from a directory of images, a video or a live V4L2 camera, read
//!   through the camera service's own sources (what the tracker will see). In each, OpenCV
//!   finds the board's inner corners and refines them to sub-pixel (a chessboard must be
//!   seen whole; a ChArUco board's markers name each corner, so a board partly out of the
//!   image still counts, which is how corners reach the image's edges); a view is kept when
//!   its corners moved far enough from every view kept before. OpenCV's `calibrateCamera` fits
//!   fx, fy, cx, cy and k1, k2, p1, p2 (k3 with `--k3`); views whose reprojection error is far
//!   above the others' are dropped and the fit is run again. It prints the RMS, each view's
//!   error, and where in the image the corners fell (distortion is only known where corners
//!   were), and writes OpenCV YAML, ROS `camera_info` YAML and the rig file's camera section.
//! - `pose`: the camera's pose from a view of the board laid at a known place in W
//!   (`--board-at`); for the on-board camera, with the vehicle at a known pose
//!   (`--vehicle-at`), its mounting in B.
//! - `show`: reads either YAML format and prints the rig section (and with `--rig`, writes it).
//!
//! The rig file is edited in place (its comments and other sections kept) and checked by the
//! rig loader before it replaces the old one.

pub mod drawn;

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use dualcam_camera::source::Capture;
use dualcam_model::camera::{CameraId, Intrinsics};
use nalgebra::{Matrix3, Rotation3, Vector3};
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::imgproc;
use opencv::prelude::*;

/// The ArUco dictionaries a ChArUco board's markers may come from (OpenCV's predefined ones).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Dictionary {
    #[value(name = "4x4_50")]
    D4x4_50,
    #[value(name = "4x4_100")]
    D4x4_100,
    #[value(name = "5x5_100")]
    D5x5_100,
    #[value(name = "5x5_250")]
    D5x5_250,
    #[value(name = "6x6_250")]
    D6x6_250,
}

impl Dictionary {
    /// OpenCV's number of the dictionary, and how many markers it holds.
    fn opencv(self) -> (i32, u32) {
        use opencv::aruco::PREDEFINED_DICTIONARY_NAME as D;
        match self {
            Self::D4x4_50 => (D::DICT_4X4_50 as i32, 50),
            Self::D4x4_100 => (D::DICT_4X4_100 as i32, 100),
            Self::D5x5_100 => (D::DICT_5X5_100 as i32, 100),
            Self::D5x5_250 => (D::DICT_5X5_250 as i32, 250),
            Self::D6x6_250 => (D::DICT_6X6_250 as i32, 250),
        }
    }

    /// Its name on the command line.
    pub fn name(self) -> String {
        use clap::ValueEnum;
        self.to_possible_value()
            .map(|v| v.get_name().to_string())
            .unwrap_or_default()
    }

    /// OpenCV's dictionary.
    pub fn get(self) -> anyhow::Result<core::Ptr<opencv::aruco::Dictionary>> {
        opencv::aruco::get_predefined_dictionary_i32(self.opencv().0).map_err(ocv)
    }
}

/// What the camera is shown.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// A chessboard of `corners` inner corners, COLSxROWS, squares of `square` m.
    Chessboard { corners: (u32, u32), square: f64 },
    /// A ChArUco board of `squares` squares, COLSxROWS, markers of `marker` m.
    Charuco {
        squares: (u32, u32),
        square: f64,
        marker: f64,
        dictionary: Dictionary,
    },
}

impl std::fmt::Display for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Chessboard { corners, .. } => {
                write!(
                    f,
                    "the chessboard ({}x{} inner corners)",
                    corners.0, corners.1
                )
            }
            Self::Charuco {
                squares,
                dictionary,
                ..
            } => write!(
                f,
                "the ChArUco board ({}x{} squares, {} markers)",
                squares.0,
                squares.1,
                dictionary.name()
            ),
        }
    }
}

/// Fewest ChArUco corners a view is used with.
pub const MIN_CHARUCO_CORNERS: usize = 8;

/// The corners of a target found in one image.
#[derive(Debug, Clone)]
pub struct Found {
    /// Image points, px.
    pub corners: Vector<Point2f>,
    /// The same corners on the board (z = 0), m.
    pub object: Vector<Point3f>,
    /// Each corner's number on the board (row by row).
    pub ids: Vec<i32>,
}

/// Finds a target's corners in grey images.
pub struct Detector {
    target: Target,
    charuco: Option<(
        core::Ptr<opencv::aruco::CharucoBoard>,
        core::Ptr<opencv::aruco::Dictionary>,
        core::Ptr<opencv::aruco::DetectorParameters>,
    )>,
}

impl Detector {
    pub fn new(target: Target) -> anyhow::Result<Self> {
        let charuco = match target {
            Target::Chessboard { .. } => None,
            Target::Charuco {
                squares,
                square,
                marker,
                dictionary,
            } => {
                let white = squares.0 * squares.1 / 2;
                if white > dictionary.opencv().1 {
                    bail!(
                        "a {}x{} ChArUco board has {white} markers but the {} dictionary only {}: use a larger --dictionary",
                        squares.0,
                        squares.1,
                        dictionary.name(),
                        dictionary.opencv().1
                    );
                }
                let dict = dictionary.get()?;
                let board = opencv::aruco::CharucoBoard::create(
                    squares.0 as i32,
                    squares.1 as i32,
                    square as f32,
                    marker as f32,
                    &dict,
                )
                .map_err(ocv)?;
                let params = opencv::aruco::DetectorParameters::create().map_err(ocv)?;
                Some((board, dict, params))
            }
        };
        Ok(Self { target, charuco })
    }

    pub fn target(&self) -> Target {
        self.target
    }

    /// The board's corners in `gray`, refined to sub-pixel, or `None` when it is not seen (a
    /// chessboard must be seen whole, a ChArUco board by [`MIN_CHARUCO_CORNERS`] corners not
    /// on one line). With `oriented`, a chessboard's corners are put in the board's own
    /// order ([`orient`]); a ChArUco board's markers give it.
    pub fn find(&self, gray: &Mat, oriented: bool) -> anyhow::Result<Option<Found>> {
        match (&self.target, &self.charuco) {
            (Target::Chessboard { corners, square }, _) => {
                let Some(mut c) = find_corners(gray, *corners)? else {
                    return Ok(None);
                };
                if oriented {
                    orient(gray, &mut c, *corners)?;
                }
                Ok(Some(Found {
                    ids: (0..c.len() as i32).collect(),
                    object: board_points(*corners, *square),
                    corners: c,
                }))
            }
            (Target::Charuco { .. }, Some((board, dict, params))) => {
                use opencv::aruco;
                let mut marker_corners = Vector::<Vector<Point2f>>::new();
                let mut marker_ids = Vector::<i32>::new();
                let mut rejected = Vector::<Vector<Point2f>>::new();
                aruco::detect_markers(
                    gray,
                    dict,
                    &mut marker_corners,
                    &mut marker_ids,
                    params,
                    &mut rejected,
                )
                .map_err(ocv)?;
                if marker_ids.len() < 2 {
                    return Ok(None);
                }
                let (mut corners, mut ids) = (Vector::<Point2f>::new(), Vector::<i32>::new());
                aruco::interpolate_corners_charuco(
                    &marker_corners,
                    &marker_ids,
                    gray,
                    board,
                    &mut corners,
                    &mut ids,
                    &core::no_array(),
                    &core::no_array(),
                    2,
                )
                .map_err(ocv)?;
                if ids.len() < MIN_CHARUCO_CORNERS
                    || aruco::test_charuco_corners_collinear(board, &ids).map_err(ocv)?
                {
                    return Ok(None);
                }
                let all = board.chessboard_corners();
                let object = ids
                    .iter()
                    .map(|i| all.get(i as usize))
                    .collect::<opencv::Result<Vector<Point3f>>>()
                    .map_err(ocv)?;
                Ok(Some(Found {
                    corners,
                    object,
                    ids: ids.to_vec(),
                }))
            }
            (Target::Charuco { .. }, None) => unreachable!("made by Detector::new"),
        }
    }
}

/// A rigid transform: x_parent = R·x_child + t.
pub type Pose = (Matrix3<f64>, Vector3<f64>);

/// The rigid transform of a pose x,y,z,roll,pitch,yaw (deg; R = Rz(yaw)·Ry(pitch)·Rx(roll)).
pub fn rigid_of(p: &[f64; 6]) -> Pose {
    let r = Rotation3::from_euler_angles(p[3].to_radians(), p[4].to_radians(), p[5].to_radians());
    (*r.matrix(), Vector3::new(p[0], p[1], p[2]))
}

fn ocv(e: opencv::Error) -> anyhow::Error {
    anyhow::anyhow!("OpenCV: {e}")
}

/// A board's corners in its own frame (z = 0), row by row as OpenCV finds them.
pub fn board_points(board: (u32, u32), square: f64) -> Vector<Point3f> {
    let mut v = Vector::new();
    for r in 0..board.1 {
        for c in 0..board.0 {
            v.push(Point3f::new(
                (f64::from(c) * square) as f32,
                (f64::from(r) * square) as f32,
                0.0,
            ));
        }
    }
    v
}

/// The board's inner corners in a grey image, refined to sub-pixel, or `None`.
pub fn find_corners(gray: &Mat, board: (u32, u32)) -> anyhow::Result<Option<Vector<Point2f>>> {
    let size = Size::new(board.0 as i32, board.1 as i32);
    let mut corners = Vector::<Point2f>::new();
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH
        | calib3d::CALIB_CB_NORMALIZE_IMAGE
        | calib3d::CALIB_CB_FAST_CHECK;
    if !calib3d::find_chessboard_corners(gray, size, &mut corners, flags).map_err(ocv)? {
        return Ok(None);
    }
    // the refinement window: half the smallest square side seen, at most 11×11
    let side = corners
        .iter()
        .zip(corners.iter().skip(1))
        .map(|(a, b)| f64::from((a.x - b.x).hypot(a.y - b.y)))
        .fold(f64::INFINITY, f64::min);
    let half = ((side / 2.0).floor() as i32).clamp(2, 5);
    let criteria = TermCriteria::new(
        core::TermCriteria_Type::COUNT as i32 + core::TermCriteria_Type::EPS as i32,
        40,
        0.001,
    )
    .map_err(ocv)?;
    imgproc::corner_sub_pix(
        gray,
        &mut corners,
        Size::new(half, half),
        Size::new(-1, -1),
        criteria,
    )
    .map_err(ocv)?;
    Ok(Some(corners))
}

/// Puts the corners in the board's own order: OpenCV may start from either end (the board
/// turned by 180° looks the same to it). The board's origin is the inner corner whose
/// outer diagonal square is black (as on OpenCV's printed pattern: on a board of 10×7
/// squares both black corner squares are on one side); when the square there is the lighter
/// of the two beside the first corner, the order is reversed.
pub fn orient(gray: &Mat, corners: &mut Vector<Point2f>, board: (u32, u32)) -> anyhow::Result<()> {
    let cols = board.0 as usize;
    let c0 = corners.get(0).map_err(ocv)?;
    let c1 = corners.get(1).map_err(ocv)?;
    let down = corners.get(cols).map_err(ocv)?;
    let (ax, ay) = ((c1.x - c0.x) / 2.0, (c1.y - c0.y) / 2.0);
    let (bx, by) = ((down.x - c0.x) / 2.0, (down.y - c0.y) / 2.0);
    let mean_at = |x: f32, y: f32| -> anyhow::Result<f64> {
        let (x, y) = (x.round() as i32, y.round() as i32);
        let mut sum = 0.0;
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (px, py) = (
                    (x + dx).clamp(0, gray.cols() - 1),
                    (y + dy).clamp(0, gray.rows() - 1),
                );
                sum += f64::from(*gray.at_2d::<u8>(py, px).map_err(ocv)?);
            }
        }
        Ok(sum / 9.0)
    };
    // the square diagonally outside the first corner, and its neighbour along the row
    let outer = mean_at(c0.x - ax - bx, c0.y - ay - by)?;
    let beside = mean_at(c0.x + ax - bx, c0.y + ay - by)?;
    if outer > beside {
        let reversed: Vector<Point2f> = corners.iter().rev().collect();
        *corners = reversed;
    }
    Ok(())
}

/// Frames of a source as grey images: the Y plane of the camera service's YUYV.
struct Frames {
    src: Capture,
    buf: Vec<u8>,
    /// A live camera (a V4L2 device), not a file.
    live: bool,
}

impl Frames {
    /// An image, a video file, or a V4L2 device (`/dev/…`, at 640×480 and 30 Hz).
    fn open(from: &Path) -> anyhow::Result<Self> {
        let live = from.starts_with("/dev");
        let src = if live {
            Capture::v4l2(from, (640, 480), 30.0, Default::default(), 30)
        } else if Capture::is_image(from) {
            Capture::images(vec![from.to_path_buf()])
        } else {
            Capture::file(from, None, false)
        }?;
        Ok(Self {
            src,
            buf: vec![0u8; 640 * 480 * 2],
            live,
        })
    }

    /// The next frame as a grey image, `None` at the end of a file.
    fn next_grey(&mut self) -> anyhow::Result<Option<Mat>> {
        let now = dualcam_runtime::now_ns();
        let Some(c) = self.src.read(&mut self.buf, now)? else {
            return Ok(None);
        };
        let (w, h) = (c.width as usize, c.height as usize);
        let grey: Vec<u8> = self.buf[..w * h * 2].iter().step_by(2).copied().collect();
        let m = Mat::new_rows_cols_with_data(h as i32, w as i32, &grey)
            .map_err(ocv)?
            .try_clone()
            .map_err(ocv)?;
        Ok(Some(m))
    }
}

/// One view kept for the calibration.
#[derive(Debug, Clone)]
pub struct View {
    /// Which frame of the source it is (from 0).
    pub frame: usize,
    pub found: Found,
}

/// How far the corners two views share moved between them (mean, px); infinite when they
/// share fewer than four (a ChArUco board seen in another part of the image).
fn mean_move(a: &Found, b: &Found) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (i, p) in a.ids.iter().zip(a.corners.iter()) {
        if let Some(j) = b.ids.iter().position(|x| x == i) {
            let q = b.corners.get(j).expect("one corner per id");
            sum += f64::from((p.x - q.x).hypot(p.y - q.y));
            n += 1;
        }
    }
    if n < 4 { f64::INFINITY } else { sum / n as f64 }
}

/// The result of [`calibrate`].
#[derive(Debug, Clone)]
pub struct Calibration {
    pub intrinsics: Intrinsics,
    /// RMS reprojection error over the kept views, px.
    pub rms: f64,
    /// Each kept view's frame and RMS error, px.
    pub per_view: Vec<(usize, f64)>,
    /// The views dropped, with their error and why.
    pub dropped: Vec<(usize, f64)>,
    /// Corners per cell of an 8×6 grid over the image.
    pub coverage: [[u32; 8]; 6],
    /// OpenCV's standard deviations of fx, fy, cx, cy (px) and k1.
    pub sigma: [f64; 5],
}

impl Calibration {
    /// The share of the grid's cells holding at least one corner.
    pub fn covered(&self) -> f64 {
        let n = self.coverage.iter().flatten().filter(|&&c| c > 0).count();
        n as f64 / 48.0
    }

    /// The coverage grid as text, one row per line (`.` for an empty cell).
    pub fn coverage_text(&self) -> String {
        let mut s = String::new();
        for row in &self.coverage {
            let cells: Vec<String> = row
                .iter()
                .map(|&c| {
                    if c == 0 {
                        "   .".to_string()
                    } else {
                        format!("{c:>4}")
                    }
                })
                .collect();
            s += &cells.join("");
            s.push('\n');
        }
        s
    }
}

/// Calibrates a `size` camera from views of a board: OpenCV's `calibrateCamera`, then the
/// views above `max_view_error` (or three times the median) dropped and the fit run again,
/// until every view kept is within them.
pub fn calibrate(
    views: &[View],
    size: (u32, u32),
    max_view_error: f64,
    k3: bool,
) -> anyhow::Result<Calibration> {
    let mut kept: Vec<View> = views.to_vec();
    let mut dropped = Vec::new();
    loop {
        if kept.len() < 5 {
            bail!(
                "only {} usable views of the board (need at least 5; 15–30 spread over the whole image are better): show the board at more places, distances and tilts",
                kept.len()
            );
        }
        let object: Vector<Vector<Point3f>> = kept.iter().map(|v| v.found.object.clone()).collect();
        let image: Vector<Vector<Point2f>> = kept.iter().map(|v| v.found.corners.clone()).collect();
        let mut k = Mat::default();
        let mut d = Mat::default();
        let (mut rvecs, mut tvecs) = (Vector::<Mat>::new(), Vector::<Mat>::new());
        let (mut sd_in, mut sd_ex, mut errors) = (Mat::default(), Mat::default(), Mat::default());
        let flags = if k3 { 0 } else { calib3d::CALIB_FIX_K3 } | calib3d::CALIB_ZERO_TANGENT_DIST;
        let criteria = TermCriteria::new(
            core::TermCriteria_Type::COUNT as i32 + core::TermCriteria_Type::EPS as i32,
            100,
            f64::EPSILON,
        )
        .map_err(ocv)?;
        let rms = calib3d::calibrate_camera_extended(
            &object,
            &image,
            Size::new(size.0 as i32, size.1 as i32),
            &mut k,
            &mut d,
            &mut rvecs,
            &mut tvecs,
            &mut sd_in,
            &mut sd_ex,
            &mut errors,
            flags,
            criteria,
        )
        .map_err(ocv)?;
        let per_view: Vec<(usize, f64)> = (0..kept.len())
            .map(|i| Ok((kept[i].frame, *errors.at::<f64>(i as i32)?)))
            .collect::<opencv::Result<_>>()
            .map_err(ocv)?;
        let mut sorted: Vec<f64> = per_view.iter().map(|v| v.1).collect();
        sorted.sort_by(f64::total_cmp);
        let limit = max_view_error.min(3.0 * sorted[sorted.len() / 2]).max(0.05);
        let worst = per_view
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.1.total_cmp(&b.1.1))
            .map(|(i, v)| (i, *v))
            .expect("at least five views");
        if worst.1.1 > limit {
            // one view at a time: a bad view inflates the others' errors too
            dropped.push(worst.1);
            kept.remove(worst.0);
            continue;
        }
        let at = |r: i32, c: i32| k.at_2d::<f64>(r, c).copied();
        let dist: Vec<f64> = (0..d.total() as i32)
            .map(|i| d.at::<f64>(i).copied())
            .collect::<opencv::Result<_>>()
            .map_err(ocv)?;
        let mut coeffs = [0.0; 5];
        for (c, v) in coeffs.iter_mut().zip(&dist) {
            *c = *v;
        }
        let intrinsics = Intrinsics {
            width: size.0,
            height: size.1,
            fx: at(0, 0).map_err(ocv)?,
            fy: at(1, 1).map_err(ocv)?,
            cx: at(0, 2).map_err(ocv)?,
            cy: at(1, 2).map_err(ocv)?,
            dist: coeffs,
        };
        let mut coverage = [[0u32; 8]; 6];
        for v in &kept {
            for p in v.found.corners.iter() {
                let cx = ((f64::from(p.x) / f64::from(size.0) * 8.0) as usize).min(7);
                let cy = ((f64::from(p.y) / f64::from(size.1) * 6.0) as usize).min(5);
                coverage[cy][cx] += 1;
            }
        }
        let mut sigma = [0.0; 5];
        for (i, v) in sigma.iter_mut().enumerate() {
            *v = *sd_in.at::<f64>(i as i32).map_err(ocv)?;
        }
        return Ok(Calibration {
            intrinsics,
            rms,
            per_view,
            dropped,
            coverage,
            sigma,
        });
    }
}

/// Where views come from and which are kept ([`collect_views`]).
#[derive(Debug, Clone)]
pub struct Collect {
    /// A directory of images, a video file, or a V4L2 device (/dev/videoN).
    pub from: PathBuf,
    /// Most views kept.
    pub views: usize,
    /// A view is kept when its corners moved at least this far (mean, px) from every view
    /// kept before.
    pub min_move: f64,
    /// A live camera is watched at most this long, s.
    pub seconds: f64,
}

/// Reads views from `a.from`: every frame (or, for a live camera, frames for `a.seconds`)
/// where the board is found and has moved `a.min_move` px from every view kept, at most
/// `a.views` views. Returns them, the frames' size, and how many frames were read.
pub fn collect_views(
    a: &Collect,
    detector: &Detector,
) -> anyhow::Result<(Vec<View>, (u32, u32), usize)> {
    let mut frames = Frames::open(&a.from)?;
    let start = std::time::Instant::now();
    let mut views: Vec<View> = Vec::new();
    let mut size = None;
    let mut n = 0usize;
    while views.len() < a.views {
        if frames.live && start.elapsed().as_secs_f64() > a.seconds {
            break;
        }
        let Some(gray) = frames.next_grey()? else {
            break;
        };
        let this = (gray.cols() as u32, gray.rows() as u32);
        match size {
            None => size = Some(this),
            Some(s) if s != this => bail!(
                "{}: frame {n} is {}x{}, the first was {}x{}: calibrate one resolution at a time",
                a.from.display(),
                this.0,
                this.1,
                s.0,
                s.1
            ),
            _ => {}
        }
        let found = detector.find(&gray, false)?;
        if let Some(found) =
            found.filter(|c| views.iter().all(|v| mean_move(&v.found, c) >= a.min_move))
        {
            views.push(View { frame: n, found });
            if frames.live {
                println!(
                    "view {} of {} at {:.0} s",
                    views.len(),
                    a.views,
                    start.elapsed().as_secs_f64()
                );
            }
        }
        n += 1;
    }
    let Some(size) = size else {
        bail!("{}: no frame could be read", a.from.display());
    };
    Ok((views, size, n))
}

/// The first frame of `from` in which `detector` finds its board (a live camera is watched
/// for 30 s), refused when the frames are not the size of `k` (the intrinsics read from
/// `intrinsics`).
pub fn first_view(
    from: &Path,
    detector: &Detector,
    intrinsics: &Path,
    k: &Intrinsics,
) -> anyhow::Result<Found> {
    let mut frames = Frames::open(from)?;
    let start = std::time::Instant::now();
    loop {
        let Some(gray) = frames.next_grey()? else {
            bail!(
                "{}: {} is in none of its frames",
                from.display(),
                detector.target()
            );
        };
        if (gray.cols() as u32, gray.rows() as u32) != (k.width, k.height) {
            bail!(
                "{} is {}x{} but the intrinsics of {} are for {}x{}",
                from.display(),
                gray.cols(),
                gray.rows(),
                intrinsics.display(),
                k.width,
                k.height
            );
        }
        if let Some(found) = detector.find(&gray, true)? {
            return Ok(found);
        }
        if frames.live && start.elapsed().as_secs() > 30 {
            bail!("{}: no board seen in 30 s", from.display());
        }
    }
}

/// The rig section of a camera: its keys as TOML.
pub fn rig_section(k: &Intrinsics) -> String {
    let d = k.dist;
    format!(
        "width = {}\nheight = {}\nfx = {:.4}\nfy = {:.4}\ncx = {:.4}\ncy = {:.4}\ndistortion = [{:.6}, {:.6}, {:.6}, {:.6}, {:.6}]   # k1 k2 p1 p2 k3\n",
        k.width, k.height, k.fx, k.fy, k.cx, k.cy, d[0], d[1], d[2], d[3], d[4]
    )
}

pub fn section_name(camera: CameraId) -> &'static str {
    match camera {
        CameraId::Ground => "ground-camera",
        CameraId::Onboard => "onboard-camera",
    }
}

/// Writes `k` and/or a pose into `rig`'s camera section, in place: the other keys, the other
/// sections and the comments are kept; the result must load as a rig before it replaces the
/// file.
pub fn update_rig(
    rig: &Path,
    camera: CameraId,
    k: Option<&Intrinsics>,
    pose: Option<(&Matrix3<f64>, &Vector3<f64>)>,
) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(rig)
        .with_context(|| format!("reading the rig file {}", rig.display()))?;
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .with_context(|| format!("rig file {}: not TOML", rig.display()))?;
    let name = section_name(camera);
    let Some(section) = doc.get_mut(name).and_then(|s| s.as_table_mut()) else {
        bail!(
            "rig file {} has no [{name}] section: copy deploy/rigs/sim.toml and start from it",
            rig.display()
        );
    };
    use toml_edit::{Array, value};
    if let Some(k) = k {
        section.remove("hfov-deg");
        section["width"] = value(i64::from(k.width));
        section["height"] = value(i64::from(k.height));
        for (key, v) in [("fx", k.fx), ("fy", k.fy), ("cx", k.cx), ("cy", k.cy)] {
            section[key] = value((v * 1e4).round() / 1e4);
        }
        let dist: Array = k.dist.iter().map(|v| (v * 1e6).round() / 1e6).collect();
        section["distortion"] = value(dist);
    }
    if let Some((r, t)) = pose {
        section.remove("look-at");
        let pos: Array = t.iter().map(|v| (v * 1e5).round() / 1e5).collect();
        section["position"] = value(pos);
        let mut rows = Array::new();
        for i in 0..3 {
            let row: Array = (0..3).map(|j| (r[(i, j)] * 1e9).round() / 1e9).collect();
            rows.push(row);
        }
        section["rotation"] = value(rows);
    }
    let out = doc.to_string();
    dualcam_model::rig::parse(&out, &rig.display().to_string()).map_err(|e| {
        anyhow::anyhow!(
            "the rig with the new [{name}] would not load, so {} is left as it was: {e}",
            rig.display()
        )
    })?;
    let tmp = rig.with_extension("toml.new");
    std::fs::write(&tmp, out).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, rig).with_context(|| format!("replacing {}", rig.display()))?;
    Ok(())
}

/// Writes OpenCV YAML (FileStorage) with the intrinsics, the RMS and the per-view errors.
pub fn write_opencv_yaml(path: &Path, c: &Calibration) -> anyhow::Result<()> {
    let k = &c.intrinsics;
    let mut fs = core::FileStorage::new(path.as_os_str(), core::FileStorage_Mode::WRITE as i32, "")
        .map_err(ocv)?;
    let m = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
        .map_err(ocv)?;
    let d = Mat::from_slice_2d(&[k.dist]).map_err(ocv)?;
    fs.write_i32("image_width", k.width as i32).map_err(ocv)?;
    fs.write_i32("image_height", k.height as i32).map_err(ocv)?;
    fs.write_mat("camera_matrix", &m).map_err(ocv)?;
    fs.write_mat("distortion_coefficients", &d).map_err(ocv)?;
    fs.write_f64("avg_reprojection_error", c.rms).map_err(ocv)?;
    let errs: Vec<f64> = c.per_view.iter().map(|v| v.1).collect();
    let e = Mat::from_slice(&errs)
        .map_err(ocv)?
        .try_clone()
        .map_err(ocv)?;
    fs.write_mat("per_view_reprojection_errors", &e)
        .map_err(ocv)?;
    fs.release().map_err(ocv)?;
    Ok(())
}

/// Writes ROS `camera_info` YAML (plumb_bob), as `camera_calibration` does.
pub fn write_ros_yaml(path: &Path, name: &str, k: &Intrinsics) -> anyhow::Result<()> {
    let list = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.8}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let text = format!(
        "image_width: {w}\nimage_height: {h}\ncamera_name: {name}\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [{km}]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [{d}]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\nprojection_matrix:\n  rows: 3\n  cols: 4\n  data: [{p}]\n",
        w = k.width,
        h = k.height,
        km = list(&[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
        d = list(&k.dist),
        p = list(&[
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0
        ]),
    );
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Reads OpenCV YAML (`camera_matrix` an opencv-matrix) or ROS camera_info YAML
/// (`camera_matrix: {rows, cols, data}`), or the camera's section of a rig file (`.toml`).
pub fn read_intrinsics(path: &Path, camera: CameraId) -> anyhow::Result<Intrinsics> {
    if path.extension().is_some_and(|e| e == "toml") {
        let rig = dualcam_model::rig::load(path)?;
        return Ok(match camera {
            CameraId::Ground => rig.rig.ground,
            CameraId::Onboard => rig.rig.onboard,
        });
    }
    let what = path.display().to_string();
    if !path.is_file() {
        bail!("{what} does not exist: give the YAML that `dualcam calibrate intrinsics` wrote");
    }
    // OpenCV's reader wants its own header; a ROS file has none
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {what}"))?;
    let body = if text.trim_start().starts_with("%YAML") {
        text.clone()
    } else {
        format!("%YAML:1.0\n---\n{text}")
    };
    let fs = core::FileStorage::new(
        &body,
        core::FileStorage_Mode::READ as i32 | core::FileStorage_Mode::MEMORY as i32,
        "",
    )
    .map_err(|e| anyhow::anyhow!("{what}: not YAML OpenCV can read: {e}"))?;
    let bad = |why: &str| {
        anyhow::anyhow!(
            "{what}: {why}; expected OpenCV YAML (camera_matrix, distortion_coefficients) or ROS camera_info YAML"
        )
    };
    let node = |name: &str| -> anyhow::Result<core::FileNode> {
        let n = fs.get(name).map_err(ocv)?;
        if n.is_none().map_err(ocv)? {
            return Err(bad(&format!("no {name}")));
        }
        Ok(n)
    };
    let values = |name: &str| -> anyhow::Result<Vec<f64>> {
        let n = node(name)?;
        if n.is_map().map_err(ocv)?
            && !n.get("data").map_err(ocv)?.is_none().map_err(ocv)?
            && n.get("dt").map_err(ocv)?.is_none().map_err(ocv)?
        {
            let data = n.get("data").map_err(ocv)?;
            return (0..data.size().map_err(ocv)? as i32)
                .map(|i| data.at(i).and_then(|v| v.real()).map_err(ocv))
                .collect();
        }
        let m = n
            .mat()
            .map_err(|e| bad(&format!("{name} is not a matrix ({e})")))?;
        let mut m64 = Mat::default();
        m.convert_to(&mut m64, core::CV_64F, 1.0, 0.0)
            .map_err(ocv)?;
        (0..m64.total() as i32)
            .map(|i| m64.at::<f64>(i).copied().map_err(ocv))
            .collect()
    };
    let int = |name: &str| -> anyhow::Result<u32> {
        let v = node(name)?.to_i32().map_err(ocv)?;
        u32::try_from(v)
            .ok()
            .filter(|v| (16..=8192).contains(v))
            .ok_or_else(|| bad(&format!("{name} {v} is not an image size")))
    };
    let km = values("camera_matrix")?;
    if km.len() != 9 {
        return Err(bad(&format!(
            "camera_matrix has {} values, not 9",
            km.len()
        )));
    }
    let d = values("distortion_coefficients")?;
    if !(4..=5).contains(&d.len()) {
        return Err(bad(&format!(
            "{} distortion coefficients; the rig takes k1 k2 p1 p2 [k3] (plumb_bob)",
            d.len()
        )));
    }
    let mut dist = [0.0; 5];
    dist[..d.len()].copy_from_slice(&d);
    let k = Intrinsics {
        width: int("image_width")?,
        height: int("image_height")?,
        fx: km[0],
        fy: km[4],
        cx: km[2],
        cy: km[5],
        dist,
    };
    if ![k.fx, k.fy].iter().all(|f| f.is_finite() && *f > 0.0)
        || ![k.cx, k.cy].iter().all(|c| c.is_finite())
        || dist.iter().any(|v| !v.is_finite())
    {
        return Err(bad(
            "the focal lengths must be positive and every value finite",
        ));
    }
    Ok(k)
}

/// The camera's frame into W (ground) or into B (on-board, given the vehicle's pose) from
/// one view of a board whose frame is `board` in W.
pub fn camera_pose(
    found: &Found,
    k: &Intrinsics,
    board: &Pose,
    vehicle: Option<&Pose>,
) -> anyhow::Result<(Pose, f64)> {
    let km = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
        .map_err(ocv)?;
    let d = Mat::from_slice(&k.dist)
        .map_err(ocv)?
        .try_clone()
        .map_err(ocv)?;
    let (object, corners) = (&found.object, &found.corners);
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    if !calib3d::solve_pnp(
        object,
        corners,
        &km,
        &d,
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_ITERATIVE,
    )
    .map_err(ocv)?
    {
        bail!("OpenCV's solvePnP found no pose of the board");
    }
    let mut projected = Vector::<Point2f>::new();
    calib3d::project_points(
        object,
        &rvec,
        &tvec,
        &km,
        &d,
        &mut projected,
        &mut core::no_array(),
        0.0,
    )
    .map_err(ocv)?;
    let rms = (projected
        .iter()
        .zip(corners.iter())
        .map(|(p, q)| f64::from((p.x - q.x).powi(2) + (p.y - q.y).powi(2)))
        .sum::<f64>()
        / corners.len() as f64)
        .sqrt();
    let mut rmat = Mat::default();
    calib3d::rodrigues(&rvec, &mut rmat, &mut core::no_array()).map_err(ocv)?;
    let mut r_cb = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            r_cb[(i, j)] = *rmat.at_2d::<f64>(i as i32, j as i32).map_err(ocv)?;
        }
    }
    let t_cb = Vector3::new(
        *tvec.at::<f64>(0).map_err(ocv)?,
        *tvec.at::<f64>(1).map_err(ocv)?,
        *tvec.at::<f64>(2).map_err(ocv)?,
    );
    // x_C = R_cb x_B + t_cb; x_W = R_wb x_B + t_wb  =>  x_W = R_wb R_cbᵀ (x_C − t_cb) + t_wb
    let (r_wb, t_wb) = board;
    let r_wc = r_wb * r_cb.transpose();
    let t_wc = t_wb - r_wc * t_cb;
    Ok(match vehicle {
        None => ((r_wc, t_wc), rms),
        Some((r_wv, t_wv)) => {
            let r_vc = r_wv.transpose() * r_wc;
            let t_vc = r_wv.transpose() * (t_wc - t_wv);
            ((r_vc, t_vc), rms)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drawn::{Look, chessboard};
    use rand::{Rng, SeedableRng};

    /// The camera the boards are drawn with: non-square pixels, an off-centre principal
    /// point, barrel distortion.
    fn truth() -> Intrinsics {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 522.0,
            fy: 516.0,
            cx: 324.5,
            cy: 236.0,
            dist: [-0.16, 0.035, 0.0, 0.0, 0.0],
        }
    }

    const BOARD: (u32, u32) = (9, 6);
    const SQUARE: f64 = 0.025;

    /// A board pose in the camera frame putting the board's `centre` (in its frame) at pixel
    /// (u, v), depth z, tilted by up to `tilt` degrees about x and y.
    fn pose_at(
        k: &Intrinsics,
        (u, v, z): (f64, f64, f64),
        centre: Vector3<f64>,
        rng: &mut impl Rng,
        tilt: f64,
    ) -> (Matrix3<f64>, Vector3<f64>) {
        let r = *Rotation3::from_euler_angles(
            rng.gen_range(-tilt..tilt).to_radians(),
            rng.gen_range(-tilt..tilt).to_radians(),
            rng.gen_range(-20.0f64..20.0).to_radians(),
        )
        .matrix();
        let ray = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0) * z;
        (r, ray - r * centre)
    }

    /// Views of the board spread over the image (its edges and corners too), each drawn with
    /// OpenCV, blurred and noised.
    fn views(k: &Intrinsics, n: usize, seed: u64) -> Vec<Mat> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let spots = [
            (0.5, 0.5),
            (0.25, 0.25),
            (0.75, 0.25),
            (0.25, 0.75),
            (0.75, 0.75),
            (0.5, 0.2),
            (0.5, 0.8),
            (0.2, 0.5),
            (0.8, 0.5),
        ];
        (0..n)
            .map(|i| {
                let (fu, fv) = spots[i % spots.len()];
                // a pose whose whole sheet is in the image, 8 px from its edges
                let (r, t) = loop {
                    let z = rng.gen_range(0.32..0.6);
                    let centre = Vector3::new(
                        f64::from(BOARD.0 - 1) * SQUARE / 2.0,
                        f64::from(BOARD.1 - 1) * SQUARE / 2.0,
                        0.0,
                    );
                    let (r, t) = pose_at(k, (fu * 640.0, fv * 480.0, z), centre, &mut rng, 45.0);
                    let (w, h) = (
                        f64::from(BOARD.0 + 1) * SQUARE,
                        f64::from(BOARD.1 + 1) * SQUARE,
                    );
                    let inside = [
                        (-2.0 * SQUARE, -2.0 * SQUARE),
                        (w, -2.0 * SQUARE),
                        (w, h),
                        (-2.0 * SQUARE, h),
                    ]
                    .iter()
                    .all(|&(x, y)| {
                        k.project(&(r * Vector3::new(x, y, 0.0) + t))
                            .is_some_and(|p| p.x > 8.0 && p.y > 8.0 && p.x < 632.0 && p.y < 472.0)
                    });
                    if inside {
                        break (r, t);
                    }
                };
                let look = Look {
                    blur: rng.gen_range(0.5..1.0),
                    noise: 2.0,
                    ..Look::even(1.0, seed * 100 + i as u64)
                };
                chessboard(k, BOARD, SQUARE, &r, &t, look).unwrap()
            })
            .collect()
    }

    const CHARUCO: Target = Target::Charuco {
        squares: (7, 5),
        square: 0.03,
        marker: 0.022,
        dictionary: Dictionary::D4x4_50,
    };

    fn draw_charuco(k: &Intrinsics, r: &Matrix3<f64>, t: &Vector3<f64>, look: Look) -> Mat {
        let Target::Charuco {
            squares,
            square,
            marker,
            dictionary,
        } = CHARUCO
        else {
            unreachable!()
        };
        crate::drawn::charuco(
            k,
            squares,
            square,
            marker,
            dictionary.opencv().0,
            r,
            t,
            look,
        )
        .unwrap()
    }

    /// Views of a ChArUco board with its centre all over the image, so that many hang
    /// out of it (the markers name the corners that are seen), drawn with OpenCV.
    fn charuco_views(k: &Intrinsics, n: usize, seed: u64) -> Vec<Mat> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let centre = Vector3::new(3.5 * 0.03, 2.5 * 0.03, 0.0);
        (0..n)
            .map(|i| {
                // one centre in each cell of a 6×5 grid over the whole image
                let (cu, cv) = ((i % 6) as f64, ((i / 6) % 5) as f64);
                let at = (
                    (cu + rng.gen_range(0.1..0.9)) / 6.0 * 640.0,
                    (cv + rng.gen_range(0.1..0.9)) / 5.0 * 480.0,
                    rng.gen_range(0.3..0.55),
                );
                let (r, t) = pose_at(k, at, centre, &mut rng, 40.0);
                let look = Look {
                    blur: rng.gen_range(0.5..1.0),
                    noise: 2.0,
                    ..Look::even(1.0, seed * 100 + i as u64)
                };
                draw_charuco(k, &r, &t, look)
            })
            .collect()
    }

    #[test]
    fn drawn_charuco_boards_calibrate_the_camera_where_a_chessboard_could_not_be_seen_whole() {
        let k = truth();
        let images = charuco_views(&k, 30, 7);
        let views = found_in(CHARUCO, &images);
        let all = 6 * 4;
        let partial = views.iter().filter(|v| v.found.ids.len() < all).count();
        assert!(
            views.len() >= 22,
            "the board found in {} of 30 views",
            views.len()
        );
        assert!(partial >= 6, "only {partial} views saw part of the board");
        // every corner found is where the board's own frame puts it: its id names it
        let c = calibrate(&views, (640, 480), 1.0, false).unwrap();
        let e = &c.intrinsics;
        let rel = |a: f64, b: f64| (a - b).abs() / b;
        eprintln!(
            "ChArUco: {} views ({partial} partial), RMS {:.3} px; fx {:.3} %, fy {:.3} %, cx {:.3} %, cy {:.3} %, k1 off {:.4}; corners in {:.0} % of the cells",
            c.per_view.len(),
            c.rms,
            100.0 * rel(e.fx, k.fx),
            100.0 * rel(e.fy, k.fy),
            100.0 * rel(e.cx, k.cx),
            100.0 * rel(e.cy, k.cy),
            (e.dist[0] - k.dist[0]).abs(),
            c.covered() * 100.0
        );
        for (got, want) in [(e.fx, k.fx), (e.fy, k.fy), (e.cx, k.cx), (e.cy, k.cy)] {
            assert!(rel(got, want) < 0.005, "{got} against {want}");
        }
        assert!((e.dist[0] - k.dist[0]).abs() < 0.01, "k1 {}", e.dist[0]);
        assert!(c.rms < 0.3, "RMS {}", c.rms);
        // boards hanging out of the image put corners into its corners
        assert!(c.covered() > 0.9, "{}", c.coverage_text());
        // the ground camera's pose from a ChArUco board held above it, half of it out of view
        let cam_in_w = (
            *Rotation3::from_euler_angles(-0.04, 0.06, -0.7).matrix(),
            Vector3::new(-0.01, 0.015, 0.0),
        );
        let board_in_w = rigid_of(&[0.08, 0.0, 0.45, 0.0, 0.0, 20.0]);
        let r_cw = cam_in_w.0.transpose();
        let (r_cb, t_cb) = (r_cw * board_in_w.0, r_cw * (board_in_w.1 - cam_in_w.1));
        let img = draw_charuco(&k, &r_cb, &t_cb, Look::even(1.0, 8));
        let found = Detector::new(CHARUCO)
            .unwrap()
            .find(&grey(&img), true)
            .unwrap()
            .expect("the board is seen");
        assert!(
            found.ids.len() < all,
            "the board was meant to be partly out of view"
        );
        let ((r, t), rms) = camera_pose(&found, &k, &board_in_w, None).unwrap();
        let angle = Rotation3::from_matrix(&(r.transpose() * cam_in_w.0))
            .angle()
            .to_degrees();
        eprintln!(
            "ground camera from {} ChArUco corners: {:.2} mm and {angle:.3}° off, {rms:.3} px",
            found.ids.len(),
            (t - cam_in_w.1).norm() * 1e3
        );
        assert!(
            (t - cam_in_w.1).norm() < 0.003 && angle < 0.3,
            "{t} {angle}"
        );
    }

    fn grey(bgr: &Mat) -> Mat {
        let mut g = Mat::default();
        imgproc::cvt_color(bgr, &mut g, imgproc::COLOR_BGR2GRAY, 0).unwrap();
        g
    }

    const CHESSBOARD: Target = Target::Chessboard {
        corners: BOARD,
        square: SQUARE,
    };

    fn found_in(target: Target, images: &[Mat]) -> Vec<View> {
        let d = Detector::new(target).unwrap();
        images
            .iter()
            .enumerate()
            .filter_map(|(frame, m)| {
                d.find(&grey(m), false)
                    .unwrap()
                    .map(|found| View { frame, found })
            })
            .collect()
    }

    fn found(images: &[Mat]) -> Vec<View> {
        found_in(CHESSBOARD, images)
    }

    #[test]
    fn drawn_chessboards_give_back_the_camera_they_were_drawn_with() {
        let k = truth();
        let images = views(&k, 32, 1);
        let views = found(&images);
        assert!(
            views.len() >= 22,
            "the board found in {} of 32 views",
            views.len()
        );
        let c = calibrate(&views, (640, 480), 1.0, false).unwrap();
        let e = &c.intrinsics;
        let rel = |a: f64, b: f64| (a - b).abs() / b;
        eprintln!(
            "calibrated from {} views: RMS {:.3} px; fx {:.2} ({:.3} %) fy {:.2} ({:.3} %) cx {:.2} ({:.3} %) cy {:.2} ({:.3} %) k1 {:.4} (off {:.4}) k2 {:.4}; corners in {:.0} % of the cells",
            c.per_view.len(),
            c.rms,
            e.fx,
            100.0 * rel(e.fx, k.fx),
            e.fy,
            100.0 * rel(e.fy, k.fy),
            e.cx,
            100.0 * rel(e.cx, k.cx),
            e.cy,
            100.0 * rel(e.cy, k.cy),
            e.dist[0],
            (e.dist[0] - k.dist[0]).abs(),
            e.dist[1],
            c.covered() * 100.0
        );
        eprintln!("standard deviations: {:?}", c.sigma);
        for (got, want) in [(e.fx, k.fx), (e.fy, k.fy), (e.cx, k.cx), (e.cy, k.cy)] {
            assert!(rel(got, want) < 0.005, "{got} against {want}");
        }
        assert!((e.dist[0] - k.dist[0]).abs() < 0.01, "k1 {}", e.dist[0]);
        assert!(c.rms < 0.3, "RMS {}", c.rms);
        assert!(c.dropped.is_empty(), "{:?}", c.dropped);
        assert!(c.covered() > 0.6, "{}", c.coverage_text());
    }

    #[test]
    fn a_view_from_another_camera_is_dropped_and_too_few_views_are_refused() {
        let k = truth();
        let mut views = found(&views(&k, 10, 2));
        // a view whose corners were mis-detected by a few pixels (a blurred frame, a corner
        // caught on a reflection)
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut found = views[0].found.clone();
        for i in 0..found.corners.len() {
            let mut p = found.corners.get(i).unwrap();
            p.x += rng.gen_range(-3.0..3.0);
            p.y += rng.gen_range(-3.0..3.0);
            found.corners.set(i, p).unwrap();
        }
        views.push(View { frame: 99, found });
        let c = calibrate(&views, (640, 480), 1.0, false).unwrap();
        assert_eq!(
            c.dropped.first().map(|d| d.0),
            Some(99),
            "{:?} {:?}",
            c.dropped,
            c.per_view
        );
        assert!((c.intrinsics.fx - k.fx).abs() / k.fx < 0.01);
        let e = calibrate(&views[..4], (640, 480), 1.0, false).unwrap_err();
        assert!(e.to_string().contains("only 4 usable views"), "{e}");
    }

    #[test]
    fn both_yaml_formats_round_trip_and_the_rig_section_is_written_in_place() {
        let dir = tempfile::tempdir().unwrap();
        let k = truth();
        let c = Calibration {
            intrinsics: k,
            rms: 0.12,
            per_view: vec![(0, 0.1), (3, 0.14)],
            dropped: vec![],
            coverage: [[1; 8]; 6],
            sigma: [0.0; 5],
        };
        let cv = dir.path().join("ground.yaml");
        let ros = dir.path().join("ground-camera_info.yaml");
        write_opencv_yaml(&cv, &c).unwrap();
        write_ros_yaml(&ros, "ground", &k).unwrap();
        for f in [&cv, &ros] {
            let back = read_intrinsics(f, CameraId::Ground).unwrap();
            for (a, b) in [
                (back.fx, k.fx),
                (back.fy, k.fy),
                (back.cx, k.cx),
                (back.cy, k.cy),
                (back.dist[0], k.dist[0]),
                (back.dist[1], k.dist[1]),
            ] {
                assert!((a - b).abs() < 1e-6, "{}: {a} against {b}", f.display());
            }
            assert_eq!((back.width, back.height), (640, 480));
        }
        // bad files are refused with the file named
        let bad = dir.path().join("bad.yaml");
        std::fs::write(&bad, "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 2, 3]\n").unwrap();
        let e = read_intrinsics(&bad, CameraId::Ground)
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.yaml") && e.contains("3 values"), "{e}");
        let e = read_intrinsics(&dir.path().join("none.yaml"), CameraId::Ground)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("none.yaml") && e.contains("does not exist"),
            "{e}"
        );
        // the rig: the section's keys replaced, the comments and the rest kept, and it loads
        let rig = dir.path().join("rig.toml");
        let original = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/rigs/sim.toml"
        ))
        .unwrap();
        std::fs::write(&rig, &original).unwrap();
        let r = *Rotation3::from_euler_angles(0.1, -0.05, 0.3).matrix();
        update_rig(
            &rig,
            CameraId::Ground,
            Some(&k),
            Some((&r, &Vector3::new(0.002, -0.001, 0.003))),
        )
        .unwrap();
        let text = std::fs::read_to_string(&rig).unwrap();
        assert!(
            text.contains("# A1, like the paper's Sony EVI-D30")
                && !text.contains("hfov-deg = 48.8"),
            "{text}"
        );
        let loaded = dualcam_model::rig::load(&rig).unwrap();
        assert!(
            (loaded.rig.ground.fx - k.fx).abs() < 1e-3
                && (loaded.rig.ground.dist[0] - k.dist[0]).abs() < 1e-6
        );
        assert!((loaded.rig.ground_in_world.rotation - r).abs().max() < 1e-8);
        assert_eq!(
            loaded.rig.onboard,
            dualcam_model::rig::RigFile::default().rig.onboard
        );
        // a pose the rig refuses (the ground camera looking down) leaves the file as it was
        let down = *Rotation3::from_euler_angles(std::f64::consts::PI, 0.0, 0.0).matrix();
        let e = update_rig(
            &rig,
            CameraId::Ground,
            None,
            Some((&down, &Vector3::zeros())),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("left as it was"), "{e}");
        assert_eq!(std::fs::read_to_string(&rig).unwrap(), text);
    }

    #[test]
    fn the_ground_cameras_pose_and_the_onboard_mounting_come_from_a_board_at_a_known_place() {
        let k = truth();
        // the ground camera: tilted a little, 2 cm off the origin; the board held 0.5 m
        // above it, facing down at it
        let cam_in_w = (
            *Rotation3::from_euler_angles(0.05, -0.08, 0.4).matrix(),
            Vector3::new(0.02, -0.01, 0.0),
        );
        // (its z into it: up, away from the camera that sees its face)
        let board_in_w = rigid_of(&[-0.1, -0.06, 0.5, 0.0, 0.0, 0.0]);
        let (r_cw, t_cw) = (
            cam_in_w.0.transpose(),
            -(cam_in_w.0.transpose() * cam_in_w.1),
        );
        let (r_cb, t_cb) = (r_cw * board_in_w.0, r_cw * board_in_w.1 + t_cw);
        let img = chessboard(&k, BOARD, SQUARE, &r_cb, &t_cb, Look::even(1.0, 5)).unwrap();
        let d = Detector::new(CHESSBOARD).unwrap();
        let found = d
            .find(&grey(&img), true)
            .unwrap()
            .expect("the board is seen");
        let ((r, t), rms) = camera_pose(&found, &k, &board_in_w, None).unwrap();
        let angle = Rotation3::from_matrix(&(r.transpose() * cam_in_w.0))
            .angle()
            .to_degrees();
        eprintln!(
            "ground camera: {:.2} mm and {angle:.3}° off, corners reproject within {rms:.3} px",
            (t - cam_in_w.1).norm() * 1e3
        );
        assert!(
            (t - cam_in_w.1).norm() < 0.003 && angle < 0.3,
            "{t} {angle}"
        );
        // the on-board camera: mounted under the body, looking down; the vehicle at a known
        // pose above a board on the floor
        let mount = (
            *Rotation3::from_euler_angles(std::f64::consts::PI + 0.03, 0.02, 0.1).matrix(),
            Vector3::new(0.0, 0.01, -0.04),
        );
        let vehicle = rigid_of(&[0.1, -0.06, 0.45, 2.0, -3.0, 30.0]);
        // face up on the floor: its z into the floor
        let board = rigid_of(&[0.0, 0.0, 0.0, 180.0, 0.0, 10.0]);
        let cam = (vehicle.0 * mount.0, vehicle.0 * mount.1 + vehicle.1);
        let (r_cw, t_cw) = (cam.0.transpose(), -(cam.0.transpose() * cam.1));
        let img = chessboard(
            &k,
            BOARD,
            SQUARE,
            &(r_cw * board.0),
            &(r_cw * board.1 + t_cw),
            Look::even(1.0, 6),
        )
        .unwrap();
        let found = d
            .find(&grey(&img), true)
            .unwrap()
            .expect("the board is seen");
        let ((r, t), _) = camera_pose(&found, &k, &board, Some(&vehicle)).unwrap();
        let angle = Rotation3::from_matrix(&(r.transpose() * mount.0))
            .angle()
            .to_degrees();
        eprintln!(
            "on-board mounting: {:.2} mm and {angle:.3}° off",
            (t - mount.1).norm() * 1e3
        );
        assert!((t - mount.1).norm() < 0.003 && angle < 0.3, "{t} {angle}");
    }
}
