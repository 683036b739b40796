//! Real-time scheduling for the hot-loop threads: SCHED_FIFO and locked memory, when the
//! configuration asks and the process is allowed (CAP_SYS_NICE / `LimitRTPRIO=` in the unit,
//! `LimitMEMLOCK=` for mlockall). Callers warn and carry on with normal scheduling on error.

use std::fmt;

/// Why real-time scheduling could not be set.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeError(pub String);

impl fmt::Display for RealtimeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for RealtimeError {}

/// Locks the process's current and future pages in RAM (no page faults in the loop).
pub fn lock_memory() -> Result<(), RealtimeError> {
    rustix::mm::mlockall(rustix::mm::MlockAllFlags::CURRENT | rustix::mm::MlockAllFlags::FUTURE)
        .map_err(|e| RealtimeError(format!("mlockall: {e}")))
}

/// Puts the calling thread under SCHED_FIFO at `priority` (1..=99).
pub fn set_fifo(priority: u8) -> Result<(), RealtimeError> {
    if !(1..=99).contains(&priority) {
        return Err(RealtimeError(format!(
            "priority {priority} is outside 1..99"
        )));
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    #[allow(
        unsafe_code,
        reason = "sched_setscheduler has no safe wrapper in rustix"
    )]
    // SAFETY: pid 0 is the calling thread; `param` is a valid, initialized sched_param that
    // outlives the call; the call does not retain the pointer.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RealtimeError(format!(
            "sched_setscheduler(SCHED_FIFO, {priority}): {}",
            std::io::Error::last_os_error()
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_priority_is_refused_by_value() {
        let e = set_fifo(0).unwrap_err();
        assert!(e.0.contains("priority 0"), "{e}");
        assert!(set_fifo(100).is_err());
    }
}
