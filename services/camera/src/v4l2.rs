//! V4L2 cameras, straight through the kernel API (the `v4l` crate): the format negotiated
//! (YUYV, else MJPG decoded), the frame rate asked for, exposure, gain and white balance
//! locked so that a colour table holds, the capture time from the driver's buffer timestamp,
//! and dropped frames from its sequence numbers.
//!
//! The decisions are pure functions, tested without a device: [`choose_format`],
//! [`capture_ns`], [`Sequence`] and [`plan_lock`]. [`V4l2Camera`] does the ioctls.

/// V4L2 control ids (linux/v4l2-controls.h).
pub mod cid {
    /// `V4L2_CID_AUTO_WHITE_BALANCE` (boolean).
    pub const AUTO_WHITE_BALANCE: u32 = 0x0098_090c;
    /// `V4L2_CID_AUTOGAIN` (boolean).
    pub const AUTOGAIN: u32 = 0x0098_0912;
    /// `V4L2_CID_GAIN`.
    pub const GAIN: u32 = 0x0098_0913;
    /// `V4L2_CID_WHITE_BALANCE_TEMPERATURE`, K.
    pub const WHITE_BALANCE_TEMPERATURE: u32 = 0x0098_091a;
    /// `V4L2_CID_EXPOSURE_AUTO` (menu: 0 auto, 1 manual, 2 shutter priority, 3 aperture
    /// priority).
    pub const EXPOSURE_AUTO: u32 = 0x009a_0901;
    /// `V4L2_CID_EXPOSURE_ABSOLUTE`, 100 µs units.
    pub const EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
    /// `V4L2_CID_EXPOSURE_AUTO_PRIORITY` (boolean): on, the camera may lower its frame rate
    /// to expose longer.
    pub const EXPOSURE_AUTO_PRIORITY: u32 = 0x009a_0903;
    /// `V4L2_EXPOSURE_MANUAL`, the manual item of [`EXPOSURE_AUTO`].
    pub const EXPOSURE_MANUAL: i64 = 1;
}

/// Pixel formats the camera service takes from a device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// Carried as it comes.
    Yuyv,
    /// Decoded (OpenCV) and converted to YUYV.
    Mjpg,
}

impl Wire {
    /// The format's four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            Wire::Yuyv => *b"YUYV",
            Wire::Mjpg => *b"MJPG",
        }
    }
}

/// A format a device offers and its frame sizes (a stepwise range as its bounds and steps).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Offered {
    pub fourcc: [u8; 4],
    pub description: String,
    pub sizes: Vec<Size>,
}

/// A frame size, discrete or a stepwise range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Size {
    Discrete(u32, u32),
    Stepwise {
        min: (u32, u32),
        max: (u32, u32),
        step: (u32, u32),
    },
}

impl Size {
    /// The size holds `w`×`h`.
    pub fn holds(&self, w: u32, h: u32) -> bool {
        match *self {
            Size::Discrete(a, b) => (a, b) == (w, h),
            Size::Stepwise { min, max, step } => {
                let fits = |v: u32, lo: u32, hi: u32, st: u32| {
                    (lo..=hi).contains(&v) && (v - lo).is_multiple_of(st.max(1))
                };
                fits(w, min.0, max.0, step.0) && fits(h, min.1, max.1, step.1)
            }
        }
    }
}

impl Offered {
    /// Its frame sizes, `640x480 1280x720 160x120..1920x1080`.
    pub fn sizes_text(&self) -> String {
        let sizes: Vec<String> = self
            .sizes
            .iter()
            .map(|s| match s {
                Size::Discrete(a, b) => format!("{a}x{b}"),
                Size::Stepwise { min, max, .. } => {
                    format!("{}x{}..{}x{}", min.0, min.1, max.0, max.1)
                }
            })
            .collect();
        sizes.join(" ")
    }
}

fn fourcc_text(f: [u8; 4]) -> String {
    f.iter()
        .map(|&c| if c.is_ascii_graphic() { c as char } else { '?' })
        .collect()
}

/// The format to ask for at `w`×`h`: YUYV when the device offers it at that size (no
/// decoding, no compression artefacts on the blobs' edges), else MJPG; otherwise an error
/// that lists what it offers.
pub fn choose_format(offered: &[Offered], w: u32, h: u32) -> Result<Wire, NoFormat> {
    for wire in [Wire::Yuyv, Wire::Mjpg] {
        if offered
            .iter()
            .any(|o| o.fourcc == wire.fourcc() && o.sizes.iter().any(|s| s.holds(w, h)))
        {
            return Ok(wire);
        }
    }
    Err(NoFormat {
        width: w,
        height: h,
        offered: offered.to_vec(),
    })
}

/// A device that offers neither YUYV nor MJPG at the size asked for ([`choose_format`]):
/// the size, and what it offers instead.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NoFormat {
    pub width: u32,
    pub height: u32,
    pub offered: Vec<Offered>,
}

impl std::fmt::Display for NoFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "offers neither YUYV nor MJPG at {}x{}",
            self.width, self.height
        )?;
        if self.offered.is_empty() {
            return write!(f, ": no capture format at all");
        }
        for o in &self.offered {
            write!(
                f,
                "; {} ({}) at {}",
                fourcc_text(o.fourcc),
                o.description,
                o.sizes_text()
            )?;
        }
        Ok(())
    }
}

impl std::error::Error for NoFormat {}

/// The capture stamp of a buffer, CLOCK_MONOTONIC ns: the driver's timestamp when it says
/// it is monotonic (`V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`) and is not in the future nor more
/// than a second old, else `now` (the time it was read). The second value says which.
pub fn capture_ns(sec: i64, usec: i64, monotonic: bool, now: u64) -> (u64, bool) {
    if !monotonic || sec < 0 || !(0..1_000_000).contains(&usec) {
        return (now, false);
    }
    let stamp = (sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(usec as u64 * 1000);
    if stamp > now || now - stamp > 1_000_000_000 {
        return (now, false);
    }
    (stamp, true)
}

/// Frames the driver dropped, from its buffers' sequence numbers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Sequence {
    last: Option<u32>,
    /// Frames delivered.
    pub frames: u64,
    /// Frames the sequence numbers skipped.
    pub dropped: u64,
    /// Times the numbering started again (a stream restart).
    pub restarts: u64,
}

impl Sequence {
    /// A buffer numbered `seq` arrived; returns the frames skipped before it.
    pub fn on(&mut self, seq: u32) -> u32 {
        self.frames += 1;
        let skipped = match self.last {
            None => 0,
            // the 32-bit counter wraps; a number far behind is a restart, not a wrap
            Some(last) => {
                let gap = seq.wrapping_sub(last);
                if gap == 0 || gap > u32::MAX / 2 {
                    self.restarts += 1;
                    0
                } else {
                    gap - 1
                }
            }
        };
        self.last = Some(seq);
        self.dropped += u64::from(skipped);
        skipped
    }
}

/// How a camera setting is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setting {
    /// Left to the camera's automatic control.
    Auto,
    /// The automatic control runs until the lock, then its value is held.
    Lock,
    /// This value, held from the start.
    Value(i64),
}

impl std::str::FromStr for Setting {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "lock" => Ok(Self::Lock),
            v => v.parse::<i64>().map(Self::Value).map_err(|_| {
                format!("{s:?}: write auto, lock (the automatic value once settled) or a number in the control's units")
            }),
        }
    }
}

/// Exposure, gain and white balance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Locks {
    /// `exposure_time_absolute`, 100 µs units.
    pub exposure: Setting,
    pub gain: Setting,
    /// `white_balance_temperature`, K.
    pub white_balance: Setting,
}

impl Default for Locks {
    fn default() -> Self {
        Self {
            exposure: Setting::Lock,
            gain: Setting::Lock,
            white_balance: Setting::Lock,
        }
    }
}

/// What a device says of one control.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlInfo {
    pub id: u32,
    pub name: String,
    pub minimum: i64,
    pub maximum: i64,
    pub default: i64,
    /// Read-only or disabled: it cannot be written.
    pub fixed: bool,
}

/// The control writes that hold `locks`, in order, given the device's controls and (at the
/// lock) their current values. `at_start`: before streaming, when `Lock` settings are still
/// left automatic (they are locked later, with `at_start` false). Also returns a note per
/// setting the device cannot hold.
pub fn plan_lock(
    controls: &[ControlInfo],
    locks: &Locks,
    at_start: bool,
    current: impl Fn(u32) -> Option<i64>,
) -> (Vec<(u32, i64)>, Vec<String>) {
    let find = |id: u32| controls.iter().find(|c| c.id == id && !c.fixed);
    let mut writes = Vec::new();
    let mut notes = Vec::new();
    // a steady frame rate first: the camera may not stretch the exposure past the frame time
    if find(cid::EXPOSURE_AUTO_PRIORITY).is_some() && (at_start || locks.exposure != Setting::Auto)
    {
        writes.push((cid::EXPOSURE_AUTO_PRIORITY, 0));
    }
    let mut hold = |name: &str, auto: u32, manual_value: i64, value_id: u32, setting: Setting| {
        let value = match setting {
            Setting::Auto => return,
            Setting::Lock if at_start => return,
            Setting::Lock => current(value_id),
            Setting::Value(v) => Some(v),
        };
        match (find(auto), find(value_id)) {
            (None, None) => notes.push(format!(
                "{name}: the camera has no such control; it is whatever the camera does"
            )),
            (a, v) => {
                if a.is_some() {
                    writes.push((auto, manual_value));
                }
                match (v, value) {
                    (Some(c), Some(x)) => {
                        let clamped = x.clamp(c.minimum, c.maximum);
                        if clamped != x {
                            notes.push(format!("{name}: {x} is outside {}..={}, {clamped} is used", c.minimum, c.maximum));
                        }
                        writes.push((value_id, clamped));
                    }
                    (Some(_), None) => notes.push(format!("{name}: its current value cannot be read; the automatic control is off at the value it had")),
                    (None, _) => notes.push(format!("{name}: the automatic control is off, but the value cannot be set")),
                }
            }
        }
    };
    hold(
        "exposure",
        cid::EXPOSURE_AUTO,
        cid::EXPOSURE_MANUAL,
        cid::EXPOSURE_ABSOLUTE,
        locks.exposure,
    );
    hold("gain", cid::AUTOGAIN, 0, cid::GAIN, locks.gain);
    hold(
        "white balance",
        cid::AUTO_WHITE_BALANCE,
        0,
        cid::WHITE_BALANCE_TEMPERATURE,
        locks.white_balance,
    );
    writes.dedup();
    (writes, notes)
}

#[cfg(feature = "capture")]
pub use device::*;

#[cfg(feature = "capture")]
mod device {
    use super::*;
    use std::path::{Path, PathBuf};

    use opencv::core::{Mat, Vector};
    use opencv::prelude::*;
    use v4l::buffer::Type;
    use v4l::io::traits::CaptureStream;
    use v4l::video::Capture as _;

    use crate::source::SourceError;

    fn io(what: &str, e: std::io::Error) -> SourceError {
        SourceError::Io {
            what: what.to_string(),
            detail: e.to_string(),
        }
    }

    /// What `dualcam cameras` prints of a device.
    #[derive(Debug, Clone)]
    pub struct DeviceInfo {
        pub path: PathBuf,
        pub card: String,
        pub driver: String,
        pub bus: String,
        /// It captures video (a metadata node of a UVC camera does not).
        pub captures: bool,
        pub formats: Vec<Offered>,
        pub controls: Vec<(ControlInfo, Option<i64>)>,
    }

    fn offered(dev: &v4l::Device) -> std::io::Result<Vec<Offered>> {
        let mut out = Vec::new();
        for f in dev.enum_formats()? {
            let mut sizes = Vec::new();
            for s in dev.enum_framesizes(f.fourcc).unwrap_or_default() {
                match s.size {
                    v4l::framesize::FrameSizeEnum::Discrete(d) => {
                        sizes.push(Size::Discrete(d.width, d.height))
                    }
                    v4l::framesize::FrameSizeEnum::Stepwise(st) => sizes.push(Size::Stepwise {
                        min: (st.min_width, st.min_height),
                        max: (st.max_width, st.max_height),
                        step: (st.step_width, st.step_height),
                    }),
                }
            }
            out.push(Offered {
                fourcc: f.fourcc.repr,
                description: f.description.clone(),
                sizes,
            });
        }
        Ok(out)
    }

    fn controls(dev: &v4l::Device) -> Vec<ControlInfo> {
        dev.query_controls()
            .unwrap_or_default()
            .into_iter()
            .filter(|d| d.typ != v4l::control::Type::CtrlClass)
            .map(|d| ControlInfo {
                id: d.id,
                name: d.name.clone(),
                minimum: d.minimum,
                maximum: d.maximum,
                default: d.default,
                fixed: d.flags.intersects(
                    v4l::control::Flags::READ_ONLY
                        | v4l::control::Flags::DISABLED
                        | v4l::control::Flags::INACTIVE,
                ) && d.id != cid::EXPOSURE_ABSOLUTE
                    && d.id != cid::WHITE_BALANCE_TEMPERATURE
                    && d.id != cid::GAIN,
            })
            .collect()
    }

    fn read_control(dev: &v4l::Device, id: u32) -> Option<i64> {
        match dev.control(id).ok()?.value {
            v4l::control::Value::Integer(v) => Some(v),
            v4l::control::Value::Boolean(b) => Some(i64::from(b)),
            _ => None,
        }
    }

    /// Every `/dev/video*` device, in name order, with what it offers.
    pub fn list() -> Vec<DeviceInfo> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir("/dev")
            .map(|d| {
                d.flatten()
                    .map(|e| e.path())
                    .filter(|p| {
                        p.file_name()
                            .and_then(|n| n.to_str())
                            .is_some_and(|n| n.starts_with("video"))
                    })
                    .collect()
            })
            .unwrap_or_default();
        paths.sort();
        paths
            .into_iter()
            .filter_map(|path| {
                let dev = v4l::Device::with_path(&path).ok()?;
                let caps = dev.query_caps().ok()?;
                let captures = caps
                    .capabilities
                    .contains(v4l::capability::Flags::VIDEO_CAPTURE);
                let ctrls = controls(&dev);
                let values = ctrls
                    .iter()
                    .map(|c| (c.clone(), read_control(&dev, c.id)))
                    .collect();
                Some(DeviceInfo {
                    formats: if captures {
                        offered(&dev).unwrap_or_default()
                    } else {
                        Vec::new()
                    },
                    path,
                    card: caps.card,
                    driver: caps.driver,
                    bus: caps.bus,
                    captures,
                    controls: values,
                })
            })
            .collect()
    }

    /// A V4L2 camera streaming through memory-mapped buffers.
    pub struct V4l2Camera {
        what: String,
        dev: v4l::Device,
        stream: v4l::io::mmap::Stream<'static>,
        wire: Wire,
        pub width: u32,
        pub height: u32,
        /// The frame rate the driver took, Hz.
        pub rate: f64,
        pub sequence: Sequence,
        /// Frames stamped with the driver's time (the rest with the read's).
        pub driver_stamped: u64,
        locks: Locks,
        controls: Vec<ControlInfo>,
        lock_after: u64,
        /// What was set and what could not be, for the summary.
        pub notes: Vec<String>,
        /// The control values written, by name.
        pub locked: Vec<(String, i64)>,
        bgr: Mat,
    }

    impl V4l2Camera {
        /// Opens `device` at `size` and `rate`, holding `locks` (the `Lock` ones after
        /// `lock_after` frames of the automatic controls).
        pub fn open(
            device: &Path,
            size: (u32, u32),
            rate: f64,
            locks: Locks,
            lock_after: u64,
        ) -> Result<Self, SourceError> {
            let what = format!("camera device {}", device.display());
            if !device.exists() {
                return Err(SourceError::Missing {
                    what,
                    hint: " (the cameras here: `dualcam cameras`)".into(),
                });
            }
            let dev = v4l::Device::with_path(device).map_err(|e| SourceError::Unusable {
                what: what.clone(),
                reason: format!(
                    "cannot be opened ({e}): busy (another program has it), or no permission"
                ),
            })?;
            let caps = dev.query_caps().map_err(|e| io(&what, e))?;
            if !caps
                .capabilities
                .contains(v4l::capability::Flags::VIDEO_CAPTURE)
            {
                return Err(SourceError::Unusable {
                    what,
                    reason: format!(
                        "({}) does not capture video: a UVC camera's second node is its metadata; try the other /dev/video of `dualcam cameras`",
                        caps.card
                    ),
                });
            }
            let offers = offered(&dev).map_err(|e| io(&what, e))?;
            let wire = choose_format(&offers, size.0, size.1).map_err(|e| SourceError::Format {
                what: what.clone(),
                reason: e.to_string(),
            })?;
            let mut fmt = dev.format().map_err(|e| io(&what, e))?;
            fmt.width = size.0;
            fmt.height = size.1;
            fmt.fourcc = v4l::FourCC::new(&wire.fourcc());
            let got = dev.set_format(&fmt).map_err(|e| io(&what, e))?;
            if (got.width, got.height, got.fourcc.repr) != (size.0, size.1, wire.fourcc()) {
                return Err(SourceError::Format {
                    what,
                    reason: format!(
                        "asked for {} {}x{}, the driver gave {} {}x{}",
                        fourcc_text(wire.fourcc()),
                        size.0,
                        size.1,
                        got.fourcc,
                        got.width,
                        got.height
                    ),
                });
            }
            let rate = match dev.set_params(&v4l::video::capture::Parameters::with_fps(
                rate.round().max(1.0) as u32,
            )) {
                Ok(p) if p.interval.numerator > 0 => {
                    f64::from(p.interval.denominator) / f64::from(p.interval.numerator)
                }
                _ => rate,
            };
            let controls = controls(&dev);
            let mut stream = v4l::io::mmap::Stream::with_buffers(&dev, Type::VideoCapture, 4)
                .map_err(|e| io(&what, e))?;
            // a camera that stops answering is an error, not a hang
            stream.set_timeout(std::time::Duration::from_secs(2));
            let mut cam = Self {
                stream,
                what,
                dev,
                wire,
                width: size.0,
                height: size.1,
                rate,
                sequence: Sequence::default(),
                driver_stamped: 0,
                locks,
                controls,
                lock_after,
                notes: Vec::new(),
                locked: Vec::new(),
                bgr: Mat::default(),
            };
            cam.apply(true);
            Ok(cam)
        }

        fn apply(&mut self, at_start: bool) {
            let dev = &self.dev;
            let (writes, notes) = plan_lock(&self.controls, &self.locks, at_start, |id| {
                read_control(dev, id)
            });
            self.notes.extend(notes);
            for (id, value) in writes {
                let name = self
                    .controls
                    .iter()
                    .find(|c| c.id == id)
                    .map_or(format!("{id:#x}"), |c| c.name.clone());
                let ctrl = v4l::control::Control {
                    id,
                    value: v4l::control::Value::Integer(value),
                };
                match self.dev.set_control(ctrl) {
                    Ok(()) => self.locked.push((name, value)),
                    Err(e) => self.notes.push(format!("{name} = {value} refused: {e}")),
                }
            }
        }

        /// Waits for the next frame and writes it as YUYV into `out`; returns its capture
        /// stamp (CLOCK_MONOTONIC ns).
        pub fn read(&mut self, out: &mut [u8], now: impl Fn() -> u64) -> Result<u64, SourceError> {
            let (data, meta) = self.stream.next().map_err(|e| SourceError::Unusable {
                what: self.what.clone(),
                reason: format!("delivered no frame ({e}): unplugged?"),
            })?;
            let monotonic = meta.flags.contains(v4l::buffer::Flags::TIMESTAMP_MONOTONIC);
            let (stamp, driver) =
                capture_ns(meta.timestamp.sec, meta.timestamp.usec, monotonic, now());
            self.driver_stamped += u64::from(driver);
            self.sequence.on(meta.sequence);
            let used = (meta.bytesused as usize).min(data.len());
            let need = (self.width * self.height * 2) as usize;
            match self.wire {
                Wire::Yuyv => {
                    if used < need || out.len() < need {
                        return Err(SourceError::Format {
                            what: self.what.clone(),
                            reason: format!("a YUYV frame of {used} bytes, {need} expected"),
                        });
                    }
                    out[..need].copy_from_slice(&data[..need]);
                }
                Wire::Mjpg => {
                    let buf = Vector::<u8>::from_slice(&data[..used]);
                    self.bgr = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR)
                        .map_err(|e| SourceError::OpenCv {
                        what: self.what.clone(),
                        detail: e.to_string(),
                    })?;
                    if (self.bgr.cols() as u32, self.bgr.rows() as u32) != (self.width, self.height)
                        || out.len() < need
                    {
                        return Err(SourceError::Format {
                            what: self.what.clone(),
                            reason: format!(
                                "an MJPG frame that decodes to {}x{}",
                                self.bgr.cols(),
                                self.bgr.rows()
                            ),
                        });
                    }
                    let bytes = self.bgr.data_bytes().map_err(|e| SourceError::OpenCv {
                        what: self.what.clone(),
                        detail: e.to_string(),
                    })?;
                    crate::yuv::bgr_to_yuyv(bytes, self.width as usize, self.height as usize, out);
                }
            }
            if self.sequence.frames == self.lock_after {
                self.apply(false);
            }
            Ok(stamp)
        }

        /// The negotiated format.
        pub fn wire(&self) -> Wire {
            self.wire
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn offer(fourcc: &[u8; 4], sizes: Vec<Size>) -> Offered {
        Offered {
            fourcc: *fourcc,
            description: String::from_utf8_lossy(fourcc).into(),
            sizes,
        }
    }

    #[test]
    fn yuyv_is_chosen_where_offered_at_the_size_else_mjpg_else_what_is_offered_is_listed() {
        let yuyv_small = offer(b"YUYV", vec![Size::Discrete(320, 240)]);
        let mjpg = offer(
            b"MJPG",
            vec![Size::Discrete(640, 480), Size::Discrete(1280, 720)],
        );
        assert_eq!(
            choose_format(&[yuyv_small.clone(), mjpg.clone()], 640, 480),
            Ok(Wire::Mjpg)
        );
        let yuyv = offer(
            b"YUYV",
            vec![Size::Stepwise {
                min: (160, 120),
                max: (1280, 960),
                step: (16, 8),
            }],
        );
        assert_eq!(
            choose_format(&[mjpg.clone(), yuyv], 640, 480),
            Ok(Wire::Yuyv)
        );
        let e = choose_format(
            &[yuyv_small, offer(b"H264", vec![Size::Discrete(640, 480)])],
            640,
            480,
        )
        .unwrap_err();
        assert_eq!((e.width, e.height, e.offered.len()), (640, 480, 2));
        let e = e.to_string();
        assert!(
            e.contains("neither YUYV nor MJPG at 640x480")
                && e.contains("YUYV (YUYV) at 320x240;")
                && e.contains("H264"),
            "{e}"
        );
        assert!(
            choose_format(&[], 640, 480)
                .unwrap_err()
                .to_string()
                .contains("no capture format")
        );
        // a stepwise range holds only the sizes on its steps
        let odd = Size::Stepwise {
            min: (100, 100),
            max: (700, 500),
            step: (7, 3),
        };
        assert!(!odd.holds(640, 480) && odd.holds(100 + 7 * 77, 100 + 3 * 120));
    }

    #[test]
    fn the_drivers_monotonic_stamp_is_used_when_it_is_sane() {
        let now = 50_000_000_000u64;
        assert_eq!(capture_ns(49, 990_000, true, now), (49_990_000_000, true));
        // realtime (or unknown) clocks, the future, a stale stamp, garbage: the read's time
        assert_eq!(capture_ns(49, 990_000, false, now), (now, false));
        assert_eq!(capture_ns(51, 0, true, now), (now, false));
        assert_eq!(capture_ns(40, 0, true, now), (now, false));
        assert_eq!(capture_ns(-1, 0, true, now), (now, false));
        assert_eq!(capture_ns(49, 2_000_000, true, now), (now, false));
    }

    #[test]
    fn sequence_gaps_count_dropped_frames_across_the_wrap_and_a_restart() {
        let mut s = Sequence::default();
        assert_eq!(s.on(10), 0);
        assert_eq!(s.on(11), 0);
        assert_eq!(s.on(14), 2);
        assert_eq!((s.frames, s.dropped), (3, 2));
        let mut w = Sequence::default();
        w.on(u32::MAX - 1);
        assert_eq!(w.on(1), 2, "MAX, 0 skipped");
        // the stream started again at 0: no drop counted, a restart
        assert_eq!(w.on(0), 0);
        assert_eq!((w.dropped, w.restarts), (2, 1));
    }

    fn uvc() -> Vec<ControlInfo> {
        let c = |id, name: &str, minimum, maximum, default| ControlInfo {
            id,
            name: name.into(),
            minimum,
            maximum,
            default,
            fixed: false,
        };
        vec![
            c(cid::AUTO_WHITE_BALANCE, "White Balance, Automatic", 0, 1, 1),
            c(
                cid::WHITE_BALANCE_TEMPERATURE,
                "White Balance Temperature",
                2800,
                6500,
                4600,
            ),
            c(cid::GAIN, "Gain", 0, 255, 64),
            c(cid::EXPOSURE_AUTO, "Auto Exposure", 0, 3, 3),
            c(
                cid::EXPOSURE_ABSOLUTE,
                "Exposure Time, Absolute",
                3,
                2047,
                250,
            ),
            c(
                cid::EXPOSURE_AUTO_PRIORITY,
                "Exposure, Dynamic Framerate",
                0,
                1,
                0,
            ),
        ]
    }

    #[test]
    fn locks_turn_the_automatic_controls_off_and_hold_the_values_they_reached() {
        let current = |id| match id {
            cid::EXPOSURE_ABSOLUTE => Some(166),
            cid::WHITE_BALANCE_TEMPERATURE => Some(5100),
            _ => None,
        };
        // at the start, `lock` leaves the automatic controls running; only the frame rate is
        // made steady
        let (w, notes) = plan_lock(&uvc(), &Locks::default(), true, current);
        assert_eq!(w, vec![(cid::EXPOSURE_AUTO_PRIORITY, 0)]);
        assert!(notes.is_empty());
        // once settled: manual, at the values the automatic controls reached
        let (w, notes) = plan_lock(&uvc(), &Locks::default(), false, current);
        assert_eq!(
            w,
            vec![
                (cid::EXPOSURE_AUTO_PRIORITY, 0),
                (cid::EXPOSURE_AUTO, cid::EXPOSURE_MANUAL),
                (cid::EXPOSURE_ABSOLUTE, 166),
                (cid::AUTO_WHITE_BALANCE, 0),
                (cid::WHITE_BALANCE_TEMPERATURE, 5100),
            ],
            "{notes:?}"
        );
        // the camera has no autogain (nothing to turn off) and its gain could not be read:
        // said so
        assert!(
            notes
                .iter()
                .any(|n| n.starts_with("gain: its current value cannot be read")),
            "{notes:?}"
        );
        // values given are held from the start, clamped to the control's range
        let given = Locks {
            exposure: Setting::Value(5000),
            gain: Setting::Value(32),
            white_balance: Setting::Auto,
        };
        let (w, notes) = plan_lock(&uvc(), &given, true, |_| None);
        assert!(
            w.contains(&(cid::EXPOSURE_ABSOLUTE, 2047)) && w.contains(&(cid::GAIN, 32)),
            "{w:?}"
        );
        assert!(!w.iter().any(|(id, _)| *id == cid::AUTO_WHITE_BALANCE));
        assert!(
            notes.iter().any(|n| n.contains("5000 is outside 3..=2047")),
            "{notes:?}"
        );
        // a camera without the controls: each setting says it is not held
        let (w, notes) = plan_lock(&[], &given, true, |_| None);
        assert!(w.is_empty());
        assert_eq!(notes.len(), 2, "{notes:?}");
        assert_eq!("lock".parse::<Setting>(), Ok(Setting::Lock));
        assert_eq!("120".parse::<Setting>(), Ok(Setting::Value(120)));
        assert!("dim".parse::<Setting>().unwrap_err().contains("auto, lock"));
    }
}
