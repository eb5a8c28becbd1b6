//! `dualcam doctor`: what this machine allows before a real flight. The facts are gathered
//! first ([`Facts::gather`], the only I/O); [`judge`] turns them into one line per check, a
//! pass, a warning, or a failure with the fix to run; the exit is 1 when anything failed.

use std::path::{Path, PathBuf};

use clap::Args;
use serde::Serialize;

/// Arguments of `dualcam doctor`.
#[derive(Debug, Args)]
pub struct DoctorArgs {
    /// One JSON object per check instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Where the flight controller's SITL is looked for (as `dualcam-fc --sitl`).
    #[arg(long, default_value = "target/betaflight/betaflight_SITL.elf")]
    pub sitl: PathBuf,
}

/// How a check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    Pass,
    Warn,
    Fail,
}

/// One check's line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Line {
    pub check: &'static str,
    pub level: Level,
    /// What was found.
    pub found: String,
    /// What to run or change, when it is not a pass.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fix: Option<String>,
}

/// A device node and whether this user may open it for reading and writing.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub path: PathBuf,
    pub writable: bool,
}

/// A camera as `dualcam cameras` sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub path: PathBuf,
    pub card: String,
    /// `None` when the camera service can take 640×480 from it; else why not.
    pub refused: Option<String>,
}

/// What the checks read of the machine.
#[derive(Debug, Clone, PartialEq)]
pub struct Facts {
    /// A thread of this process set to SCHED_FIFO priority 1: `Err` with the OS's refusal.
    pub fifo: Result<(), String>,
    /// RLIMIT_RTPRIO's soft limit (`None`: unlimited).
    pub rtprio: Option<u64>,
    /// RLIMIT_MEMLOCK's soft limit in bytes (`None`: unlimited).
    pub memlock: Option<u64>,
    pub root: bool,
    /// `/dev/cpu_dma_latency`, if it exists.
    pub dma_latency: Option<Node>,
    /// Video capture devices (metadata nodes left out).
    pub cameras: Vec<Camera>,
    /// `/dev/ttyUSB*`, `/dev/ttyACM*`.
    pub serial: Vec<Node>,
    /// Whether the user is in the `dialout` group.
    pub dialout: bool,
    /// The SITL's path and whether it is there.
    pub sitl: (PathBuf, bool),
    /// `/dev/shm`: free and total bytes (`None`: not mounted).
    pub shm: Option<(u64, u64)>,
    /// The kernel's clock source and those available.
    pub clocksource: Option<(String, Vec<String>)>,
}

/// Below this free in /dev/shm the sets cannot lay out their frame pools (fail); below
/// the second, a recording's ring or a second set may not fit (warn).
const SHM_FAIL: u64 = 128 << 20;
const SHM_WARN: u64 = 512 << 20;
/// A locked-memory limit below this is said (a real-time service that locks its pages needs
/// room for its frames).
const MEMLOCK_WARN: u64 = 64 << 20;

fn mib(b: u64) -> String {
    format!("{:.0} MiB", b as f64 / f64::from(1u32 << 20))
}

/// The lines of `f`, one per check, in a fixed order.
pub fn judge(f: &Facts) -> Vec<Line> {
    let line = |check, level, found: String, fix: Option<String>| Line {
        check,
        level,
        found,
        fix,
    };
    let mut out = Vec::new();
    out.push(match &f.fifo {
        Ok(()) => line(
            "sched-fifo",
            Level::Pass,
            if f.root {
                "SCHED_FIFO granted (root: CAP_SYS_NICE)".into()
            } else {
                format!(
                    "SCHED_FIFO granted (RLIMIT_RTPRIO {})",
                    f.rtprio.map_or("unlimited".into(), |r| r.to_string())
                )
            },
            None,
        ),
        Err(e) => line(
            "sched-fifo",
            Level::Fail,
            format!("SCHED_FIFO refused: {e}"),
            Some(
                "run the set as root, or allow real-time priorities: `echo \"$USER - rtprio 99\" | sudo tee /etc/security/limits.d/99-dualcam.conf` and log in again"
                    .into(),
            ),
        ),
    });
    out.push(match f.memlock {
        None => line("memlock", Level::Pass, "RLIMIT_MEMLOCK unlimited".into(), None),
        Some(_) if f.root => line(
            "memlock",
            Level::Pass,
            "root (CAP_IPC_LOCK): the limit does not apply".into(),
            None,
        ),
        Some(b) if b >= MEMLOCK_WARN => {
            line("memlock", Level::Pass, format!("RLIMIT_MEMLOCK {}", mib(b)), None)
        }
        Some(b) => line(
            "memlock",
            Level::Warn,
            format!("RLIMIT_MEMLOCK {} (under {})", mib(b), mib(MEMLOCK_WARN)),
            Some(
                "`echo \"$USER - memlock unlimited\" | sudo tee -a /etc/security/limits.d/99-dualcam.conf` and log in again"
                    .into(),
            ),
        ),
    });
    out.push(match &f.dma_latency {
        Some(n) if n.writable => line(
            "cpu-dma-latency",
            Level::Pass,
            format!("{} writable: a manifest's cpu-dma-latency-us holds the cores out of deep idle", n.path.display()),
            None,
        ),
        Some(n) => line(
            "cpu-dma-latency",
            Level::Warn,
            format!("{} not writable by this user: deep idle states stay allowed (wake-ups of 100 µs and more)", n.path.display()),
            Some("run the set as root, or `sudo chmod 0666 /dev/cpu_dma_latency` for this boot".into()),
        ),
        None => line(
            "cpu-dma-latency",
            Level::Warn,
            "no /dev/cpu_dma_latency (a kernel without PM QoS)".into(),
            None,
        ),
    });
    let usable: Vec<&Camera> = f.cameras.iter().filter(|c| c.refused.is_none()).collect();
    let listed = |cs: &[&Camera]| {
        cs.iter()
            .map(|c| format!("{} ({})", c.path.display(), c.card))
            .collect::<Vec<_>>()
            .join(", ")
    };
    out.push(if usable.len() >= 2 {
        line(
            "cameras",
            Level::Pass,
            format!("{} usable at 640x480: {}", usable.len(), listed(&usable)),
            None,
        )
    } else {
        let refused: Vec<String> = f
            .cameras
            .iter()
            .filter_map(|c| {
                c.refused
                    .as_ref()
                    .map(|r| format!("{}: {r}", c.path.display()))
            })
            .collect();
        line(
            "cameras",
            Level::Warn,
            format!(
                "{} usable at 640x480 (a real flight needs two){}{}",
                usable.len(),
                if usable.is_empty() {
                    String::new()
                } else {
                    format!(": {}", listed(&usable))
                },
                if refused.is_empty() {
                    String::new()
                } else {
                    format!("; refused: {}", refused.join("; "))
                }
            ),
            Some("plug the cameras in and see `dualcam cameras` (docs/hardware.md)".into()),
        )
    });
    let denied: Vec<String> = f
        .serial
        .iter()
        .filter(|n| !n.writable)
        .map(|n| n.path.display().to_string())
        .collect();
    out.push(if f.serial.is_empty() {
        line(
            "serial",
            Level::Warn,
            "no serial port (/dev/ttyUSB*, /dev/ttyACM*): no flight controller or transmitter plugged in".into(),
            None,
        )
    } else if !denied.is_empty() {
        line(
            "serial",
            Level::Fail,
            format!("{} not writable by this user{}", denied.join(", "), if f.dialout { "" } else { " (not in the dialout group)" }),
            Some(if f.dialout {
                "check the port's owner and mode (`ls -l /dev/ttyUSB0`)".into()
            } else {
                "`sudo usermod -aG dialout $USER` and log in again".into()
            }),
        )
    } else {
        let all: Vec<String> = f.serial.iter().map(|n| n.path.display().to_string()).collect();
        line("serial", Level::Pass, format!("writable: {}", all.join(", ")), None)
    });
    let (sitl, there) = &f.sitl;
    out.push(if *there {
        line(
            "sitl",
            Level::Pass,
            format!("{} built", sitl.display()),
            None,
        )
    } else {
        line(
            "sitl",
            Level::Warn,
            format!(
                "{} missing: the firmware-in-the-loop sets cannot run",
                sitl.display()
            ),
            Some("`deploy/betaflight.sh` builds it".into()),
        )
    });
    out.push(match f.shm {
        None => line(
            "shm",
            Level::Fail,
            "/dev/shm is not mounted: iceoryx2 has nowhere to share memory".into(),
            Some("`sudo mount -t tmpfs -o size=2g tmpfs /dev/shm`".into()),
        ),
        Some((free, total)) if free < SHM_FAIL => line(
            "shm",
            Level::Fail,
            format!("/dev/shm {} free of {}: a set's frame pools do not fit", mib(free), mib(total)),
            Some("remove stale files (`dualcam up` cleans its own), or `sudo mount -o remount,size=2g /dev/shm`".into()),
        ),
        Some((free, total)) if free < SHM_WARN => line(
            "shm",
            Level::Warn,
            format!("/dev/shm {} free of {}", mib(free), mib(total)),
            Some("`sudo mount -o remount,size=2g /dev/shm`".into()),
        ),
        Some((free, total)) => line(
            "shm",
            Level::Pass,
            format!("/dev/shm {} free of {}", mib(free), mib(total)),
            None,
        ),
    });
    out.push(match &f.clocksource {
        Some((cur, _)) if cur == "tsc" => line(
            "clocksource",
            Level::Pass,
            "tsc (stamps cost tens of ns)".into(),
            None,
        ),
        Some((cur, avail)) => line(
            "clocksource",
            Level::Warn,
            format!("{cur}: every stamp is a slower clock read (available: {})", avail.join(" ")),
            avail.iter().any(|a| a == "tsc").then(|| {
                "`echo tsc | sudo tee /sys/devices/system/clocksource/clocksource0/current_clocksource`".into()
            }),
        ),
        None => line("clocksource", Level::Warn, "the clock source is not readable".into(), None),
    });
    out
}

/// Whether this user may open `path` for reading and writing.
fn writable(path: &Path) -> bool {
    std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .is_ok()
}

fn limit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit fills the struct it is given.
    let ok = unsafe { libc::getrlimit(resource, &mut r) } == 0;
    (ok && r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur)
}

/// SCHED_FIFO priority 1 on a thread of its own (which then ends).
fn probe_fifo() -> Result<(), String> {
    std::thread::spawn(|| {
        let param = libc::sched_param { sched_priority: 1 };
        // SAFETY: pthread_setschedparam on the calling thread with a valid param.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::from_raw_os_error(rc).to_string())
        }
    })
    .join()
    .unwrap_or_else(|_| Err("the probe's thread panicked".into()))
}

fn in_dialout() -> bool {
    let Ok(group) = std::fs::read_to_string("/etc/group") else {
        return false;
    };
    let Some(gid) = group.lines().find_map(|l| {
        let mut f = l.split(':');
        (f.next() == Some("dialout")).then(|| f.nth(1).and_then(|g| g.parse::<u32>().ok()))?
    }) else {
        return false;
    };
    // SAFETY: getgroups with a buffer of the size it is told.
    let mut groups = vec![0 as libc::gid_t; 256];
    let n = unsafe { libc::getgroups(groups.len() as i32, groups.as_mut_ptr()) };
    // SAFETY: getegid takes nothing.
    let egid = unsafe { libc::getegid() };
    egid == gid || (n > 0 && groups[..n as usize].contains(&gid))
}

fn shm() -> Option<(u64, u64)> {
    let path = std::ffi::CString::new("/dev/shm").ok()?;
    // SAFETY: statvfs fills the struct it is given for a NUL-terminated path.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(path.as_ptr(), &mut s) } != 0 {
        return None;
    }
    let block = s.f_frsize;
    Some((s.f_bavail * block, s.f_blocks * block))
}

fn clocksource() -> Option<(String, Vec<String>)> {
    let dir = Path::new("/sys/devices/system/clocksource/clocksource0");
    let cur = std::fs::read_to_string(dir.join("current_clocksource")).ok()?;
    let avail = std::fs::read_to_string(dir.join("available_clocksource")).unwrap_or_default();
    Some((
        cur.trim().to_string(),
        avail.split_whitespace().map(str::to_string).collect(),
    ))
}

fn serial_ports() -> Vec<Node> {
    let mut ports: Vec<PathBuf> = std::fs::read_dir("/dev")
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("ttyUSB") || n.starts_with("ttyACM"))
                })
                .collect()
        })
        .unwrap_or_default();
    ports.sort();
    ports
        .into_iter()
        .map(|path| Node {
            writable: writable(&path),
            path,
        })
        .collect()
}

impl Facts {
    /// Reads this machine.
    pub fn gather(a: &DoctorArgs) -> Self {
        let dma = Path::new("/dev/cpu_dma_latency");
        Self {
            fifo: probe_fifo(),
            rtprio: limit(libc::RLIMIT_RTPRIO),
            memlock: limit(libc::RLIMIT_MEMLOCK),
            // SAFETY: geteuid takes nothing.
            root: unsafe { libc::geteuid() } == 0,
            dma_latency: dma.exists().then(|| Node {
                path: dma.into(),
                writable: writable(dma),
            }),
            cameras: dualcam_camera::v4l2::list()
                .into_iter()
                .filter(|d| d.captures)
                .map(|d| Camera {
                    refused: dualcam_camera::v4l2::choose_format(&d.formats, 640, 480)
                        .err()
                        .map(|e| e.to_string()),
                    path: d.path,
                    card: d.card,
                })
                .collect(),
            serial: serial_ports(),
            dialout: in_dialout(),
            sitl: (a.sitl.clone(), a.sitl.is_file()),
            shm: shm(),
            clocksource: clocksource(),
        }
    }
}

/// Runs `dualcam doctor`.
pub fn run(a: DoctorArgs) -> anyhow::Result<()> {
    let lines = judge(&Facts::gather(&a));
    if a.json {
        for l in &lines {
            println!("{}", serde_json::to_string(l)?);
        }
    } else {
        for l in &lines {
            let level = match l.level {
                Level::Pass => "pass",
                Level::Warn => "warn",
                Level::Fail => "FAIL",
            };
            println!("{level}  {:<16} {}", l.check, l.found);
            if let Some(fix) = &l.fix {
                println!("      {:<16} fix: {fix}", "");
            }
        }
    }
    let failed: Vec<&str> = lines
        .iter()
        .filter(|l| l.level == Level::Fail)
        .map(|l| l.check)
        .collect();
    if failed.is_empty() {
        Ok(())
    } else {
        anyhow::bail!(
            "{} check(s) failed ({}): fix them before a real flight",
            failed.len(),
            failed.join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> Facts {
        Facts {
            fifo: Ok(()),
            rtprio: None,
            memlock: None,
            root: true,
            dma_latency: Some(Node {
                path: "/dev/cpu_dma_latency".into(),
                writable: true,
            }),
            cameras: ["/dev/video0", "/dev/video2"]
                .iter()
                .map(|p| Camera {
                    path: p.into(),
                    card: "cam".into(),
                    refused: None,
                })
                .collect(),
            serial: vec![Node {
                path: "/dev/ttyUSB0".into(),
                writable: true,
            }],
            dialout: true,
            sitl: ("sitl.elf".into(), true),
            shm: Some((4 << 30, 8 << 30)),
            clocksource: Some(("tsc".into(), vec!["tsc".into(), "hpet".into()])),
        }
    }

    fn level(lines: &[Line], check: &str) -> Level {
        lines.iter().find(|l| l.check == check).unwrap().level
    }

    #[test]
    fn a_machine_ready_for_flight_passes_every_check() {
        let lines = judge(&good());
        assert_eq!(lines.len(), 8);
        for l in &lines {
            assert_eq!(l.level, Level::Pass, "{l:?}");
            assert!(l.fix.is_none(), "{l:?}");
        }
    }

    #[test]
    fn refusals_fail_with_a_fix_and_absences_warn() {
        let mut f = good();
        f.fifo = Err("Operation not permitted".into());
        f.serial[0].writable = false;
        f.dialout = false;
        f.shm = Some((64 << 20, 64 << 20));
        let lines = judge(&f);
        for check in ["sched-fifo", "serial", "shm"] {
            let l = lines.iter().find(|l| l.check == check).unwrap();
            assert_eq!(l.level, Level::Fail, "{l:?}");
            assert!(l.fix.is_some(), "{l:?}");
        }
        let serial = lines.iter().find(|l| l.check == "serial").unwrap();
        assert!(
            serial.fix.as_ref().unwrap().contains("usermod -aG dialout"),
            "{serial:?}"
        );
        assert!(serial.found.contains("/dev/ttyUSB0"), "{serial:?}");

        let mut f = good();
        f.cameras.truncate(1);
        f.cameras.push(Camera {
            path: "/dev/video4".into(),
            card: "odd".into(),
            refused: Some("offers only H264".into()),
        });
        f.serial.clear();
        f.sitl.1 = false;
        f.dma_latency.as_mut().unwrap().writable = false;
        f.clocksource = Some(("hpet".into(), vec!["tsc".into(), "hpet".into()]));
        f.memlock = Some(8 << 20);
        f.root = false;
        let lines = judge(&f);
        for check in [
            "cameras",
            "serial",
            "sitl",
            "cpu-dma-latency",
            "clocksource",
            "memlock",
        ] {
            assert_eq!(level(&lines, check), Level::Warn, "{check}: {lines:?}");
        }
        let cams = lines.iter().find(|l| l.check == "cameras").unwrap();
        assert!(cams.found.starts_with("1 usable"), "{cams:?}");
        assert!(
            cams.found.contains("/dev/video4: offers only H264"),
            "{cams:?}"
        );
        let clock = lines.iter().find(|l| l.check == "clocksource").unwrap();
        assert!(
            clock.fix.as_ref().unwrap().contains("echo tsc"),
            "{clock:?}"
        );
        assert_eq!(level(&lines, "sched-fifo"), Level::Pass);
    }

    #[test]
    fn shm_between_the_bounds_warns_and_a_missing_shm_fails() {
        let mut f = good();
        f.shm = Some((256 << 20, 1 << 30));
        assert_eq!(level(&judge(&f), "shm"), Level::Warn);
        f.shm = None;
        assert_eq!(level(&judge(&f), "shm"), Level::Fail);
    }
}
