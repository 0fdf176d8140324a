//! What a robot's real-time processes ask the OS for: real-time scheduling for the control
//! loop, and a bound on how long an idle CPU takes to wake up for an event (PM QoS). Both are
//! requests: without the privilege they return why not, and the process runs on without them.

use std::fs::{File, OpenOptions};
use std::io::Write;

/// Real-time scheduling for the calling thread (SCHED_FIFO, priority 20), as a robot's control
/// process would run; call it first thing in `main`, so every thread started later (the compute
/// pool, iceoryx2) inherits it. Returns why not, when the OS refuses (no privilege).
pub fn realtime_priority() -> Result<(), String> {
    let param = libc::sched_param { sched_priority: 20 };
    // SAFETY: plain syscall on the calling thread with a valid sched_param.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

/// The calling thread at [`realtime_priority`] until the guard is dropped, then back at the
/// policy it had: for a tool that measures what the control loop sees, after it has started
/// its child processes (they would inherit the policy).
pub struct RealtimeScope {
    policy: libc::c_int,
    param: libc::sched_param,
}

/// Puts the calling thread at [`realtime_priority`] for the guard's life; returns why not.
pub fn realtime_scope() -> Result<RealtimeScope, String> {
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscalls on the calling thread with a valid sched_param.
    let policy = unsafe {
        libc::sched_getparam(0, &mut param);
        libc::sched_getscheduler(0)
    };
    realtime_priority()?;
    Ok(RealtimeScope { policy, param })
}

impl Drop for RealtimeScope {
    fn drop(&mut self) {
        // SAFETY: plain syscall on the calling thread with the sched_param it had.
        unsafe { libc::sched_setscheduler(0, self.policy, &self.param) };
    }
}

/// The lowest CPU priority for the calling thread (SCHED_IDLE), for batch work that must give
/// way to the control loop and the inference server: it runs only on CPU time they leave idle.
/// Call it first thing in `main`, so every thread started later inherits it. Lowering one's own
/// priority needs no privilege; returns why not when the OS refuses anyway.
pub fn background_priority() -> Result<(), String> {
    set_policy(libc::SCHED_IDLE)
}

/// The calling thread back at normal priority (SCHED_OTHER, nice 0): a thread of a background
/// process that others wait on (the learner's intake).
pub fn normal_priority() -> Result<(), String> {
    set_policy(libc::SCHED_OTHER)
}

/// A non-real-time scheduling policy for the calling thread.
fn set_policy(policy: libc::c_int) -> Result<(), String> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: plain syscall on the calling thread with a valid sched_param.
    let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

/// Sleeps of the calling thread end when asked, not up to 50 us later (the default timer
/// slack): a timed wait, such as a batch gathered until a deadline, stays on time.
pub fn precise_sleeps() {
    // SAFETY: plain prctl on the calling thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
}

/// The scheduling policy of the calling thread, by name (for logs and tests).
pub fn scheduling_policy() -> &'static str {
    // SAFETY: plain syscall on the calling thread.
    match unsafe { libc::sched_getscheduler(0) } {
        libc::SCHED_OTHER => "SCHED_OTHER",
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_BATCH => "SCHED_BATCH",
        libc::SCHED_IDLE => "SCHED_IDLE",
        _ => "unknown",
    }
}

/// The PM QoS device: a value written to it bounds the CPU wake-up latency, for as long as
/// the file stays open.
const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// A held PM QoS request: while it lives, idle CPUs stay out of idle states that take longer
/// than the bound to leave (on a VM, halting the virtual CPU, whose wake-up goes through the
/// host). This is what `cyclictest` and real-time robot setups do. The kernel drops the request
/// when the guard is dropped (the file closed), also when the process dies.
pub struct WakeLatency {
    _file: File,
}

/// Asks that no CPU take longer than `max_us` microseconds to wake up (0: the shallowest idle
/// state only). Returns why not (needs write access to `/dev/cpu_dma_latency`, usually root).
pub fn request_wake_latency(max_us: i32) -> Result<WakeLatency, String> {
    let err = |e: std::io::Error| format!("{CPU_DMA_LATENCY}: {e}");
    let mut file = OpenOptions::new()
        .write(true)
        .open(CPU_DMA_LATENCY)
        .map_err(err)?;
    file.write_all(&max_us.to_ne_bytes()).map_err(err)?;
    Ok(WakeLatency { _file: file })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_realtime_scope_gives_the_old_policy_back() {
        // a thread of its own: the policy is per thread
        std::thread::spawn(|| {
            let before = scheduling_policy();
            // without the privilege nothing may have changed either
            if let Ok(scope) = realtime_scope() {
                assert_eq!(scheduling_policy(), "SCHED_FIFO");
                drop(scope);
            }
            assert_eq!(scheduling_policy(), before);
        })
        .join()
        .unwrap();
    }
}
