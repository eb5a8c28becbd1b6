//! Stamps on the realtime clock: a recording's and the live view's times are CLOCK_REALTIME,
//! the messages' stamps CLOCK_MONOTONIC.

/// CLOCK_MONOTONIC stamps to CLOCK_REALTIME, by the offset of the two at the start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Clock {
    /// realtime − monotonic, ns.
    pub offset_ns: i64,
}

impl Clock {
    /// The offset now.
    pub fn now() -> Self {
        let real = realtime_ns() as i64;
        let mono = dualcam_runtime::now_ns() as i64;
        Self {
            offset_ns: real - mono,
        }
    }

    /// A monotonic stamp on the realtime clock; `fallback` for an unset stamp (0).
    pub fn unix(self, mono_ns: u64, fallback: u64) -> u64 {
        if mono_ns == 0 {
            return fallback;
        }
        (mono_ns as i64).saturating_add(self.offset_ns).max(0) as u64
    }
}

/// CLOCK_REALTIME, ns since the epoch.
pub fn realtime_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
