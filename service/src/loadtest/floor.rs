//! The machine's own floor, measured in the same invocation as the runs, so that every
//! report says how much of a figure is the pipeline and how much the machine.
//!
//! Two probes, each run before the pipeline runs (never beside them, which would steal
//! the CPUs being measured):
//!
//! * **Freeze probe**: one thread per CPU spins reading `CLOCK_MONOTONIC` and records
//!   every gap: the CPU was taken away from it, by other processes, the kernel or the
//!   hypervisor. On a quiet machine only the last two remain; a virtual machine whose
//!   host deschedules the vCPU shows it here even when the guest's steal time does not.
//!   Gaps on different CPUs that overlap in time are freezes of the whole machine.
//! * **Reference sleeper**: a thread that does nothing but sleep to absolute deadlines at
//!   the run's rate, on the producer's CPU at the producer's priority. Its deadline
//!   misses are the floor of the producer's: no producer can keep deadlines a process
//!   doing nothing else cannot keep. It also gives the CPU cost of one sleep/wake-up,
//!   which decides whether sleeping between samples saves anything at that rate.

use serde::{Deserialize, Serialize};

use super::stats::{Latency, LatencyStats};
use crate::ipc::{now_ns, sleep_until_ns};
use crate::rt::{self, RtOptions};

/// A gap this long in a spinning thread counts as the CPU being taken away.
const GAP_NS: u64 = 10_000;
/// Gaps at least this long are kept with their times, to find freezes shared by all CPUs.
const LONG_GAP_NS: u64 = 1_000_000;
/// Long gaps kept per CPU; more are counted but not located (far more than seen: ~10/s).
const MAX_LONG_GAPS: usize = 100_000;

/// What the freeze probe saw on one CPU.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CpuFreezes {
    pub cpu: usize,
    /// Share of wall time in gaps longer than 10 µs, %.
    pub frozen_pct: f64,
    /// Gaps longer than 1 ms per second.
    pub long_gaps_per_s: f64,
    pub max_gap_ms: f64,
}

/// What the reference sleeper saw.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SleeperFloor {
    pub rate_hz: f64,
    pub cpu: usize,
    pub sched_fifo_priority: Option<u8>,
    /// Wake-up lateness after each absolute deadline.
    pub lateness: LatencyStats,
    /// Wake-ups more than one period late, % (the producer's definition of a miss).
    pub miss_pct: f64,
    /// CPU time of one sleep and wake-up, µs (thread CPU time ÷ wake-ups).
    pub cpu_us_per_wakeup: f64,
}

/// Both probes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FloorReport {
    pub probe_s: f64,
    pub cpus: Vec<CpuFreezes>,
    /// Share of the long-gap time of the first CPU during which every other CPU was in a
    /// long gap too, %: near 100, the machine freezes as a whole.
    pub frozen_together_pct: f64,
    pub sleeper: SleeperFloor,
}

struct SpinResult {
    cpu: usize,
    frozen_ns: u64,
    max_gap_ns: u64,
    long_gaps: Vec<(u64, u64)>,
    long_gap_count: u64,
    wall_ns: u64,
}

fn pin(cpu: usize, sched_fifo_priority: Option<u8>) {
    // Per thread: pid 0 in sched_setaffinity/sched_setscheduler is the calling thread.
    // A refusal is logged by `rt::apply` and the probe measures unpinned.
    rt::apply(&RtOptions {
        sched_fifo_priority,
        cpu_affinity: Some(vec![cpu]),
        lock_memory: false,
    });
}

fn spin(cpu: usize, duration_ns: u64) -> SpinResult {
    pin(cpu, None);
    let mut long_gaps = Vec::with_capacity(MAX_LONG_GAPS.min(4096));
    let mut r = SpinResult {
        cpu,
        frozen_ns: 0,
        max_gap_ns: 0,
        long_gaps: Vec::new(),
        long_gap_count: 0,
        wall_ns: 0,
    };
    let start = now_ns();
    let end = start + duration_ns;
    let mut last = start;
    loop {
        let t = now_ns();
        let gap = t - last;
        if gap > GAP_NS {
            r.frozen_ns += gap;
            r.max_gap_ns = r.max_gap_ns.max(gap);
            if gap >= LONG_GAP_NS {
                r.long_gap_count += 1;
                if long_gaps.len() < MAX_LONG_GAPS {
                    long_gaps.push((last, t));
                }
            }
        }
        last = t;
        if t >= end {
            break;
        }
    }
    r.wall_ns = last - start;
    r.long_gaps = long_gaps;
    r
}

/// Total length of the parts of `a` that every list in `others` also covers.
fn overlap_with_all(a: &[(u64, u64)], others: &[&[(u64, u64)]]) -> u64 {
    let mut total = 0;
    for &(s, e) in a {
        // Intersect [s, e) with the union of each other CPU's gaps, one CPU at a time.
        let mut pieces = vec![(s, e)];
        for other in others {
            let mut next = Vec::new();
            for &(ps, pe) in &pieces {
                for &(os, oe) in other.iter() {
                    let (is, ie) = (ps.max(os), pe.min(oe));
                    if is < ie {
                        next.push((is, ie));
                    }
                }
            }
            pieces = next;
        }
        total += pieces.iter().map(|(s, e)| e - s).sum::<u64>();
    }
    total
}

fn freezes(probe_s: f64, cpus: usize) -> (Vec<CpuFreezes>, f64) {
    let duration_ns = (probe_s * 1e9) as u64;
    let results: Vec<SpinResult> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..cpus)
            .map(|cpu| scope.spawn(move || spin(cpu, duration_ns)))
            .collect();
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
    });
    let per_cpu = results
        .iter()
        .map(|r| {
            let wall_s = r.wall_ns.max(1) as f64 / 1e9;
            CpuFreezes {
                cpu: r.cpu,
                frozen_pct: 100.0 * r.frozen_ns as f64 / r.wall_ns.max(1) as f64,
                long_gaps_per_s: r.long_gap_count as f64 / wall_s,
                max_gap_ms: r.max_gap_ns as f64 / 1e6,
            }
        })
        .collect();
    let together = match results.split_first() {
        Some((first, rest)) if !rest.is_empty() => {
            let first_total: u64 = first.long_gaps.iter().map(|(s, e)| e - s).sum();
            let others: Vec<&[(u64, u64)]> = rest.iter().map(|r| &r.long_gaps[..]).collect();
            if first_total == 0 {
                0.0
            } else {
                100.0 * overlap_with_all(&first.long_gaps, &others) as f64 / first_total as f64
            }
        }
        _ => 0.0,
    };
    (per_cpu, together)
}

fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_THREAD_CPUTIME_ID needs nothing else.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn sleeper(rate_hz: f64, probe_s: f64, cpu: usize, priority: Option<u8>) -> SleeperFloor {
    pin(cpu, priority);
    crate::ipc::minimise_timer_slack();
    let period_ns = ((1e9 / rate_hz) as u64).max(1);
    let wakeups = ((probe_s * 1e9) as u64 / period_ns).max(1);
    let mut lateness = Latency::new();
    let mut missed = 0u64;
    let cpu0 = thread_cpu_ns();
    let start = now_ns() + period_ns;
    for k in 0..wakeups {
        let deadline = start + k * period_ns;
        sleep_until_ns(deadline);
        let late = now_ns().saturating_sub(deadline);
        lateness.record_ns(late);
        if late > period_ns {
            missed += 1;
        }
    }
    let cpu_ns = thread_cpu_ns() - cpu0;
    SleeperFloor {
        rate_hz,
        cpu,
        sched_fifo_priority: priority,
        lateness: lateness.summary().without_cdf(),
        miss_pct: 100.0 * missed as f64 / wakeups as f64,
        cpu_us_per_wakeup: cpu_ns as f64 / wakeups as f64 / 1e3,
    }
}

/// Runs both probes for `probe_s` seconds each; the sleeper at `rate_hz` on `cpu`.
pub fn measure(
    probe_s: f64,
    rate_hz: f64,
    cpu: usize,
    sched_fifo_priority: Option<u8>,
) -> FloorReport {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (per_cpu, frozen_together_pct) = freezes(probe_s, cpus);
    let sleeper = std::thread::scope(|scope| {
        scope
            .spawn(|| sleeper(rate_hz, probe_s, cpu, sched_fifo_priority))
            .join()
            .unwrap_or_default()
    });
    FloorReport {
        probe_s,
        cpus: per_cpu,
        frozen_together_pct,
        sleeper,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_counts_only_time_every_cpu_shares() {
        let a = [(0, 10), (20, 30)];
        let b = [(5, 25)];
        let c = [(0, 100)];
        assert_eq!(overlap_with_all(&a, &[&b]), 5 + 5);
        assert_eq!(overlap_with_all(&a, &[&b, &c]), 10);
        assert_eq!(overlap_with_all(&a, &[&[]]), 0);
    }
}
