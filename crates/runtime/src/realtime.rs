//! Real-time scheduling for the loop thread.
//!
//! Contract: `set_fifo_priority(0)` does nothing (normal scheduling);
//! 1–99 puts the calling thread under `SCHED_FIFO` at that priority, so a
//! busy machine cannot delay the tick by a scheduler time slice. Needs root,
//! `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` (systemd: `LimitRTPRIO=`); without it
//! the error says so and the caller decides.

#[derive(Debug, thiserror::Error)]
pub enum RealtimeError {
    #[error("[runtime] realtime_priority = {0}: must be 0 (off) or 1-99")]
    Range(u8),
    #[error(
        "cannot switch the loop thread to SCHED_FIFO priority {priority}: {source} (needs root, CAP_SYS_NICE or LimitRTPRIO)"
    )]
    Denied {
        priority: u8,
        source: std::io::Error,
    },
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` (0: leave it).
pub fn set_fifo_priority(priority: u8) -> Result<(), RealtimeError> {
    if priority == 0 {
        return Ok(());
    }
    if priority > 99 {
        return Err(RealtimeError::Range(priority));
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `sched_setscheduler` with pid 0 changes only the calling
    // thread's policy; `param` is a valid, initialised `sched_param` that
    // lives across the call.
    let result = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if result == 0 {
        Ok(())
    } else {
        Err(RealtimeError::Denied {
            priority,
            source: std::io::Error::last_os_error(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's policy and priority, as the kernel has them.
    fn policy_and_priority() -> (i32, i32) {
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: pid 0 is the calling thread; `param` is a valid
        // `sched_param` the call writes into.
        let policy = unsafe { libc::sched_getscheduler(0) };
        let got = unsafe { libc::sched_getparam(0, &mut param) };
        assert_eq!(got, 0, "{}", std::io::Error::last_os_error());
        (policy, param.sched_priority)
    }

    #[test]
    fn zero_is_a_no_op_and_out_of_range_is_rejected() {
        std::thread::spawn(|| {
            let before = policy_and_priority();
            assert!(set_fifo_priority(0).is_ok());
            assert_eq!(policy_and_priority(), before, "0 leaves the thread alone");
            assert!(matches!(
                set_fifo_priority(100),
                Err(RealtimeError::Range(100))
            ));
            assert_eq!(policy_and_priority(), before);
        })
        .join()
        .unwrap();
    }

    /// On a thread of its own: granted, the thread really is SCHED_FIFO at
    /// the priority asked for; denied (no privilege), the error says why
    /// and the thread is as it was. Either way the outcome is checked
    /// against the kernel's view.
    #[test]
    fn a_granted_priority_is_the_thread_s_and_a_denied_one_changes_nothing() {
        std::thread::spawn(|| {
            let before = policy_and_priority();
            match set_fifo_priority(10) {
                Ok(()) => assert_eq!(policy_and_priority(), (libc::SCHED_FIFO, 10)),
                Err(error) => {
                    assert!(matches!(error, RealtimeError::Denied { priority: 10, .. }));
                    assert!(error.to_string().contains("CAP_SYS_NICE"), "{error}");
                    assert_eq!(policy_and_priority(), before);
                }
            }
        })
        .join()
        .unwrap();
    }
}
