//! Pinning to a core and SCHED_FIFO priority. The OS may refuse either (no permission, a
//! cgroup without real-time budget, a core outside the cpuset); a refusal is logged once
//! and recorded in [`RtApplied`], which travels in every heartbeat. What is reported is read
//! back from the kernel, not assumed from the request.

use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

use crate::RtArgs;

/// What was asked for and what the kernel actually applied.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtApplied {
    /// Core asked for.
    pub core_requested: Option<usize>,
    /// Core the process is confined to, read back from the affinity mask (`None` when the
    /// mask holds more than one core).
    pub core_applied: Option<usize>,
    /// SCHED_FIFO priority asked for.
    pub priority_requested: Option<u8>,
    /// SCHED_FIFO priority in force, read back (0 under normal scheduling).
    pub priority_applied: i32,
    /// Why a request was refused, if one was.
    pub refusals: Vec<String>,
}

/// Applies `rt` to the calling thread (services are single-threaded) and reports what holds.
pub fn apply(rt: &RtArgs) -> RtApplied {
    let mut out = apply_core(rt);
    apply_priority(&mut out);
    out
}

/// Applies the core of `rt` only (the priority is recorded as requested, and what is in
/// force now is read back): a service pins itself at once but initialises under normal
/// scheduling, and takes its SCHED_FIFO priority with [`apply_priority`] when its loop
/// starts, so that a restarted or newly swapped-in process does not starve the services on
/// its core while it starts up.
pub fn apply_core(rt: &RtArgs) -> RtApplied {
    let mut out = RtApplied {
        core_requested: rt.core,
        priority_requested: rt.priority,
        ..RtApplied::default()
    };
    if let Some(core) = rt.core
        && !core_affinity::set_for_current(core_affinity::CoreId { id: core })
    {
        out.refusals.push(format!(
            "pinning to core {core} was refused: {}",
            std::io::Error::last_os_error()
        ));
        tracing::warn!("{}", out.refusals[0]);
    }
    out.core_applied = single_core_of_mask();
    out.priority_applied = fifo_priority();
    out
}

/// Applies the SCHED_FIFO priority `out` records as requested to the calling thread, and
/// records what holds (a refusal is logged and recorded, not fatal).
pub fn apply_priority(out: &mut RtApplied) {
    if let Some(p) = out.priority_requested {
        let result = p.try_into().map_err(|e: String| e).and_then(|value| {
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(value),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .map_err(|e| format!("{e:?}"))
        });
        if let Err(e) = result {
            let msg = format!(
                "SCHED_FIFO priority {p} was refused ({e}); running under normal scheduling"
            );
            tracing::warn!("{msg}");
            out.refusals.push(msg);
        }
    }
    out.priority_applied = fifo_priority();
}

/// The one core of this thread's affinity mask, `None` when it holds several.
fn single_core_of_mask() -> Option<usize> {
    // SAFETY: cpu_set_t is plain data; sched_getaffinity writes into the set we own.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        let cores: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect();
        (cores.len() == 1).then(|| cores[0])
    }
}

/// The SCHED_FIFO priority of this thread, 0 when it runs under another policy.
fn fifo_priority() -> i32 {
    // SAFETY: both calls only read the calling thread's scheduling parameters.
    unsafe {
        if libc::sched_getscheduler(0) != libc::SCHED_FIFO {
            return 0;
        }
        let mut param: libc::sched_param = std::mem::zeroed();
        if libc::sched_getparam(0, &mut param) != 0 {
            return 0;
        }
        param.sched_priority
    }
}

/// A scheduling change the kernel refused, with its reason.
#[derive(Debug, thiserror::Error)]
pub enum SchedError {
    /// Normal scheduling (SCHED_OTHER) for the thread.
    #[error("normal scheduling was refused: {0}")]
    Normal(#[source] std::io::Error),
    /// A nice value for the thread.
    #[error("nice {nice} was refused: {source}")]
    Nice {
        nice: i32,
        #[source]
        source: std::io::Error,
    },
}

/// Makes the calling thread a background one: normal scheduling (a thread started by a
/// SCHED_FIFO service inherits its policy) at nice 19, so that any service woken on its
/// core runs first. For bookkeeping threads (log writers); an error says what was refused.
pub fn background_thread() -> Result<(), SchedError> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } != 0 {
        return Err(SchedError::Normal(std::io::Error::last_os_error()));
    }
    nice_thread(19).map(|_| ())
}

/// Sets the calling thread's nice value to `nice` (threads it starts later inherit it);
/// `nice N` when applied, else what was refused.
pub fn nice_thread(nice: i32) -> Result<String, SchedError> {
    // SAFETY: gettid has no preconditions.
    let tid = unsafe { libc::syscall(libc::SYS_gettid) } as libc::id_t;
    // SAFETY: setpriority on this thread's id; raising nice needs no privilege.
    if unsafe { libc::setpriority(libc::PRIO_PROCESS, tid, nice) } != 0 {
        return Err(SchedError::Nice {
            nice,
            source: std::io::Error::last_os_error(),
        });
    }
    Ok(format!("nice {nice}"))
}

#[cfg(test)]
mod background_tests {
    #[test]
    fn a_background_thread_runs_at_nice_19_and_others_keep_theirs() {
        // SAFETY: getpriority has no preconditions.
        let before = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        let nice = std::thread::spawn(|| {
            super::background_thread().unwrap();
            // SAFETY: gettid and getpriority have no preconditions.
            unsafe {
                let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
                libc::getpriority(libc::PRIO_PROCESS, tid)
            }
        })
        .join()
        .unwrap();
        assert_eq!(nice, 19);
        // SAFETY: as above.
        assert_eq!(unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }, before);
    }
}
