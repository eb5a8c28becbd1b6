//! CPU wake-up latency (Linux PM QoS): while the set runs, the supervisor can hold
//! `/dev/cpu_dma_latency` at a bound, so that idle CPUs stay in shallow idle states and a
//! woken service starts within that bound instead of after a deep-idle exit.
//!
//! Measured on this machine (a KVM guest, haltpoll idle): with 0 µs held, the end-to-end
//! p50 of the default set went from 2.30 ms to 1.67 ms, most of it in the message hops.
//! The request lasts while the file stays open; the kernel drops it when the supervisor
//! exits, however it exits.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

/// The PM QoS device.
pub const DEVICE: &str = "/dev/cpu_dma_latency";

/// What became of the request, for the log and `summary.json`.
#[derive(Debug, Clone, Default, Serialize, PartialEq, Eq)]
pub struct QosReport {
    /// The bound asked for, µs.
    pub requested_us: u32,
    /// Whether it is held.
    pub held: bool,
    /// The system's effective bound read back right after the request (the least of every
    /// holder's), µs.
    pub effective_us: Option<i64>,
    /// Why it is not held.
    pub error: Option<String>,
}

/// A held request; dropping it releases the request.
#[derive(Debug)]
pub struct QosGuard {
    _file: std::fs::File,
}

/// Asks `device` (normally [`DEVICE`]) for a wake-up latency of at most `us` µs. A refusal is
/// returned in the report, never hidden: the set still runs, with slower wakes.
pub fn hold(device: &Path, us: u32) -> (Option<QosGuard>, QosReport) {
    let mut report = QosReport {
        requested_us: us,
        ..QosReport::default()
    };
    let value = match i32::try_from(us) {
        Ok(v) => v,
        Err(_) => {
            report.error = Some(format!("{us} µs is beyond the device's range"));
            return (None, report);
        }
    };
    let opened = std::fs::OpenOptions::new().write(true).open(device);
    let mut file = match opened {
        Ok(f) => f,
        Err(e) => {
            report.error = Some(format!(
                "cannot open {} ({e}); it needs root or write access to the device",
                device.display()
            ));
            return (None, report);
        }
    };
    if let Err(e) = file.write_all(&value.to_ne_bytes()) {
        report.error = Some(format!("writing {}: {e}", device.display()));
        return (None, report);
    }
    report.held = true;
    report.effective_us = read_effective(device);
    (Some(QosGuard { _file: file }), report)
}

/// The system's current bound, µs (reading the device gives it), or None if unreadable.
pub fn read_effective(device: &Path) -> Option<i64> {
    let mut buf = [0u8; 4];
    std::fs::File::open(device)
        .and_then(|mut f| f.read_exact(&mut buf))
        .ok()
        .map(|()| i64::from(i32::from_ne_bytes(buf)))
}

/// The device path, overridable for tests through `DUALCAM_QOS_DEVICE`.
pub fn device() -> PathBuf {
    std::env::var_os("DUALCAM_QOS_DEVICE").map_or_else(|| PathBuf::from(DEVICE), PathBuf::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_on_a_missing_device_is_reported_not_hidden() {
        let (guard, r) = hold(Path::new("/nonexistent/cpu_dma_latency"), 0);
        assert!(guard.is_none());
        assert!(!r.held);
        let e = r.error.unwrap();
        assert!(e.contains("/nonexistent/cpu_dma_latency"), "{e}");
    }

    #[test]
    fn the_value_is_written_as_a_native_i32_and_held_until_dropped() {
        // a plain file stands in for the device: what is written is the kernel's format
        let dir = std::env::temp_dir().join(format!("dualcam-qos-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("dev");
        std::fs::write(&f, []).unwrap();
        let (guard, r) = hold(&f, 25);
        assert!(guard.is_some() && r.held, "{r:?}");
        assert_eq!(std::fs::read(&f).unwrap(), 25i32.to_ne_bytes());
        assert_eq!(r.effective_us, Some(25));
        let (none, r) = hold(&f, u32::MAX);
        assert!(none.is_none() && r.error.unwrap().contains("range"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_real_device_takes_the_request_while_it_is_held() {
        let dev = Path::new(DEVICE);
        if std::fs::OpenOptions::new().write(true).open(dev).is_err() {
            eprintln!("skipped: {DEVICE} is not writable here");
            return;
        }
        let (guard, r) = hold(dev, 3);
        assert!(guard.is_some() && r.held, "{r:?}");
        // the effective bound is the least of all holders', so at most ours
        let now = read_effective(dev).expect("the device reads back");
        assert!(now <= 3, "effective {now} µs while 3 µs is held");
        drop(guard);
    }
}
