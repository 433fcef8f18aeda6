//! Real-time process settings: SCHED_FIFO priority, CPU affinity, locked memory.
//!
//! All of them are best effort. A protection input must keep running on a machine where
//! the administrator did not grant real-time rights, so [`apply`] never fails: it logs a
//! warning that says exactly what was not obtained, why (errno), and which privilege or
//! systemd setting would grant it, and reports what it got.

use serde::{Deserialize, Serialize};

/// `[rt]` section of the daemon configuration (also used by the producer's flags).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtOptions {
    /// SCHED_FIFO priority 1..=99 for the whole process; absent: normal scheduling.
    #[serde(default)]
    pub sched_fifo_priority: Option<u8>,
    /// CPUs (as numbered by the kernel) the process may run on; absent: all.
    #[serde(default)]
    pub cpu_affinity: Option<Vec<usize>>,
    /// Lock all mapped pages (including the iceoryx2 shared memory) into RAM, so that no
    /// page fault stalls the estimator.
    #[serde(default)]
    pub lock_memory: bool,
}

impl RtOptions {
    /// Checks ranges; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(p) = self.sched_fifo_priority
            && !(1..=99).contains(&p)
        {
            return Err(format!(
                "rt.sched_fifo_priority = {p}: must be 1..=99 (SCHED_FIFO range)"
            ));
        }
        if let Some(cpus) = &self.cpu_affinity {
            if cpus.is_empty() {
                return Err(
                    "rt.cpu_affinity = []: list at least one CPU, or remove the key".into(),
                );
            }
            if let Some(c) = cpus.iter().find(|&&c| c >= libc::CPU_SETSIZE as usize) {
                return Err(format!(
                    "rt.cpu_affinity contains CPU {c}: larger than the kernel's CPU_SETSIZE {}",
                    libc::CPU_SETSIZE
                ));
            }
        }
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.sched_fifo_priority.is_none() && self.cpu_affinity.is_none() && !self.lock_memory
    }
}

/// What [`apply`] obtained.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtReport {
    pub sched_fifo: bool,
    pub affinity: bool,
    pub memory_locked: bool,
    /// One line per setting that could not be obtained (also logged as a warning).
    pub warnings: Vec<String>,
}

fn errno() -> std::io::Error {
    std::io::Error::last_os_error()
}

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<libc::rlim_t> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `lim` is a valid, writable rlimit struct.
    (unsafe { libc::getrlimit(resource, &mut lim) } == 0).then_some(lim.rlim_cur)
}

fn show_limit(v: Option<libc::rlim_t>) -> String {
    match v {
        Some(libc::RLIM_INFINITY) => "unlimited".into(),
        Some(v) => v.to_string(),
        None => "unknown".into(),
    }
}

/// Applies `opts` to the calling process (all threads created afterwards inherit them).
/// Call it after the iceoryx2 ports are created, so that `lock_memory` covers the shared
/// memory already mapped.
pub fn apply(opts: &RtOptions) -> RtReport {
    let mut report = RtReport::default();
    let mut warn = |msg: String| {
        tracing::warn!("{msg}");
        report.warnings.push(msg);
    };

    if let Some(cpus) = &opts.cpu_affinity {
        // SAFETY: cpu_set_t is plain data; zeroed is the empty set; CPU_SET is given
        // indices checked against CPU_SETSIZE by `validate`, re-checked here.
        let result = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if result == 0 {
            report.affinity = true;
            tracing::info!("CPU affinity set to {cpus:?}");
        } else {
            let e = errno();
            let why = match e.raw_os_error() {
                Some(libc::EINVAL) => {
                    "none of these CPUs is online and allowed for this process (cgroup cpuset \
                     or systemd CPUAffinity= may restrict it)"
                }
                Some(libc::EPERM) => "not permitted (needs CAP_SYS_NICE)",
                _ => "unexpected error",
            };
            warn(format!(
                "rt.cpu_affinity {cpus:?} not applied: {why} ({e}); running on all allowed CPUs"
            ));
        }
    }

    if let Some(priority) = opts.sched_fifo_priority {
        let param = libc::sched_param {
            sched_priority: i32::from(priority),
        };
        // SAFETY: `param` is a valid sched_param for the calling process (pid 0).
        let result = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if result == 0 {
            report.sched_fifo = true;
            tracing::info!("scheduling policy SCHED_FIFO, priority {priority}");
        } else {
            let e = errno();
            let why = match e.raw_os_error() {
                Some(libc::EPERM) => format!(
                    "needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {priority} \
                     (systemd: LimitRTPRIO={priority} or AmbientCapabilities=CAP_SYS_NICE; \
                     shell: ulimit -r); the current RLIMIT_RTPRIO is {}. In a container or \
                     with cgroup v2 CPU control, real-time runtime may also be unavailable",
                    show_limit(rlimit(libc::RLIMIT_RTPRIO))
                ),
                Some(libc::EINVAL) => "priority out of range for SCHED_FIFO".into(),
                _ => "unexpected error".into(),
            };
            warn(format!(
                "rt.sched_fifo_priority {priority} not obtained: {why} ({e}); running with \
                 normal scheduling"
            ));
        }
    }

    if opts.lock_memory {
        // MCL_FUTURE under a finite RLIMIT_MEMLOCK would make later mappings (a service
        // opened after a reload) fail outright, so it is only requested when unlimited.
        let limit = rlimit(libc::RLIMIT_MEMLOCK);
        let flags = if limit == Some(libc::RLIM_INFINITY) {
            libc::MCL_CURRENT | libc::MCL_FUTURE
        } else {
            libc::MCL_CURRENT
        };
        // SAFETY: mlockall takes flags only.
        let result = unsafe { libc::mlockall(flags) };
        if result == 0 {
            report.memory_locked = true;
            tracing::info!(
                "memory locked ({})",
                if flags & libc::MCL_FUTURE != 0 {
                    "current and future mappings"
                } else {
                    "current mappings; RLIMIT_MEMLOCK is finite"
                }
            );
        } else {
            let e = errno();
            let why = match e.raw_os_error() {
                Some(libc::EPERM) | Some(libc::ENOMEM) => format!(
                    "needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK larger than the process \
                     (systemd: LimitMEMLOCK=infinity or AmbientCapabilities=CAP_IPC_LOCK; \
                     shell: ulimit -l); the current RLIMIT_MEMLOCK is {} bytes",
                    show_limit(limit)
                ),
                _ => "unexpected error".into(),
            };
            warn(format!(
                "rt.lock_memory not obtained: {why} ({e}); pages may be swapped or faulted"
            ));
        }
    }

    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_the_key() {
        let bad = RtOptions {
            sched_fifo_priority: Some(0),
            ..Default::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .contains("rt.sched_fifo_priority")
        );
        let bad = RtOptions {
            cpu_affinity: Some(vec![]),
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("rt.cpu_affinity"));
        assert!(RtOptions::default().validate().is_ok());
    }

    #[test]
    fn apply_never_fails_and_reports_each_setting() {
        // An affinity to CPU 0 is always satisfiable or cleanly refused; either way we get
        // a report, never a panic or an error.
        let report = apply(&RtOptions {
            cpu_affinity: Some(vec![0]),
            ..Default::default()
        });
        assert!(report.affinity || report.warnings.len() == 1);
        // Restore so the rest of the test process is not pinned.
        let all: Vec<usize> =
            (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect();
        apply(&RtOptions {
            cpu_affinity: Some(all),
            ..Default::default()
        });
    }
}
