//! The simulated EVI-D30 on a pseudo-terminal: a thread reads the master side, hands every
//! packet to a [`Device`] and writes its replies back, so that the real driver, opening the
//! slave side as it would `/dev/ttyUSB0`, is what drives the simulation.

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::Splitter;
use crate::device::Device;

/// A simulated head behind a pty.
pub struct SimPort {
    path: String,
    /// CLOCK_MONOTONIC at the device's time 0, ns.
    mono0_ns: u64,
    /// A symbolic link to the pty made for the driver to find it, removed on drop.
    link: Option<std::path::PathBuf>,
    device: Arc<Mutex<Device>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for SimPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimPort")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl SimPort {
    /// Opens a pty and starts answering on it.
    pub fn start() -> std::io::Result<Self> {
        use std::os::fd::AsRawFd;
        let (mut master, slave) = serialport::TTYPort::pair()
            .map_err(|e| std::io::Error::other(format!("opening a pty: {e}")))?;
        for fd in [master.as_raw_fd(), slave.as_raw_fd()] {
            // children spawned meanwhile must not hold the "device" open
            // SAFETY: fcntl on descriptors this function owns; F_SETFD only sets the flag.
            unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
        }
        let path = serialport::SerialPort::name(&slave)
            .ok_or_else(|| std::io::Error::other("the pty has no name"))?;
        serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(2))
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        let device = Arc::new(Mutex::new(Device::new()));
        let stop = Arc::new(AtomicBool::new(false));
        // the device's clock: seconds since `start`, which is CLOCK_MONOTONIC at mono0
        let start = Instant::now();
        let mono0_ns = dualcam_runtime::now_ns();
        let thread = {
            let device = Arc::clone(&device);
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("visca-sim".into())
                .spawn(move || {
                    // the slave stays open here: without it the master reads EIO between the
                    // driver's opens
                    let _slave = slave;
                    let mut split = Splitter::default();
                    let mut buf = [0u8; 64];
                    while !stop.load(Ordering::Acquire) {
                        let n = match master.read(&mut buf) {
                            Ok(n) => n,
                            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
                            Err(_) => {
                                std::thread::sleep(Duration::from_millis(2));
                                0
                            }
                        };
                        let t = start.elapsed().as_secs_f64();
                        let out = {
                            let Ok(mut d) = device.lock() else { return };
                            split.feed(&buf[..n], |p| d.receive(p, t));
                            d.poll(t)
                        };
                        for p in out {
                            let _ = master.write_all(&p);
                        }
                    }
                })?
        };
        Ok(Self {
            path,
            mono0_ns,
            link: None,
            device,
            stop,
            thread: Some(thread),
        })
    }

    /// The slave side's path, for the driver.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Also makes `link` a symbolic link to the pty (replacing a stale one left by an earlier
    /// process), so that a driver in another process finds the head at a fixed path.
    pub fn link_at(&mut self, link: &std::path::Path) -> std::io::Result<()> {
        match std::fs::symlink_metadata(link) {
            Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)?,
            Ok(_) => {
                return Err(std::io::Error::other(format!(
                    "{} exists and is not a symbolic link: give another path for the simulated head",
                    link.display()
                )));
            }
            Err(_) => {}
        }
        std::os::unix::fs::symlink(&self.path, link).map_err(|e| {
            std::io::Error::other(format!("linking {} to {}: {e}", link.display(), self.path))
        })?;
        self.link = Some(link.to_path_buf());
        Ok(())
    }

    /// The head's true angles (what its encoders read, degrees) at CLOCK_MONOTONIC `t_ns`
    /// within the last second (the newest known for a later instant).
    pub fn true_angles_at(&self, t_ns: u64) -> (f64, f64) {
        let t = t_ns.saturating_sub(self.mono0_ns) as f64 * 1e-9;
        let mut d = self.device();
        d.head.advance(t);
        d.head.angles_at(t)
    }

    /// The device, to look at the head or make it fall silent.
    pub fn device(&self) -> MutexGuard<'_, Device> {
        self.device.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Pulls the cable: the pty goes away (the driver's reads and writes fail, and its path
    /// no longer opens).
    pub fn unplug(&mut self) {
        if let Some(link) = self.link.take() {
            let _ = std::fs::remove_file(link);
        }
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SimPort {
    fn drop(&mut self) {
        self.unplug();
    }
}
