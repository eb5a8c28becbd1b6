//! What the kernel tells of another process: whether it exists, its parent, its CPU time.

/// Whether process `pid` exists (a zombie counts until it is reaped; another user's process
/// counts too).
pub fn exists(pid: u32) -> bool {
    // SAFETY: signal 0 only checks for existence and permission.
    let r = unsafe { libc::kill(pid as i32, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// The fields of /proc/PID/stat after the command name (which may hold spaces and
/// parentheses: the fields follow the last ')'), so field n of stat(5) is at n − 3.
fn stat_fields(pid: u32) -> Option<Vec<String>> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 1..];
    Some(rest.split_whitespace().map(str::to_string).collect())
}

/// Whether process `pid` runs: it exists and is no zombie waiting to be reaped (state `Z`,
/// field 3 of /proc/PID/stat).
pub fn running(pid: u32) -> bool {
    exists(pid)
        && stat_fields(pid)
            .and_then(|f| f.first().cloned())
            .is_none_or(|state| state != "Z")
}

/// The parent pid of process `pid` (field 4), `None` when it is gone or unreadable.
pub fn parent_of(pid: u32) -> Option<u32> {
    stat_fields(pid)?.get(1)?.parse().ok()
}

/// CPU time of a process, s: from /proc/PID/schedstat (nanoseconds on the CPU, so a process
/// that ran a few ms is not rounded to 0), else user + system time (fields 14 and 15, clock
/// ticks) of /proc/PID/stat; `None` when unreadable.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    if let Some(ns) = std::fs::read_to_string(format!("/proc/{pid}/schedstat"))
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
    {
        return Some(ns as f64 * 1e-9);
    }
    let f = stat_fields(pid)?;
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (hz > 0).then(|| ticks as f64 / hz as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_exists_has_its_parent_and_uses_cpu() {
        // burn a little CPU, then the reading is positive and not absurd
        let t = std::time::Instant::now();
        let mut x = 0u64;
        while t.elapsed() < std::time::Duration::from_millis(50) {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        let me = std::process::id();
        let s = cpu_seconds(me).unwrap();
        assert!(s > 0.0 && s < 3600.0, "{s}");
        assert!(cpu_seconds(u32::MAX).is_none());
        assert!(exists(me));
        assert_eq!(parent_of(me), Some(std::os::unix::process::parent_id()));
        let mut c = std::process::Command::new("true").spawn().unwrap();
        let gone = c.id();
        c.wait().unwrap();
        assert!(!exists(gone));
        assert_eq!(parent_of(gone), None);
    }
}
