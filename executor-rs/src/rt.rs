//! Best-effort real-time setup of the setpoint thread (Linux): lock the process memory, pre-fault
//! the thread's stack, and switch the thread to `SCHED_FIFO`.
//!
//! Each step is tried and its outcome reported; a step that is not permitted (no
//! `CAP_IPC_LOCK` / `CAP_SYS_NICE`, a low `RLIMIT_MEMLOCK` or `RLIMIT_RTPRIO`, a container
//! without those capabilities) is logged and skipped, and the loop carries on with ordinary
//! scheduling. Memory is locked for current and future pages only when that cannot make later
//! allocations fail: when `RLIMIT_MEMLOCK` is unlimited or the process may lock beyond it
//! (`CAP_IPC_LOCK`); otherwise it is not locked at all.
//!
//! Why: on a loaded 2-core machine an ordinary (`SCHED_OTHER`) thread waking from a sleep can
//! wait for a whole scheduler slice behind other processes (milliseconds), and a page fault on
//! a swapped-out or never-touched page stalls it just as long. A `SCHED_FIFO` thread preempts
//! every ordinary thread as soon as its sleep ends. The loop sleeps most of each period and
//! spins only for the last [`crate::stream::StreamParams::spin_margin`] (0.3 ms of 4 by default), well inside the kernel's real-time
//! throttling budget, so it cannot starve the machine.

use serde::Serialize;

/// Priority of the setpoint thread under `SCHED_FIFO` (1..99): above ordinary threads and the
/// usual soft real-time daemons, below the kernel's own threads at 99.
pub const FIFO_PRIORITY: i32 = 80;

/// Priority of the command (planning) thread under `SCHED_FIFO`: below the setpoint thread, so
/// planning never delays a setpoint, above ordinary threads, so a loaded machine does not
/// stretch a few milliseconds of planning into tens (a primitive plans in about 2 ms; Linux's
/// real-time throttling keeps 5 % of the CPU for everything else regardless).
pub const PLANNING_PRIORITY: i32 = 60;

/// Bytes of stack touched before the loop starts, so its first calls never page-fault.
pub const STACK_PREFAULT: usize = 256 * 1024;

/// What [`setup_current_thread`] achieved.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct RtStatus {
    /// Memory locked (current and future pages).
    pub memory_locked: bool,
    /// The thread runs under `SCHED_FIFO` at this priority.
    pub fifo_priority: Option<i32>,
    /// Bytes of stack pre-faulted.
    pub stack_prefaulted: usize,
    /// Why a step was skipped, one entry per skipped step.
    pub notes: Vec<String>,
}

impl RtStatus {
    /// One line for logs and status replies.
    pub fn summary(&self) -> String {
        let mut parts = vec![
            match self.fifo_priority {
                Some(p) => format!("SCHED_FIFO {p}"),
                None => "SCHED_OTHER".to_string(),
            },
            if self.memory_locked {
                "memory locked".to_string()
            } else {
                "memory not locked".to_string()
            },
            format!("{} KiB stack pre-faulted", self.stack_prefaulted / 1024),
        ];
        parts.extend(self.notes.iter().cloned());
        parts.join("; ")
    }
}

#[inline(never)]
fn prefault_stack() -> usize {
    let mut buffer = [0u8; STACK_PREFAULT];
    // Touch one byte per page, through a black box so the writes are not optimised away.
    for i in (0..STACK_PREFAULT).step_by(4096) {
        buffer[i] = 1;
    }
    std::hint::black_box(&mut buffer);
    STACK_PREFAULT
}

#[cfg(target_os = "linux")]
fn has_capability(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1u64 << bit) != 0)
}

/// Applies the real-time setup to the calling thread at `SCHED_FIFO` `priority` and, with
/// `lock_memory`, locks the process's memory; never fails, reports what it did.
pub fn setup_current_thread(lock_memory: bool, priority: i32) -> RtStatus {
    let mut status = RtStatus {
        stack_prefaulted: prefault_stack(),
        ..RtStatus::default()
    };
    platform(&mut status, lock_memory, priority);
    status
}

#[cfg(target_os = "linux")]
fn platform(status: &mut RtStatus, lock_memory: bool, priority: i32) {
    const CAP_IPC_LOCK: u32 = 14;
    // Memory.
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into the struct we own.
    let got = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut limit) } == 0;
    let unlimited = got && limit.rlim_cur == libc::RLIM_INFINITY;
    if !lock_memory {
        status
            .notes
            .push("memory locking not requested".to_string());
    } else if unlimited || has_capability(CAP_IPC_LOCK) {
        // SAFETY: mlockall takes flags only.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            status.memory_locked = true;
        } else {
            status.notes.push(format!(
                "mlockall failed: {}",
                std::io::Error::last_os_error()
            ));
        }
    } else {
        status.notes.push(format!(
            "memory not locked: RLIMIT_MEMLOCK is {} bytes and there is no CAP_IPC_LOCK (locking future pages could make allocations fail)",
            limit.rlim_cur
        ));
    }
    // Scheduling.
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: the calling thread's handle and a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        status.fifo_priority = Some(priority);
    } else {
        status.notes.push(format!(
            "SCHED_FIFO not permitted ({}): ordinary scheduling",
            std::io::Error::from_raw_os_error(rc)
        ));
    }
}

#[cfg(not(target_os = "linux"))]
fn platform(status: &mut RtStatus, _lock_memory: bool, _priority: i32) {
    status
        .notes
        .push("real-time setup is implemented for Linux only".to_string());
}

/// Pins the calling thread to `cpu`; false where that is not possible (not Linux, no such CPU).
#[cfg(target_os = "linux")]
pub fn pin_current_thread(cpu: usize) -> bool {
    // SAFETY: cpu_set_t is plain data; CPU_SET stays within it for cpu < CPU_SETSIZE.
    unsafe {
        if cpu >= libc::CPU_SETSIZE as usize {
            return false;
        }
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// Pins the calling thread to `cpu`; false where that is not possible (not Linux, no such CPU).
#[cfg(not(target_os = "linux"))]
pub fn pin_current_thread(_cpu: usize) -> bool {
    false
}

/// CPUs online on this machine (whatever the calling thread's affinity), at least 1.
#[cfg(target_os = "linux")]
pub fn online_cpus() -> usize {
    // SAFETY: sysconf only reads.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    usize::try_from(n).unwrap_or(1).max(1)
}

/// CPUs online on this machine (whatever the calling thread's affinity), at least 1.
#[cfg(not(target_os = "linux"))]
pub fn online_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The calling thread's CPU affinity, restored when dropped (see [`pin_for_now`]).
#[cfg(target_os = "linux")]
pub struct Pinned(Option<libc::cpu_set_t>);

#[cfg(target_os = "linux")]
impl Drop for Pinned {
    fn drop(&mut self) {
        if let Some(set) = &self.0 {
            // SAFETY: `set` is the mask read from this thread before pinning.
            unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) };
        }
    }
}

/// Pins the calling thread to `cpu` until the returned guard is dropped.
#[cfg(target_os = "linux")]
pub fn pin_for_now(cpu: usize) -> Pinned {
    // SAFETY: cpu_set_t is plain data, filled by sched_getaffinity.
    let saved = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        (libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0)
            .then_some(set)
    };
    Pinned(saved.filter(|_| pin_current_thread(cpu)))
}

/// The calling thread's CPU affinity, restored when dropped (see [`pin_for_now`]).
#[cfg(not(target_os = "linux"))]
pub struct Pinned;

/// Pins the calling thread to `cpu` until the returned guard is dropped (a no-op here).
#[cfg(not(target_os = "linux"))]
pub fn pin_for_now(_cpu: usize) -> Pinned {
    Pinned
}

/// The CPU the calling thread runs on now, where the platform says.
#[cfg(target_os = "linux")]
pub fn current_cpu() -> Option<usize> {
    // SAFETY: sched_getcpu takes no arguments and only reads.
    let cpu = unsafe { libc::sched_getcpu() };
    usize::try_from(cpu).ok()
}

/// The CPU the calling thread runs on now, where the platform says.
#[cfg(not(target_os = "linux"))]
pub fn current_cpu() -> Option<usize> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setup_never_fails_and_says_what_it_did() {
        // Without locking: a test must not change the whole test process's memory policy.
        let status = std::thread::spawn(|| setup_current_thread(false, PLANNING_PRIORITY))
            .join()
            .unwrap();
        assert_eq!(status.stack_prefaulted, STACK_PREFAULT);
        let summary = status.summary();
        assert!(summary.contains("SCHED_"), "{summary}");
        if status.fifo_priority.is_none() {
            assert!(!status.notes.is_empty());
        }
    }
}
