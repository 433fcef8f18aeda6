//! Fixed-rate pacing on absolute deadlines.
//!
//! Deadline `k` is `start + offset_k` (for a fixed rate, `offset_k = k · period`), never
//! "previous wake-up + period": a late wake-up therefore never shifts the schedule, and the
//! long-run rate is exact. A sample published more than one nominal period after its
//! deadline counts as a missed deadline. After a stall longer than `max_catch_up_ns`
//! (a suspended process, a debugger) the schedule is moved forward instead of publishing a
//! burst that would overflow every subscriber buffer; those periods are counted as skipped.

use crate::ipc::{now_ns, sleep_until_ns};

/// How the pacer waits for a deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PacerConfig {
    /// Nominal period; lateness beyond it is a missed deadline.
    pub period_ns: u64,
    /// Sleep until this long before the deadline, then spin; 0 sleeps all the way
    /// (cheapest on CPU; the wake-up latency of the kernel then shows as lateness).
    pub spin_ns: u64,
    /// Lateness after which the schedule is re-anchored at "now".
    pub max_catch_up_ns: u64,
}

/// Counters of a pacing run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PacerStats {
    pub deadlines: u64,
    /// Deadlines met more than one period late.
    pub missed: u64,
    pub max_late_ns: u64,
    pub total_late_ns: u128,
    /// Times the schedule was re-anchored after a stall.
    pub resyncs: u64,
    /// Periods dropped by re-anchoring (no sample exists for them).
    pub skipped_periods: u64,
}

#[derive(Debug)]
pub struct Pacer {
    config: PacerConfig,
    start_ns: u64,
    stats: PacerStats,
}

impl Pacer {
    pub fn new(config: PacerConfig, start_ns: u64) -> Self {
        Self {
            config,
            start_ns,
            stats: PacerStats::default(),
        }
    }

    pub fn stats(&self) -> &PacerStats {
        &self.stats
    }

    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// Whether the deadline `offset_ns` after the start has passed (waiting for it would
    /// return at once).
    pub fn is_due(&self, offset_ns: u64) -> bool {
        now_ns() >= self.start_ns.saturating_add(offset_ns)
    }

    /// How many deadlines, from the one `offset_ns` after the start on, have passed: the
    /// backlog of a producer whose next sample is due at `offset_ns`.
    pub fn deadlines_passed(&self, offset_ns: u64) -> u64 {
        let deadline = self.start_ns.saturating_add(offset_ns);
        match now_ns().checked_sub(deadline) {
            Some(late) => late / self.config.period_ns.max(1) + 1,
            None => 0,
        }
    }

    /// Blocks until the deadline `offset_ns` after the start, then returns the lateness
    /// in nanoseconds (0 when on time). `interrupted` is polled while waiting so that a
    /// signal ends even a long wait promptly.
    pub fn wait(&mut self, offset_ns: u64, interrupted: &dyn Fn() -> bool) -> u64 {
        let deadline = self.start_ns.saturating_add(offset_ns);
        let sleep_target = deadline.saturating_sub(self.config.spin_ns);
        // Long sleeps (slow replays) wake at least every 50 ms to notice a signal.
        loop {
            let now = now_ns();
            if now >= sleep_target || interrupted() {
                break;
            }
            sleep_until_ns(sleep_target.min(now + 50_000_000));
        }
        while now_ns() < deadline && !interrupted() {
            std::hint::spin_loop();
        }
        let now = now_ns();
        let late = now.saturating_sub(deadline);
        self.account(late);
        late
    }

    fn account(&mut self, late: u64) {
        let s = &mut self.stats;
        s.deadlines += 1;
        s.max_late_ns = s.max_late_ns.max(late);
        s.total_late_ns += u128::from(late);
        if late > self.config.period_ns {
            s.missed += 1;
        }
        if late > self.config.max_catch_up_ns && self.config.period_ns > 0 {
            let skipped = late / self.config.period_ns;
            s.resyncs += 1;
            s.skipped_periods += skipped;
            self.start_ns += late;
            tracing::warn!(
                "producer stalled {:.1} ms (more than the {:.1} ms catch-up limit); \
                 schedule moved forward, {skipped} periods skipped",
                late as f64 / 1e6,
                self.config.max_catch_up_ns as f64 / 1e6
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pacer(period_ns: u64) -> Pacer {
        Pacer::new(
            PacerConfig {
                period_ns,
                spin_ns: 0,
                max_catch_up_ns: 100_000_000,
            },
            now_ns(),
        )
    }

    #[test]
    fn absolute_deadlines_do_not_drift() {
        // 200 periods of 1 ms: the end time is fixed by the schedule, whatever the
        // individual wake-up latencies were.
        let mut p = pacer(1_000_000);
        let start = p.start_ns();
        for k in 1..=200u64 {
            p.wait(k * 1_000_000, &|| false);
        }
        let elapsed = now_ns() - start;
        assert!(elapsed >= 200_000_000, "finished early: {elapsed} ns");
        // Drift would add up each wake-up latency; absolute deadlines keep the total
        // within one late wake-up of the schedule.
        assert!(elapsed < 200_000_000 + 20_000_000, "drifted: {elapsed} ns");
        assert_eq!(p.stats().deadlines, 200);
    }

    #[test]
    fn late_deadlines_are_counted_and_a_stall_resyncs() {
        let mut p = pacer(1_000_000);
        // A deadline 150 ms in the past: missed, and beyond the catch-up limit.
        p.start_ns -= 150_000_000;
        let late = p.wait(0, &|| false);
        assert!(late >= 150_000_000);
        assert_eq!(p.stats().missed, 1);
        assert_eq!(p.stats().resyncs, 1);
        assert!(p.stats().skipped_periods >= 150);
        // After the resync the next deadline is on schedule again.
        let late = p.wait(2_000_000, &|| false);
        assert!(late < 1_000_000 || p.stats().missed == 2);
        assert_eq!(p.stats().resyncs, 1);
    }

    #[test]
    fn the_backlog_counts_passed_deadlines() {
        let p = pacer(1_000_000);
        assert_eq!(p.deadlines_passed(1_000_000_000), 0, "a second ahead");
        let mut late = pacer(1_000_000);
        late.start_ns -= 10_500_000;
        // Deadlines at 0, 1, ..., 10 ms after the start have passed: eleven.
        assert_eq!(late.deadlines_passed(0), 11);
        assert_eq!(late.deadlines_passed(5_000_000), 6);
    }

    #[test]
    fn interruption_ends_a_long_wait() {
        let mut p = pacer(1_000_000);
        let t = now_ns();
        p.wait(10_000_000_000, &|| true);
        assert!(now_ns() - t < 1_000_000_000);
    }
}
