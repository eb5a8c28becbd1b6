//! Frame sources of the camera process other than the simulator: a V4L2 device and a file
//! (a video, or a directory of images), both through OpenCV, both delivering 640×480 (or
//! smaller) YUYV.
//!
//! - `v4l2:/dev/videoN` goes to the kernel's API directly ([`crate::v4l2`]): YUYV at the
//!   rig's size if the camera offers it, else MJPG decoded; the rate given; exposure, gain and
//!   white balance locked; the capture stamp from the buffer's CLOCK_MONOTONIC timestamp and
//!   the frames the driver dropped from its sequence numbers.
//! - `file:PATH` plays a video at its own frame rate (or the one given), or the images of a
//!   directory in name order (any format OpenCV reads) at 30 Hz or the rate given; `--loop`
//!   starts again at the end.

use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};

use crate::yuv::bgr_to_yuyv;

/// Where frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// The simulated camera.
    Sim,
    /// A V4L2 device.
    V4l2(PathBuf),
    /// A video file or a directory of images.
    File(PathBuf),
}

impl std::str::FromStr for SourceSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "sim" {
            return Ok(Self::Sim);
        }
        if let Some(dev) = s.strip_prefix("v4l2:").filter(|d| !d.is_empty()) {
            return Ok(Self::V4l2(dev.into()));
        }
        if let Some(path) = s.strip_prefix("file:").filter(|p| !p.is_empty()) {
            return Ok(Self::File(path.into()));
        }
        Err(format!(
            "source {s:?}: use sim, v4l2:/dev/videoN or file:PATH"
        ))
    }
}

/// One frame read from a source.
#[derive(Debug, Clone, Copy)]
pub struct Captured {
    pub width: u32,
    pub height: u32,
    /// CLOCK_MONOTONIC capture stamp, ns.
    pub capture_ns: u64,
}

/// A frame source of the camera process other than the simulator, as the service reads it:
/// behind this trait (and [`crate::service::register_capture`]) so that the `dualcam-camera`
/// binary, which the simulated sets run, links none of OpenCV's video and image libraries
/// (their loading cost a simulated camera ~85 ms of every cold start, measured).
pub trait FrameSource {
    /// Reads the next frame as YUYV into `out`; `Ok(None)` at the end of a file.
    fn read(&mut self, out: &mut [u8], now_ns: u64) -> Result<Option<Captured>, SourceError>;
    /// Frames per second the source plays at.
    fn rate(&self) -> f64;
    /// The V4L2 camera, for a device source.
    fn device(&self) -> Option<&crate::v4l2::V4l2Camera>;
}

impl FrameSource for Capture {
    fn read(&mut self, out: &mut [u8], now_ns: u64) -> Result<Option<Captured>, SourceError> {
        Capture::read(self, out, now_ns)
    }
    fn rate(&self) -> f64 {
        self.rate
    }
    fn device(&self) -> Option<&crate::v4l2::V4l2Camera> {
        Capture::device(self)
    }
}

/// A V4L2 camera or a file, yielding YUYV.
pub struct Capture {
    what: String,
    inner: Inner,
    bgr: Mat,
    scratch: Vec<u8>,
    /// Frames per second the source plays at.
    pub rate: f64,
    looping: bool,
    /// Frames delivered.
    pub frames: u64,
}

enum Inner {
    Device(Box<crate::v4l2::V4l2Camera>),
    Video(videoio::VideoCapture, PathBuf),
    Images(Vec<PathBuf>, usize),
}

/// Why a frame source cannot be opened or read; each names the source.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// OpenCV refused an operation.
    #[error("{what}: OpenCV: {detail}")]
    OpenCv {
        /// The device or file.
        what: String,
        /// OpenCV's message.
        detail: String,
    },
    /// The device or file is not there.
    #[error("{what} does not exist{hint}")]
    Missing {
        /// The device or file.
        what: String,
        /// What to look at instead (may be empty).
        hint: String,
    },
    /// It is there but gives nothing to use (busy, not a video, no images, unplugged).
    #[error("{what} {reason}")]
    Unusable {
        /// The device or file.
        what: String,
        /// Why, and what to check.
        reason: String,
    },
    /// Its frames or images are of a size or type the camera service does not carry.
    #[error("{what}: {reason}")]
    Format {
        /// The device or file.
        what: String,
        /// What it delivers and what is carried.
        reason: String,
    },
    /// Reading it failed.
    #[error("reading {what}: {detail}")]
    Io {
        /// The device, file or directory.
        what: String,
        /// The system's reason.
        detail: String,
    },
}

fn ocv(what: &str, e: opencv::Error) -> SourceError {
    SourceError::OpenCv {
        what: what.into(),
        detail: e.to_string(),
    }
}

fn unusable(what: impl Into<String>, reason: &str) -> SourceError {
    SourceError::Unusable {
        what: what.into(),
        reason: reason.into(),
    }
}

impl Capture {
    /// Opens a V4L2 camera at `size` and `rate`, holding `locks` (the `Lock` ones once the
    /// automatic controls have run for `lock_after` frames).
    pub fn v4l2(
        device: &Path,
        size: (u32, u32),
        rate: f64,
        locks: crate::v4l2::Locks,
        lock_after: u64,
    ) -> Result<Self, SourceError> {
        let cam = crate::v4l2::V4l2Camera::open(device, size, rate, locks, lock_after)?;
        Ok(Self {
            what: device.display().to_string(),
            rate: cam.rate,
            inner: Inner::Device(Box::new(cam)),
            bgr: Mat::default(),
            scratch: Vec::new(),
            looping: false,
            frames: 0,
        })
    }

    /// The V4L2 camera, for a device source.
    pub fn device(&self) -> Option<&crate::v4l2::V4l2Camera> {
        match &self.inner {
            Inner::Device(c) => Some(c),
            _ => None,
        }
    }

    /// Opens a video file or a directory of images; `rate` overrides the file's own.
    pub fn file(path: &Path, rate: Option<f64>, looping: bool) -> Result<Self, SourceError> {
        let what = path.display().to_string();
        if !path.exists() {
            return Err(SourceError::Missing {
                what,
                hint: String::new(),
            });
        }
        let (inner, own_rate) = if path.is_dir() {
            let mut images: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(|e| SourceError::Io {
                    what: format!("directory {what}"),
                    detail: e.to_string(),
                })?
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.is_file())
                .collect();
            images.sort();
            if images.is_empty() {
                return Err(unusable(format!("directory {what}"), "holds no images"));
            }
            (Inner::Images(images, 0), 30.0)
        } else {
            check_image_header(path)?;
            let cap = videoio::VideoCapture::from_file(path.as_os_str(), videoio::CAP_ANY)
                .map_err(|e| ocv(&what, e))?;
            if !cap.is_opened().map_err(|e| ocv(&what, e))? {
                return Err(unusable(what, "is not a video OpenCV can play"));
            }
            let fps = cap.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
            let fps = if fps.is_finite() && fps > 0.0 && fps <= 1000.0 {
                fps
            } else {
                30.0
            };
            (Inner::Video(cap, path.to_path_buf()), fps)
        };
        Ok(Self {
            what,
            inner,
            bgr: Mat::default(),
            scratch: Vec::new(),
            rate: rate.unwrap_or(own_rate),
            looping,
            frames: 0,
        })
    }

    /// Plays image files in the order given.
    pub fn images(paths: Vec<PathBuf>) -> Result<Self, SourceError> {
        if let Some(missing) = paths.iter().find(|p| !p.is_file()) {
            return Err(SourceError::Missing {
                what: missing.display().to_string(),
                hint: String::new(),
            });
        }
        Ok(Self {
            what: paths
                .first()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            inner: Inner::Images(paths, 0),
            bgr: Mat::default(),
            scratch: Vec::new(),
            rate: 30.0,
            looping: false,
            frames: 0,
        })
    }

    /// True for a path whose extension is an image format.
    pub fn is_image(path: &Path) -> bool {
        path.extension().and_then(|e| e.to_str()).is_some_and(|e| {
            matches!(
                e.to_ascii_lowercase().as_str(),
                "png" | "jpg" | "jpeg" | "bmp" | "tif" | "tiff" | "ppm" | "pgm" | "webp"
            )
        })
    }

    /// Reads the next frame as YUYV into `out` (at least 640·480·2 bytes). `Ok(None)` at the
    /// end of a file that does not loop.
    pub fn read(&mut self, out: &mut [u8], now_ns: u64) -> Result<Option<Captured>, SourceError> {
        let what = self.what.clone();
        let capture_ns = now_ns;
        match &mut self.inner {
            Inner::Device(cam) => {
                let stamp = cam.read(out, dualcam_runtime::now_ns)?;
                self.frames += 1;
                return Ok(Some(Captured {
                    width: cam.width,
                    height: cam.height,
                    capture_ns: stamp,
                }));
            }
            Inner::Video(cap, path) => {
                let mut ok = cap.read(&mut self.bgr).map_err(|e| ocv(&what, e))?;
                if !ok && self.looping && self.frames > 0 {
                    *cap = videoio::VideoCapture::from_file(path.as_os_str(), videoio::CAP_ANY)
                        .map_err(|e| ocv(&what, e))?;
                    ok = cap.read(&mut self.bgr).map_err(|e| ocv(&what, e))?;
                }
                if !ok {
                    return Ok(None);
                }
            }
            Inner::Images(list, next) => {
                if *next >= list.len() {
                    if !self.looping {
                        return Ok(None);
                    }
                    *next = 0;
                }
                let p = &list[*next];
                *next += 1;
                check_image_header(p)?;
                self.bgr = imgcodecs::imread(p.as_os_str(), imgcodecs::IMREAD_COLOR)
                    .map_err(|e| ocv(&p.display().to_string(), e))?;
                if self.bgr.empty() {
                    return Err(unusable(
                        p.display().to_string(),
                        "is not an image OpenCV can read",
                    ));
                }
            }
        }
        let c = self.convert_into(out)?;
        self.frames += 1;
        Ok(Some(Captured { capture_ns, ..c }))
    }

    fn convert_into(&mut self, out: &mut [u8]) -> Result<Captured, SourceError> {
        let (w, h) = (self.bgr.cols(), self.bgr.rows());
        if w <= 0 || h <= 0 || w > 640 || h > 480 || w % 2 != 0 {
            return Err(SourceError::Format {
                what: self.what.clone(),
                reason: format!(
                    "frames are {w}x{h}; the camera service carries at most 640x480 with an even width"
                ),
            });
        }
        let (wu, hu) = (w as usize, h as usize);
        let need = wu * hu * 2;
        match (self.bgr.typ(), self.bgr.channels()) {
            // raw YUYV from the driver
            (t, 2) if t == opencv::core::CV_8UC2 => {
                let bytes = self.bgr.data_bytes().map_err(|e| ocv(&self.what, e))?;
                out[..need].copy_from_slice(&bytes[..need]);
            }
            (t, 3) if t == opencv::core::CV_8UC3 => {
                let bytes = if self.bgr.is_continuous() {
                    self.bgr.data_bytes().map_err(|e| ocv(&self.what, e))?
                } else {
                    self.scratch = self
                        .bgr
                        .data_bytes()
                        .map(<[u8]>::to_vec)
                        .unwrap_or_default();
                    &self.scratch
                };
                bgr_to_yuyv(bytes, wu, hu, out);
            }
            (_, 1) => {
                let mut colour = Mat::default();
                imgproc::cvt_color(&self.bgr, &mut colour, imgproc::COLOR_GRAY2BGR, 0)
                    .map_err(|e| ocv(&self.what, e))?;
                self.bgr = colour;
                return self.convert_into(out);
            }
            (t, c) => {
                return Err(SourceError::Format {
                    what: self.what.clone(),
                    reason: format!("unsupported frame type {t} with {c} channels"),
                });
            }
        }
        Ok(Captured {
            width: w as u32,
            height: h as u32,
            capture_ns: 0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_what_to_write() {
        assert_eq!("sim".parse::<SourceSpec>().unwrap(), SourceSpec::Sim);
        assert_eq!(
            "v4l2:/dev/video2".parse::<SourceSpec>().unwrap(),
            SourceSpec::V4l2("/dev/video2".into())
        );
        assert_eq!(
            "file:a.avi".parse::<SourceSpec>().unwrap(),
            SourceSpec::File("a.avi".into())
        );
        for bad in ["", "v4l2:", "usb", "file:"] {
            assert!(bad.parse::<SourceSpec>().unwrap_err().contains("sim, v4l2"));
        }
    }

    #[test]
    fn an_absent_device_is_a_clear_error() {
        let open = |p: &str| Capture::v4l2(Path::new(p), (640, 480), 30.0, Default::default(), 30);
        let e = open("/dev/video-none").err().unwrap();
        assert!(matches!(e, SourceError::Missing { .. }), "{e}");
        let e = e.to_string();
        assert!(
            e.contains("/dev/video-none")
                && e.contains("does not exist")
                && e.contains("dualcam cameras"),
            "{e}"
        );
        // a file that is no V4L2 device: refused, named, no panic
        let e = open("/dev/null").err().unwrap().to_string();
        assert!(e.contains("/dev/null"), "{e}");
        let e = Capture::file(Path::new("/no/clip.avi"), None, false)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("/no/clip.avi"), "{e}");
    }

    #[test]
    fn a_written_video_plays_back_as_yuyv_and_loops() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("clip.avi");
        let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
        let mut w = videoio::VideoWriter::new(
            path.to_str().unwrap(),
            fourcc,
            25.0,
            opencv::core::Size::new(640, 480),
            true,
        )
        .unwrap();
        assert!(w.is_opened().unwrap());
        for i in 0..5 {
            let v = 40.0 + 30.0 * f64::from(i);
            let m = Mat::new_rows_cols_with_default(
                480,
                640,
                opencv::core::CV_8UC3,
                opencv::core::Scalar::new(v, v, v, 0.0),
            )
            .unwrap();
            w.write(&m).unwrap();
        }
        w.release().unwrap();
        let mut c = Capture::file(&path, None, true).unwrap();
        assert!((c.rate - 25.0).abs() < 1e-6);
        let mut out = vec![0u8; 640 * 480 * 2];
        let mut lumas = Vec::new();
        for _ in 0..7 {
            let f = c.read(&mut out, 1).unwrap().expect("a frame (looping)");
            assert_eq!((f.width, f.height), (640, 480));
            lumas.push(out[640 * 240 + 100]);
        }
        // grey v maps to Y = 16 + 219·v/255; MJPG is lossy, so within a few codes
        for (i, y) in lumas.iter().enumerate() {
            let v = 40.0 + 30.0 * (i % 5) as f64;
            let want = 16.0 + 219.0 * v / 255.0;
            assert!(
                (f64::from(*y) - want).abs() < 4.0,
                "frame {i}: Y {y} vs {want}"
            );
        }
        let mut once = Capture::file(&path, None, false).unwrap();
        let mut n = 0;
        while once.read(&mut out, 1).unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, 5);
    }
}

/// The largest image side the file source decodes, px (frames are 640×480; a larger image
/// is refused from its header, before a decoder allocates for it).
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// Width and height from a PNG or JPEG header, when `head` (the file's first bytes) is one.
pub fn image_header_dims(head: &[u8]) -> Option<(u32, u32)> {
    let be16 = |i: usize| -> Option<u32> {
        Some(u32::from(u16::from_be_bytes([
            *head.get(i)?,
            *head.get(i + 1)?,
        ])))
    };
    let be32 = |i: usize| -> Option<u32> {
        Some(u32::from_be_bytes(head.get(i..i + 4)?.try_into().ok()?))
    };
    if head.starts_with(b"\x89PNG\r\n\x1a\n") && head.get(12..16) == Some(b"IHDR") {
        return Some((be32(16)?, be32(20)?));
    }
    if head.starts_with(&[0xFF, 0xD8]) {
        // segments: FF marker, 2-byte length; a start of frame (C0–CF but C4, C8, CC) holds
        // precision, height, width
        let mut i = 2;
        while i + 9 <= head.len() {
            if head[i] != 0xFF {
                return None;
            }
            let marker = head[i + 1];
            if matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC) {
                return Some((be16(i + 7)?, be16(i + 5)?));
            }
            i += 2 + be16(i + 2)? as usize;
        }
    }
    None
}

/// Refuses an image whose header says it is larger than [`MAX_IMAGE_SIDE`] on a side.
fn check_image_header(path: &Path) -> Result<(), SourceError> {
    use std::io::Read;
    let mut head = vec![0u8; 65_536];
    let n = std::fs::File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(|e| SourceError::Io {
            what: path.display().to_string(),
            detail: e.to_string(),
        })?;
    if let Some((w, h)) = image_header_dims(&head[..n])
        && (w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE)
    {
        return Err(SourceError::Format {
            what: path.display().to_string(),
            reason: format!(
                "a {w}×{h} image; the file source takes images of at most {MAX_IMAGE_SIDE} px a side (frames are 640×480)"
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod header_tests {
    use super::*;

    #[test]
    fn image_sizes_come_from_png_and_jpeg_headers_and_huge_ones_are_refused_undecoded() {
        let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
        png.extend_from_slice(&20_000u32.to_be_bytes());
        png.extend_from_slice(&20_000u32.to_be_bytes());
        assert_eq!(image_header_dims(&png), Some((20_000, 20_000)));
        // JPEG: SOI, an APP0 segment of 16 bytes, then SOF0 with height 480, width 640
        let mut jpg = vec![0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10];
        jpg.extend_from_slice(&[0u8; 14]);
        jpg.extend_from_slice(&[0xFF, 0xC0, 0x00, 0x11, 0x08, 0x01, 0xE0, 0x02, 0x80]);
        assert_eq!(image_header_dims(&jpg), Some((640, 480)));
        assert_eq!(image_header_dims(b"not an image"), None);
        assert_eq!(image_header_dims(&[0xFF, 0xD8, 0xFF]), None);
        let dir = tempfile::tempdir().unwrap();
        let big = dir.path().join("big.png");
        std::fs::write(&big, &png).unwrap();
        let e = check_image_header(&big).unwrap_err();
        assert!(matches!(e, SourceError::Format { .. }), "{e}");
        let e = e.to_string();
        assert!(e.contains("20000×20000") && e.contains("8192"), "{e}");
    }
}
