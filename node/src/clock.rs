//! The real-time tick source: absolute sleeps on CLOCK_MONOTONIC.
//!
//! tokio's timer has millisecond granularity (measured on these machines: p99
//! about 2 ms late on a 10 ms interval). `clock_nanosleep(TIMER_ABSTIME)` on a
//! dedicated thread wakes within about 175 us at p99, and sleeping to an
//! absolute deadline means lateness never accumulates.

use std::time::Duration;

/// Nanoseconds on CLOCK_MONOTONIC (system-wide, so two processes can agree on
/// a start instant).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    (ts.tv_sec as u64).saturating_mul(1_000_000_000).saturating_add(ts.tv_nsec as u64)
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (returns at once if it
/// already has). Restarts after signals.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut())
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns`, like [`sleep_until_ns`],
/// but in slices of at most `slice`, asking `stop` before each: a long wait
/// (a start instant seconds ahead) ends within one slice of a stop request,
/// where [`sleep_until_ns`] would sleep through the signal (it restarts after
/// EINTR). Returns true when `stop` asked to stop before the deadline.
pub fn sleep_until_ns_or(deadline_ns: u64, slice: Duration, stop: impl Fn() -> bool) -> bool {
    // At least 1 ns, so a zero slice still makes progress.
    let slice_ns = (slice.as_nanos() as u64).max(1);
    loop {
        if stop() {
            return true;
        }
        let now = monotonic_ns();
        if now >= deadline_ns {
            return false;
        }
        sleep_until_ns(deadline_ns.min(now.saturating_add(slice_ns)));
    }
}

/// Sleeps for `d` (relative), on the same clock.
pub fn sleep_for(d: Duration) {
    sleep_until_ns(monotonic_ns().saturating_add(d.as_nanos() as u64));
}

/// Asks the kernel to wake this thread from its sleeps without timer slack
/// (`PR_SET_TIMERSLACK` 1 ns). A normal (`SCHED_OTHER`) thread's absolute
/// sleeps may otherwise end up to 50 us late by default, so the kernel can
/// batch wake-ups; SCHED_FIFO threads have no slack anyway. Returns whether
/// the kernel took it.
pub fn tighten_timer_slack() -> bool {
    // SAFETY: plain prctl with integer arguments; it only changes this thread's timer slack.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) == 0 }
}

/// What `--rt` achieved.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RtStatus {
    /// SCHED_FIFO was granted.
    pub sched_fifo: bool,
    /// Memory is locked (no page faults on the tick path).
    pub mlockall: bool,
    /// Why something was refused (empty when both worked).
    pub note: String,
}

/// Asks for SCHED_FIFO at `priority` for the calling thread and locks all
/// memory. Either may be refused without privileges: that is reported, not fatal.
///
/// The returned guard puts the thread back to the scheduling it had before
/// when dropped (the memory stays locked until exit). Drop it as soon as the
/// deadline-bound work ends: a thread left above the process's other threads
/// (`chrt -f 40` for the process, 50 for the tick thread) can starve them on
/// its CPU while it waits for them, as the exit path does when it hands the
/// last log lines to the background log writer and spins on the hand-over
/// (measured in the test VM: the VCU never exited until SIGKILL).
pub fn request_realtime(priority: i32) -> (RtStatus, SchedulingGuard) {
    let mut st = RtStatus::default();
    let guard = SchedulingGuard::save();
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: plain syscall wrappers with valid arguments.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        st.sched_fifo = true;
    } else {
        st.note.push_str(&format!("SCHED_FIFO refused ({}); ", std::io::Error::last_os_error()));
    }
    // SAFETY: as above.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        st.mlockall = true;
    } else {
        st.note.push_str(&format!("mlockall refused ({})", std::io::Error::last_os_error()));
    }
    (st, guard)
}

/// The calling thread's scheduling policy and priority, put back on drop
/// (see [`request_realtime`]). Must be dropped on the thread that made it.
#[derive(Debug)]
pub struct SchedulingGuard {
    saved: Option<(libc::c_int, libc::sched_param)>,
}

impl SchedulingGuard {
    fn save() -> Self {
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: plain syscall wrappers; `param` is a valid out-pointer.
        let saved = unsafe {
            let policy = libc::sched_getscheduler(0);
            (policy >= 0 && libc::sched_getparam(0, &mut param) == 0).then_some((policy, param))
        };
        Self { saved }
    }
}

impl Drop for SchedulingGuard {
    fn drop(&mut self) {
        if let Some((policy, param)) = self.saved.take() {
            // SAFETY: restores values the kernel gave us for this thread.
            if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
                tracing::debug!(
                    "could not restore the scheduling policy: {}",
                    std::io::Error::last_os_error()
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absolute_sleep_never_returns_early() {
        let start = monotonic_ns();
        for k in 1..=5u64 {
            let deadline = start + k * 2_000_000;
            sleep_until_ns(deadline);
            assert!(monotonic_ns() >= deadline);
        }
    }

    #[test]
    fn timer_slack_can_be_tightened() {
        assert!(tighten_timer_slack());
        // SAFETY: reading this thread's timer slack.
        let slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
        assert_eq!(slack, 1);
    }

    #[test]
    fn realtime_is_given_back_when_the_guard_drops() {
        // SAFETY: reading this thread's policy.
        let before = unsafe { libc::sched_getscheduler(0) };
        let (st, guard) = request_realtime(1);
        drop(guard);
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, before, "{st:?}");
    }

    #[test]
    fn a_sliced_sleep_ends_at_a_stop_request_long_before_its_deadline() {
        // An hour ahead: without the slices this would sleep for the hour.
        let deadline = monotonic_ns() + 3_600_000_000_000;
        let asked = std::cell::Cell::new(0u32);
        let stop = || {
            asked.set(asked.get() + 1);
            asked.get() >= 3
        };
        assert!(sleep_until_ns_or(deadline, Duration::from_millis(1), stop));
        // Asked before the first slice and after each of two slices.
        assert_eq!(asked.get(), 3);
        assert!(monotonic_ns() < deadline);
    }

    #[test]
    fn a_sliced_sleep_reaches_its_deadline_without_a_stop() {
        let deadline = monotonic_ns() + 5_000_000;
        assert!(!sleep_until_ns_or(deadline, Duration::from_millis(1), || false));
        assert!(monotonic_ns() >= deadline);
    }

    #[test]
    fn past_deadline_returns_at_once() {
        let now = monotonic_ns();
        sleep_until_ns(now.saturating_sub(1_000_000_000));
        assert!(monotonic_ns() - now < 100_000_000);
    }
}
