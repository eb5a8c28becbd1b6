//! The OpenCV reference tracker, for tests and the benchmark: the colour classes as boxes
//! (`ColorTable::boxes`), `inRange` per class on a YUV image, then
//! `connectedComponentsWithStats` (4-connectivity), the class's minimum area, the border rule
//! and the largest component per class — the usual way to write a blob tracker with OpenCV.
//!
//! The YUV image is built from the YUYV bytes with OpenCV's `split`, a `reshape` of the
//! interleaved chroma plane, a nearest-neighbour `resize` and `merge`, so that both trackers
//! see the same (Y, U, V) per pixel. (OpenCV 4.6's `cvtColor` has no YUYV → YUV 4:4:4 code;
//! going through BGR with `COLOR_YUV2BGR_YUYV` then `COLOR_BGR2YUV` would change the values,
//! since the first is limited range and the second full range, and cost two conversions
//! more, so the baseline would be both wrong and slower than it need be.)
//!
//! The baseline has no shape test: its regions carry `fill` = NaN.

use opencv::core::{self, Mat, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{Result, imgproc};

use crate::cmvision::{FrameError, Region, Tracker};
use crate::table::ColorTable;

/// The OpenCV tracker.
pub struct Baseline {
    boxes: Vec<Option<(Scalar, Scalar)>>,
    min_area: Vec<u32>,
    max_per_class: usize,
    planes: Vector<Mat>,
    chroma: Vector<Mat>,
    u_full: Mat,
    v_full: Mat,
    yuv: Mat,
    mask: Mat,
    labels: Mat,
    stats: Mat,
    centroids: Mat,
}

/// A failure of the baseline: a refused frame, or an OpenCV error.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    #[error(transparent)]
    Frame(#[from] FrameError),
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

impl Baseline {
    /// A baseline for the classes of `table`.
    pub fn new(table: &ColorTable, max_per_class: usize) -> Self {
        let boxes = table
            .boxes()
            .into_iter()
            .map(|b| {
                b.map(|(lo, hi)| {
                    let s = |v: [u8; 3]| {
                        Scalar::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]), 0.0)
                    };
                    (s(lo), s(hi))
                })
            })
            .collect();
        Self {
            boxes,
            min_area: table.classes.iter().map(|c| c.min_area.max(1)).collect(),
            max_per_class: max_per_class.max(1),
            planes: Vector::new(),
            chroma: Vector::new(),
            u_full: Mat::default(),
            v_full: Mat::default(),
            yuv: Mat::default(),
            mask: Mat::default(),
            labels: Mat::default(),
            stats: Mat::default(),
            centroids: Mat::default(),
        }
    }

    /// Tracks one YUYV frame.
    pub fn track(
        &mut self,
        data: &[u8],
        width: u32,
        height: u32,
        stride: u32,
    ) -> Result<Vec<Region>, BaselineError> {
        Tracker::check_frame(
            dualcam_ipc::PIXEL_FORMAT_YUYV,
            width,
            height,
            stride,
            data.len(),
        )?;
        let (w, h) = (width as i32, height as i32);
        // SAFETY: the Mat borrows `data` (checked above to hold stride × height bytes) only
        // inside this call and is never written through.
        let src = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                h,
                w,
                core::CV_8UC2,
                data.as_ptr() as *mut _,
                stride as usize,
            )?
        };
        core::split(&src, &mut self.planes)?;
        let uv = self.planes.get(1)?;
        let uv2 = uv.reshape(2, h)?;
        core::split(&uv2, &mut self.chroma)?;
        let size = Size::new(w, h);
        imgproc::resize(
            &self.chroma.get(0)?,
            &mut self.u_full,
            size,
            0.0,
            0.0,
            imgproc::INTER_NEAREST,
        )?;
        imgproc::resize(
            &self.chroma.get(1)?,
            &mut self.v_full,
            size,
            0.0,
            0.0,
            imgproc::INTER_NEAREST,
        )?;
        let mut yuv_planes = Vector::<Mat>::new();
        yuv_planes.push(self.planes.get(0)?);
        yuv_planes.push(self.u_full.clone());
        yuv_planes.push(self.v_full.clone());
        core::merge(&yuv_planes, &mut self.yuv)?;
        let mut out = Vec::new();
        for (class, b) in self.boxes.iter().enumerate() {
            let Some((lo, hi)) = b else { continue };
            core::in_range(&self.yuv, lo, hi, &mut self.mask)?;
            let n = imgproc::connected_components_with_stats(
                &self.mask,
                &mut self.labels,
                &mut self.stats,
                &mut self.centroids,
                4,
                core::CV_32S,
            )?;
            let mut found = Vec::new();
            for i in 1..n {
                let s = |c: i32| -> Result<i32> { Ok(*self.stats.at_2d::<i32>(i, c)?) };
                let (left, top, bw, bh, area) = (
                    s(imgproc::CC_STAT_LEFT)?,
                    s(imgproc::CC_STAT_TOP)?,
                    s(imgproc::CC_STAT_WIDTH)?,
                    s(imgproc::CC_STAT_HEIGHT)?,
                    s(imgproc::CC_STAT_AREA)?,
                );
                if (area as u32) < self.min_area[class] {
                    continue;
                }
                if left == 0 || top == 0 || left + bw == w || top + bh == h {
                    continue;
                }
                found.push(Region {
                    class: class as u8,
                    area: area as u32,
                    u: *self.centroids.at_2d::<f64>(i, 0)?,
                    v: *self.centroids.at_2d::<f64>(i, 1)?,
                    bbox: [
                        left as u16,
                        top as u16,
                        (left + bw - 1) as u16,
                        (top + bh - 1) as u16,
                    ],
                    fill: f64::NAN,
                    asymmetry: f64::NAN,
                    occluded: false,
                });
            }
            found.sort_by_key(|r| std::cmp::Reverse(r.area));
            found.truncate(self.max_per_class);
            out.extend(found);
        }
        out.truncate(dualcam_ipc::MAX_BLOBS);
        Ok(out)
    }
}
