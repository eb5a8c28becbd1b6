//! Test images the project did not render: scenes drawn with OpenCV's own primitives
//! (anti-aliased filled circles at sub-pixel centres, rectangles), on a textured background,
//! under lighting levels and steps, blurred by OpenCV and with sensor noise added. The
//! tracker and the colour tables are checked on these (issue 18), independently of the
//! simulator's renderer.

use opencv::core::{self, Mat, Point, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use rand::{Rng, SeedableRng};

/// A disc to draw: centre and radius in px, colour as RGB.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawnDisc {
    pub x: f64,
    pub y: f64,
    pub r: f64,
    pub rgb: (u8, u8, u8),
    /// The layout class it belongs to (index into the layout's blobs).
    pub class: u8,
    /// Covered by a grey box from this fraction of its diameter on, across x: 0.4 hides the
    /// right 60 % of the diameter.
    pub cut: Option<f64>,
}

/// How the scene is lit and seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Look {
    /// Gain on the left of `split`, and on the right of it.
    pub gain: (f64, f64),
    /// The column where the lighting steps.
    pub split: f64,
    /// Gaussian blur, px (0: none).
    pub blur: f64,
    /// Sensor noise, code values rms.
    pub noise: f64,
    pub seed: u64,
}

impl Look {
    /// Even lighting at `gain`, slight blur and noise.
    pub fn even(gain: f64, seed: u64) -> Self {
        Self {
            gain: (gain, gain),
            split: 0.0,
            blur: 1.0,
            noise: 2.5,
            seed,
        }
    }
}

/// OpenCV's drawing shift: coordinates in 1/16 px.
const SHIFT: i32 = 4;

/// A 640×480 BGR scene: a grey textured background (smooth blotches, lines and boxes of low
/// saturation), the discs, the lighting, OpenCV's Gaussian blur and the noise.
pub fn scene(discs: &[DrawnDisc], look: Look) -> opencv::Result<Mat> {
    let (w, h) = (640, 480);
    let mut rng = rand::rngs::StdRng::seed_from_u64(look.seed);
    // blotches: a coarse random grid, resized smoothly
    let mut coarse = Mat::new_rows_cols_with_default(12, 16, core::CV_8UC3, Scalar::all(0.0))?;
    for px in coarse.data_typed_mut::<core::Vec3b>()? {
        let grey: u8 = rng.gen_range(70..=180);
        let tint = |rng: &mut rand::rngs::StdRng| grey.saturating_add_signed(rng.gen_range(-8..=8));
        *px = core::Vec3b::from([tint(&mut rng), tint(&mut rng), tint(&mut rng)]);
    }
    let mut img = Mat::default();
    imgproc::resize(
        &coarse,
        &mut img,
        Size::new(w, h),
        0.0,
        0.0,
        imgproc::INTER_CUBIC,
    )?;
    for _ in 0..25 {
        let grey = f64::from(rng.gen_range(40u8..=220));
        let a = Point::new(rng.gen_range(0..w), rng.gen_range(0..h));
        if rng.gen_bool(0.5) {
            let b = Point::new(rng.gen_range(0..w), rng.gen_range(0..h));
            imgproc::line(
                &mut img,
                a,
                b,
                Scalar::all(grey),
                rng.gen_range(1..4),
                imgproc::LINE_AA,
                0,
            )?;
        } else {
            let r = Rect::new(a.x, a.y, rng.gen_range(5..60), rng.gen_range(5..60));
            imgproc::rectangle(&mut img, r, Scalar::all(grey), -1, imgproc::LINE_8, 0)?;
        }
    }
    // discs at sub-pixel centres (OpenCV's shift: coordinates in 1/16 px)
    let fx = |v: f64| (v * 16.0).round() as i32;
    for d in discs {
        let (r, g, b) = d.rgb;
        let colour = Scalar::new(f64::from(b), f64::from(g), f64::from(r), 0.0);
        imgproc::circle(
            &mut img,
            Point::new(fx(d.x), fx(d.y)),
            fx(d.r),
            colour,
            -1,
            imgproc::LINE_AA,
            SHIFT,
        )?;
        if let Some(cut) = d.cut {
            // an occluder: a grey box over the right part of the disc
            // (no farther than 4 px beyond the disc, to hide nothing else)
            let x0 = (d.x - d.r + 2.0 * d.r * cut).round() as i32;
            let x1 = (d.x + d.r + 4.0).ceil() as i32;
            let y0 = (d.y - d.r - 4.0).floor() as i32;
            let side = (2.0 * d.r + 8.0).ceil() as i32;
            let hide = Rect::new(x0, y0, x1 - x0, side);
            imgproc::rectangle(&mut img, hide, Scalar::all(128.0), -1, imgproc::LINE_8, 0)?;
        }
    }
    finish(img, &look, &mut rng)
}

/// OpenCV's Gaussian blur, then the lighting and the noise on the code values.
fn finish(mut img: Mat, look: &Look, rng: &mut rand::rngs::StdRng) -> opencv::Result<Mat> {
    let w = img.cols();
    if look.blur > 0.0 {
        let mut blurred = Mat::default();
        imgproc::gaussian_blur(
            &img,
            &mut blurred,
            Size::new(0, 0),
            look.blur,
            look.blur,
            core::BORDER_REFLECT,
        )?;
        img = blurred;
    }
    // lighting and noise on the code values
    let normal = rand_distr::Normal::new(0.0, look.noise.max(1e-9)).expect("a positive rms");
    let cols = w as usize;
    for (i, px) in img.data_typed_mut::<core::Vec3b>()?.iter_mut().enumerate() {
        let gain = if ((i % cols) as f64) < look.split {
            look.gain.0
        } else {
            look.gain.1
        };
        for c in px.iter_mut() {
            let n: f64 = rng.sample(normal);
            *c = (f64::from(*c) * gain + n).round().clamp(0.0, 255.0) as u8;
        }
    }
    Ok(img)
}

/// The scene as the camera service carries it: YUYV (via the `file:` source's conversion).
pub fn yuyv(img: &Mat) -> Vec<u8> {
    let (w, h) = (img.cols() as usize, img.rows() as usize);
    let mut out = vec![0u8; w * h * 2];
    dualcam_camera::yuv::bgr_to_yuyv(
        img.data_bytes().expect("a continuous BGR image"),
        w,
        h,
        &mut out,
    );
    out
}

/// Six discs, one per layout colour, of the radii given, at random places that keep them
/// apart and inside the frame.
pub fn layout_discs(radii: &[f64; 6], rng: &mut impl Rng) -> Vec<DrawnDisc> {
    let layout = dualcam_model::camera::Layout::paper();
    let mut out: Vec<DrawnDisc> = Vec::new();
    for (i, b) in layout.blobs.iter().enumerate() {
        let r = radii[i];
        loop {
            let x = rng.gen_range(r + 8.0..640.0 - r - 8.0);
            let y = rng.gen_range(r + 8.0..480.0 - r - 8.0);
            if out
                .iter()
                .all(|o| (o.x - x).hypot(o.y - y) > o.r + r + 20.0)
            {
                out.push(DrawnDisc {
                    x,
                    y,
                    r,
                    rgb: (b.rgb.0, b.rgb.1, b.rgb.2),
                    class: i as u8,
                    cut: None,
                });
                break;
            }
        }
    }
    out
}

/// A board's plane seen by a camera: polygons on the plane (metres, z = 0 in the board's
/// frame) projected through OpenCV's `projectPoints` (the distortion included), each edge
/// split into 16 pieces, filled at 4×4 samples per pixel (OpenCV's anti-aliased fill widens
/// small polygons by its outline, which closes a marker's white cells), averaged down by
/// OpenCV's area resampling and laid over a grey textured background by their coverage.
struct BoardView {
    km: Mat,
    dist: Mat,
    rvec: Mat,
    tvec: Mat,
    background: Mat,
    /// The board's grey levels and where it covers, at 4× the resolution.
    board: Mat,
    cover: Mat,
}

/// Samples per pixel along each axis.
const SUPER: i32 = 4;

impl BoardView {
    fn new(
        k: &dualcam_model::camera::Intrinsics,
        r_cb: &nalgebra::Matrix3<f64>,
        t_cb: &nalgebra::Vector3<f64>,
        look: Look,
    ) -> opencv::Result<Self> {
        let km = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])?;
        let dist = Mat::from_slice(&k.dist)?.try_clone()?;
        let rot = Mat::from_slice_2d(&[
            [r_cb[(0, 0)], r_cb[(0, 1)], r_cb[(0, 2)]],
            [r_cb[(1, 0)], r_cb[(1, 1)], r_cb[(1, 2)]],
            [r_cb[(2, 0)], r_cb[(2, 1)], r_cb[(2, 2)]],
        ])?;
        let mut rvec = Mat::default();
        opencv::calib3d::rodrigues(&rot, &mut rvec, &mut core::no_array())?;
        let tvec = Mat::from_slice(&[t_cb.x, t_cb.y, t_cb.z])?.try_clone()?;
        let background = scene(
            &[],
            Look {
                blur: 0.0,
                noise: 0.0,
                gain: (1.0, 1.0),
                ..look
            },
        )?;
        let (w, h) = (background.cols() * SUPER, background.rows() * SUPER);
        let zeros = || Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, Scalar::all(0.0));
        Ok(Self {
            km,
            dist,
            rvec,
            tvec,
            background,
            board: zeros()?,
            cover: zeros()?,
        })
    }

    /// A quadrilateral of the board plane as points of the 4× canvas, in 1/16 of its pixels.
    fn polygon(&self, corners: [(f64, f64); 4]) -> opencv::Result<core::Vector<Point>> {
        use opencv::core::{Point2f, Point3f, Vector};
        let mut pts = Vector::<Point3f>::new();
        for i in 0..4 {
            let (a, b) = (corners[i], corners[(i + 1) % 4]);
            for s in 0..16 {
                let f = f64::from(s) / 16.0;
                pts.push(Point3f::new(
                    (a.0 + (b.0 - a.0) * f) as f32,
                    (a.1 + (b.1 - a.1) * f) as f32,
                    0.0,
                ));
            }
        }
        let mut img = Vector::<Point2f>::new();
        opencv::calib3d::project_points(
            &pts,
            &self.rvec,
            &self.tvec,
            &self.km,
            &self.dist,
            &mut img,
            &mut core::no_array(),
            0.0,
        )?;
        // pixel centres at integers: the canvas pixel (i, j) covers [i/4 − ½, (i+1)/4 − ½)
        let scale = f64::from(SUPER) * 16.0;
        let offset = (f64::from(SUPER) - 1.0) / 2.0 * 16.0;
        Ok(img
            .iter()
            .map(|p| {
                Point::new(
                    (f64::from(p.x) * scale + offset).round() as i32,
                    (f64::from(p.y) * scale + offset).round() as i32,
                )
            })
            .collect())
    }

    /// Fills the quadrilaterals with one grey level.
    fn fill(&mut self, quads: &[[(f64, f64); 4]], grey: f64) -> opencv::Result<()> {
        let polys = quads
            .iter()
            .map(|q| self.polygon(*q))
            .collect::<opencv::Result<core::Vector<core::Vector<Point>>>>()?;
        for (canvas, value) in [(&mut self.board, grey), (&mut self.cover, 255.0)] {
            imgproc::fill_poly(
                canvas,
                &polys,
                Scalar::all(value),
                imgproc::LINE_8,
                SHIFT,
                Point::new(0, 0),
            )?;
        }
        Ok(())
    }

    fn finish(self, look: &Look) -> opencv::Result<Mat> {
        let size = Size::new(self.background.cols(), self.background.rows());
        let (mut board, mut cover) = (Mat::default(), Mat::default());
        imgproc::resize(&self.board, &mut board, size, 0.0, 0.0, imgproc::INTER_AREA)?;
        imgproc::resize(&self.cover, &mut cover, size, 0.0, 0.0, imgproc::INTER_AREA)?;
        let mut img = self.background;
        let (g, m) = (board.data_bytes()?, cover.data_bytes()?);
        for (i, px) in img.data_typed_mut::<core::Vec3b>()?.iter_mut().enumerate() {
            // the board's grey was painted only where it covers: its mean there is g / m
            let m = f64::from(m[i]) / 255.0;
            if m > 0.0 {
                let grey = f64::from(g[i]) / m;
                for c in px.iter_mut() {
                    *c = (f64::from(*c) * (1.0 - m) + grey * m)
                        .round()
                        .clamp(0.0, 255.0) as u8;
                }
            }
        }
        finish(
            img,
            look,
            &mut rand::rngs::StdRng::seed_from_u64(look.seed ^ 0x5eed),
        )
    }
}

/// The square of side `s` at (x0, y0) on a board plane.
fn square_at(x0: f64, y0: f64, s: f64) -> [(f64, f64); 4] {
    [(x0, y0), (x0 + s, y0), (x0 + s, y0 + s), (x0, y0 + s)]
}

/// Grey levels of a printed board's paper and ink.
const PAPER: f64 = 235.0;
const INK: f64 = 25.0;

/// A chessboard of `board` inner corners and `square` m squares seen by a camera `k` (its
/// distortion included) with the board's frame at `r_cb`, `t_cb` in the camera's (x_C =
/// R·x_B + t), on a white sheet one square wider all round, on a grey textured background,
/// then blurred and noised as `look` says.
pub fn chessboard(
    k: &dualcam_model::camera::Intrinsics,
    board: (u32, u32),
    square: f64,
    r_cb: &nalgebra::Matrix3<f64>,
    t_cb: &nalgebra::Vector3<f64>,
    look: Look,
) -> opencv::Result<Mat> {
    let mut v = BoardView::new(k, r_cb, t_cb, look)?;
    let (cols, rows) = (f64::from(board.0 + 1), f64::from(board.1 + 1));
    // squares span (−1..cols)·s by (−1..rows)·s from the first inner corner; the sheet one more
    v.fill(
        &[[
            (-2.0 * square, -2.0 * square),
            (cols * square, -2.0 * square),
            (cols * square, rows * square),
            (-2.0 * square, rows * square),
        ]],
        PAPER,
    )?;
    let mut black = Vec::new();
    for r in 0..=board.1 {
        for c in 0..=board.0 {
            if (r + c) % 2 == 0 {
                let (x0, y0) = ((f64::from(c) - 1.0) * square, (f64::from(r) - 1.0) * square);
                black.push(square_at(x0, y0, square));
            }
        }
    }
    v.fill(&black, INK)?;
    v.finish(&look)
}

/// A ChArUco board (OpenCV's `CharucoBoard` of `squares` COLSxROWS, markers of `marker` m
/// from the predefined dictionary `dictionary`) seen as [`chessboard`] sees its board, in
/// OpenCV's own board frame. The markers' bits come from OpenCV's `drawMarker`, their
/// places from the board's object points; each black cell is drawn as a polygon.
#[allow(clippy::too_many_arguments)]
pub fn charuco(
    k: &dualcam_model::camera::Intrinsics,
    squares: (u32, u32),
    square: f64,
    marker: f64,
    dictionary: i32,
    r_cb: &nalgebra::Matrix3<f64>,
    t_cb: &nalgebra::Vector3<f64>,
    look: Look,
) -> opencv::Result<Mat> {
    use opencv::aruco;
    use opencv::prelude::{BoardTraitConst, DictionaryTraitConst};
    let dict = aruco::get_predefined_dictionary_i32(dictionary)?;
    let board = aruco::CharucoBoard::create(
        squares.0 as i32,
        squares.1 as i32,
        square as f32,
        marker as f32,
        &dict,
    )?;
    let mut v = BoardView::new(k, r_cb, t_cb, look)?;
    let (w, h) = (f64::from(squares.0) * square, f64::from(squares.1) * square);
    v.fill(
        &[[
            (-square, -square),
            (w + square, -square),
            (w + square, h + square),
            (-square, h + square),
        ]],
        PAPER,
    )?;
    let objects = board.obj_points();
    let ids = board.ids();
    let centres: Vec<(f64, f64)> = objects
        .iter()
        .map(|q| {
            let (sx, sy) = q.iter().fold((0.0, 0.0), |a, p| {
                (a.0 + f64::from(p.x), a.1 + f64::from(p.y))
            });
            (sx / 4.0, sy / 4.0)
        })
        .collect();
    // the squares without a marker are black
    let mut black = Vec::new();
    for r in 0..squares.1 {
        for c in 0..squares.0 {
            let (x0, y0) = (f64::from(c) * square, f64::from(r) * square);
            let holds = centres
                .iter()
                .any(|&(x, y)| x > x0 && x < x0 + square && y > y0 && y < y0 + square);
            if !holds {
                black.push(square_at(x0, y0, square));
            }
        }
    }
    // each marker: its cells (one border cell all round) mapped onto its four corners
    let cells = dict.marker_size() + 2;
    for (q, id) in objects.iter().zip(ids.iter()) {
        let mut bits = Mat::default();
        aruco::draw_marker(&dict, id, cells, &mut bits, 1)?;
        let p = |i: usize| {
            let c = q.get(i).expect("four corners");
            (f64::from(c.x), f64::from(c.y))
        };
        let (c0, c1, c3) = (p(0), p(1), p(3));
        let at = |u: f64, v: f64| {
            (
                c0.0 + u * (c1.0 - c0.0) + v * (c3.0 - c0.0),
                c0.1 + u * (c1.1 - c0.1) + v * (c3.1 - c0.1),
            )
        };
        let n = f64::from(cells);
        for row in 0..cells {
            for col in 0..cells {
                if *bits.at_2d::<u8>(row, col)? < 128 {
                    let (u, vv) = (f64::from(col) / n, f64::from(row) / n);
                    let d = 1.0 / n;
                    black.push([at(u, vv), at(u + d, vv), at(u + d, vv + d), at(u, vv + d)]);
                }
            }
        }
    }
    v.fill(&black, INK)?;
    v.finish(&look)
}

/// Writes `frames` as an MJPG AVI (OpenCV's own encoder, always built in).
pub fn write_video(path: &std::path::Path, frames: &[Mat]) -> opencv::Result<()> {
    use opencv::videoio::{VideoWriter, VideoWriterTrait, VideoWriterTraitConst};
    let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G')?;
    let mut v = VideoWriter::new(path.as_os_str(), fourcc, 30.0, Size::new(640, 480), true)?;
    assert!(v.is_opened()?, "OpenCV cannot write {}", path.display());
    for f in frames {
        v.write(f)?;
    }
    v.release()
}
