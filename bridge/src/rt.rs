//! SCHED_FIFO for the bridge and the watcher (`sched_fifo_priority` in `bridge.toml`,
//! `watch --rt-priority`).
//!
//! Set on the main thread before the Zenoh session opens: Linux threads inherit their
//! creator's policy, so the poll loop and Zenoh's send and receive threads all run at it.
//! Use a priority below the daemon's and the producer's (`[rt]` of pmtemp.toml): the
//! bridge must never preempt the estimator, only the rest of the machine.

/// Asks for SCHED_FIFO at `priority`; the error says why not (privilege, range).
pub fn sched_fifo(priority: u8) -> Result<(), String> {
    if !(1..=99).contains(&priority) {
        return Err(format!("priority {priority} must be 1..=99"));
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: plain system call on the calling thread with a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        Ok(())
    } else {
        let e = std::io::Error::last_os_error();
        Err(format!(
            "SCHED_FIFO {priority} refused ({e}): needs root or CAP_SYS_NICE (systemd: \
             AmbientCapabilities=CAP_SYS_NICE), or a raised RLIMIT_RTPRIO"
        ))
    }
}

/// As [`sched_fifo`], logging a warning and running on at normal priority when refused:
/// a slower alarm path is better than no bridge.
pub fn sched_fifo_or_warn(priority: Option<u8>, who: &str) {
    if let Some(p) = priority {
        match sched_fifo(p) {
            Ok(()) => tracing::info!("{who} runs at SCHED_FIFO {p}"),
            Err(e) => tracing::warn!("{who}: {e}; running at normal priority"),
        }
    }
}
