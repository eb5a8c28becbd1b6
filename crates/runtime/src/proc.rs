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

/// CPU time of a process, all its threads, s: the larger of the sum of its live threads'
/// /proc/PID/task/TID/schedstat (nanoseconds on the CPU, so a process that ran a few ms is
/// not rounded to 0; /proc/PID/schedstat alone is the main thread's) and user + system time
/// of /proc/PID/stat (fields 14 and 15, clock ticks: coarse, but it keeps the time of
/// threads that have ended); `None` when unreadable.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let threads: Option<f64> = std::fs::read_dir(format!("/proc/{pid}/task"))
        .ok()
        .map(|dir| {
            dir.filter_map(|e| {
                let path = e.ok()?.path().join("schedstat");
                let s = std::fs::read_to_string(path).ok()?;
                s.split_whitespace().next()?.parse::<u64>().ok()
            })
            .sum::<u64>() as f64
                * 1e-9
        });
    let ticks = stat_fields(pid).and_then(|f| {
        let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        (hz > 0).then(|| ticks as f64 / hz as f64)
    });
    match (threads, ticks) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    }
}

/// The calling thread's CPU time, s.
pub fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: writes the calling thread's CPU clock into `ts`.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cpu_of_every_thread_counts_not_only_the_main_threads() {
        let before = cpu_seconds(std::process::id()).unwrap();
        // another thread burns 150 ms while this one sleeps, then waits to be let go
        let (burnt, go) = (std::sync::mpsc::channel(), std::sync::mpsc::channel::<()>());
        let (tx, rx) = (burnt.0, go.1);
        let t = std::thread::spawn(move || {
            let mut x = 0u64;
            let start = thread_cpu_seconds();
            while thread_cpu_seconds() - start < 0.15 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
            std::hint::black_box(x);
            let _ = tx.send(());
            let _ = rx.recv();
        });
        // read while the thread still exists, and after it has ended
        burnt.1.recv().unwrap();
        let during = cpu_seconds(std::process::id()).unwrap();
        go.0.send(()).unwrap();
        t.join().unwrap();
        let after = cpu_seconds(std::process::id()).unwrap();
        // (0.15 s, less what clock-tick accounting may round away)
        assert!(during - before >= 0.12, "{before} -> {during}");
        // an ended thread's time stays counted (to the clock tick)
        assert!(after - before >= 0.1, "{before} -> {after}");
    }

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
