//! How long an event-driven wait on a pmtemp event service may block: part of the
//! contract for every consumer of `estimate_events` and for the daemon on
//! `sample_events`.
//!
//! iceoryx2 0.10's event (both its Unix-datagram and its semaphore trigger share
//! `iceoryx2_cal::event::common`) can lose a wake-up. A notifier moves the listener's
//! state IDLE → PENDING, sends the trigger, then PENDING → NOTIFIED, and skips the
//! trigger while the state is NOTIFIED. When the notifier is descheduled between the
//! send and the last step, a listener can consume the trigger, drain, and block again
//! in the meantime; the late PENDING → NOTIFIED then leaves NOTIFIED behind with no
//! trigger pending, and every later notification is skipped until the listener's wait
//! ends on its own timeout. Measured here (`pmtemp loadtest --wait event --subscriber
//! event`, 20 kHz, normal priority, loaded machine): 24 waits in 15 s ended on their
//! 50 ms timeout with estimates waiting, and the estimates' tail at the subscriber
//! followed the timeout (p99.9 38–48 ms, max 53–59 ms; with this bound 4.2–4.7 ms and
//! 8–12 ms in the same runs, docs/loadtest/RESULTS.md).
//!
//! So a wait must not rely on the notification alone: [`WakeGuard`] bounds it by a
//! few of the recent gaps between arrivals (at least [`WakeGuard::MIN_SLICE_NS`]), and
//! doubles the bound with every wait that finds nothing, up to the caller's idle
//! slice. A lost wake-up then costs about a millisecond instead of the idle slice, and
//! a quiet stream costs a handful of extra wake-ups before the bound is back at the
//! idle slice.

/// The bound of the next wait, learnt from the arrivals so far. Pure arithmetic on
/// caller-supplied `CLOCK_MONOTONIC` times: no clock, no allocation, no panic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WakeGuard {
    idle_slice_ns: u64,
    last_data_ns: Option<u64>,
    /// Smoothed gap between passes that found data (1/8 weight for the newest).
    gap_ns: u64,
    empty_waits: u32,
    late_wakeups: u64,
}

impl WakeGuard {
    /// The shortest bound: below this the extra wake-ups of a quiet stream cost more
    /// than the lost wake-ups they catch.
    pub const MIN_SLICE_NS: u64 = 1_000_000;
    /// The bound is this many smoothed gaps, so that an arrival that is merely late by
    /// the usual jitter does not end the wait first.
    pub const GAPS_PER_SLICE: u64 = 4;

    /// `idle_slice_ns`: the longest the caller ever wants to block (its retry or
    /// signal-check interval).
    pub const fn new(idle_slice_ns: u64) -> Self {
        Self {
            idle_slice_ns,
            last_data_ns: None,
            gap_ns: 0,
            empty_waits: 0,
            late_wakeups: 0,
        }
    }

    /// The longest the next wait may block, ns.
    pub fn slice_ns(&self) -> u64 {
        if self.last_data_ns.is_none() {
            return self.idle_slice_ns;
        }
        let base = (self.gap_ns.saturating_mul(Self::GAPS_PER_SLICE)).max(Self::MIN_SLICE_NS);
        base.saturating_mul(1u64 << self.empty_waits.min(32))
            .min(self.idle_slice_ns)
    }

    /// A wait ended (on a notification or not), and draining afterwards found `got`
    /// items at `now_ns`. `notified`: whether the wait ended before its bound; data
    /// found after a wait that lasted its whole bound is a lost (or very late) wake-up.
    /// Judge it by the time: the event bits of a lost wake-up are still set, so the
    /// wait that ends on its timeout reports them as notifications.
    pub fn after_wait(&mut self, now_ns: u64, got: usize, notified: bool) {
        if got == 0 {
            self.empty_waits = self.empty_waits.saturating_add(1);
            return;
        }
        if !notified {
            self.late_wakeups += 1;
        }
        // A gap that spans empty waits is a pause of the stream, not its rate: it would
        // stretch the bound for long after the stream is back.
        if let Some(last) = self.last_data_ns
            && self.empty_waits == 0
        {
            let gap = now_ns.saturating_sub(last);
            self.gap_ns = if self.gap_ns == 0 {
                gap
            } else {
                self.gap_ns - self.gap_ns / 8 + gap / 8
            };
        }
        self.last_data_ns = Some(now_ns);
        self.empty_waits = 0;
    }

    /// Waits that lasted their whole bound and then found data waiting: wake-ups that
    /// iceoryx2 lost, or that the scheduler delayed past the bound (under CPU
    /// contention the two look the same from here).
    pub fn late_wakeups(&self) -> u64 {
        self.late_wakeups
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn before_any_data_the_wait_is_the_idle_slice() {
        assert_eq!(WakeGuard::new(100 * MS).slice_ns(), 100 * MS);
    }

    #[test]
    fn a_steady_stream_bounds_the_wait_by_a_few_gaps_but_never_below_the_minimum() {
        let mut g = WakeGuard::new(100 * MS);
        for i in 0..100 {
            g.after_wait(i * 50_000, 1, true); // 20 kHz
        }
        assert_eq!(g.slice_ns(), WakeGuard::MIN_SLICE_NS);
        let mut slow = WakeGuard::new(100 * MS);
        for i in 0..100 {
            slow.after_wait(i * 10 * MS, 1, true); // 100 Hz
        }
        let s = slow.slice_ns();
        assert!((39 * MS..=41 * MS).contains(&s), "{s}");
    }

    #[test]
    fn a_quiet_stream_backs_off_to_the_idle_slice_in_a_few_waits() {
        let mut g = WakeGuard::new(100 * MS);
        for i in 0..10 {
            g.after_wait(i * 50_000, 1, true);
        }
        let mut slices = vec![g.slice_ns()];
        while *slices.last().unwrap() < 100 * MS {
            g.after_wait(0, 0, false);
            slices.push(g.slice_ns());
            assert!(slices.len() < 10, "{slices:?}");
        }
        assert!(slices.windows(2).all(|w| w[1] >= w[0]), "{slices:?}");
        // Data again: back to the short bound at once.
        g.after_wait(2_000 * MS, 1, true);
        assert!(g.slice_ns() < 100 * MS);
    }

    #[test]
    fn data_after_a_wait_that_ran_to_its_bound_is_counted_as_a_late_wakeup() {
        let mut g = WakeGuard::new(100 * MS);
        g.after_wait(0, 3, true);
        g.after_wait(MS, 0, false);
        g.after_wait(2 * MS, 5, false);
        assert_eq!(g.late_wakeups(), 1);
    }
}
