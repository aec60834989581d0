//! What a 1 kHz thread asks of the OS, shared by the master's haptic loop and the slave's
//! control loop.
//!
//! Both loops sleep to a deadline each tick. How late they wake is set by the thread's timer
//! slack (50 µs by default on Linux) and, on a busy machine, by every other runnable thread:
//! a fair-share scheduler can leave a loop waiting several milliseconds behind network and
//! compiler threads. `SCHED_FIFO` puts the loop ahead of all of them. It needs the
//! privilege (`CAP_SYS_NICE`, or an `rtprio` limit in `/etc/security/limits.conf`); without
//! it the request fails and the loop runs at normal priority, which the caller reports.

/// Asks the kernel for the finest timer slack for this thread (Linux), so that OS sleeps
/// end close to when they were asked to. Returns whether it worked.
pub fn tighten_timer_slack() -> bool {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: prctl(PR_SET_TIMERSLACK, 1) only changes this thread's timer slack.
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0 }
    }
    #[cfg(not(target_os = "linux"))]
    {
        false
    }
}

/// Priority the loops ask for: above ordinary real-time helpers, below the kernel's own
/// threads (99).
pub const LOOP_PRIORITY: i32 = 80;

/// Tries `SCHED_FIFO` at [`LOOP_PRIORITY`] for the calling thread; returns whether it worked.
pub fn try_realtime_priority() -> bool {
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param {
            sched_priority: LOOP_PRIORITY,
        };
        // SAFETY: sets the scheduling policy of the calling thread only.
        unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) == 0 }
    }
    #[cfg(not(target_os = "linux"))]
    {
        false
    }
}

/// Whether the calling thread runs under `SCHED_FIFO`.
pub fn is_realtime() -> bool {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: reads the calling thread's policy only.
        unsafe { libc::sched_getscheduler(0) == libc::SCHED_FIFO }
    }
    #[cfg(not(target_os = "linux"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_that_gets_fifo_reports_it() {
        std::thread::spawn(|| {
            assert!(!is_realtime(), "a new thread starts at normal priority");
            // Whether it is permitted depends on the machine; what it reports must match.
            let granted = try_realtime_priority();
            assert_eq!(is_realtime(), granted);
        })
        .join()
        .unwrap();
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn timer_slack_is_tightened() {
        std::thread::spawn(|| {
            assert!(tighten_timer_slack());
            // SAFETY: reads the calling thread's timer slack.
            let slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
            assert_eq!(slack, 1);
        })
        .join()
        .unwrap();
    }
}
