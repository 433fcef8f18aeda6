//! The two estimates behind the adaptive wait strategy: when the next sample can appear
//! ([`Cadence`]), and how late the kernel wakes a sleeper ([`WakeLateness`]).
//!
//! The strategy is "sleep until shortly before the next sample is due, then poll".
//! Done naively (last sample's timestamp + period − wake-ahead), it loses on both ends:
//! the producer's own wake-up jitter makes a late sample look like the new schedule, and
//! on virtual machines the kernel's timer wake-up is tens of µs late, which eats the
//! whole wake-ahead. So:
//!
//! * [`Cadence`] reconstructs the producer's absolute deadlines from (sequence, timestamp)
//!   pairs: a sample is never published before its deadline, so the smallest
//!   `timestamp − sequence · period` seen recently is the schedule's phase, and the next
//!   sample cannot appear before `phase + (sequence + 1) · period`.
//! * [`WakeLateness`] tracks the 90th percentile of how late `clock_nanosleep` returned,
//!   and the sleeper asks to be woken that much earlier, so that nine wake-ups in ten
//!   happen `wake_ahead` before the sample instead of after it.

/// Samples per window of the phase minimum: long enough to contain an on-time sample,
/// short enough to follow a schedule that moved (a producer that re-anchored).
const PHASE_WINDOW: u32 = 1024;

/// Reconstructs a fixed-rate producer's schedule from its samples.
#[derive(Debug, Clone)]
pub struct Cadence {
    period_ns: u64,
    /// Smallest phase of the current and of the previous window.
    min_current: Option<i128>,
    min_previous: Option<i128>,
    in_window: u32,
    last_sequence: Option<u64>,
}

impl Cadence {
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns: period_ns.max(1),
            min_current: None,
            min_previous: None,
            in_window: 0,
            last_sequence: None,
        }
    }

    pub fn observe(&mut self, sequence: u64, timestamp_ns: u64) {
        let period = i128::from(self.period_ns);
        let phase = i128::from(timestamp_ns) - i128::from(sequence) * period;
        let restarted = self.last_sequence.is_some_and(|last| sequence < last);
        let floor = self.phase();
        // A phase more than two periods above the floor is a schedule that moved forward
        // (the producer re-anchored after a stall, or restarted): follow it at once. A
        // merely late sample is above the floor by its lateness, and the next on-time one
        // brings the minimum back down.
        if restarted || floor.is_none_or(|f| phase > f + 2 * period) {
            self.min_current = Some(phase);
            self.min_previous = None;
            self.in_window = 0;
        } else {
            self.min_current = Some(self.min_current.map_or(phase, |m| m.min(phase)));
        }
        self.last_sequence = Some(sequence);
        self.in_window += 1;
        if self.in_window >= PHASE_WINDOW {
            self.min_previous = self.min_current;
            self.min_current = None;
            self.in_window = 0;
        }
    }

    fn phase(&self) -> Option<i128> {
        match (self.min_current, self.min_previous) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Earliest time the sample after the last one observed can be published.
    pub fn next_due_ns(&self) -> Option<u64> {
        let phase = self.phase()?;
        let next = i128::from(self.last_sequence?) + 1;
        u64::try_from(phase + next * i128::from(self.period_ns)).ok()
    }
}

/// The quantile of wake-up lateness that [`WakeLateness`] tracks.
const LATENESS_QUANTILE: f64 = 0.9;
/// Step of the quantile tracker, ns: fast enough to learn a VM's tens of µs within a
/// few hundred wake-ups, fine enough to settle within a µs.
const LATENESS_STEP_NS: f64 = 1000.0;

/// Running estimate (stochastic approximation) of a high quantile of wake-up lateness.
#[derive(Debug, Clone, Default)]
pub struct WakeLateness {
    estimate_ns: f64,
}

impl WakeLateness {
    /// How much earlier than the intended time to ask for a wake-up.
    pub fn estimate_ns(&self) -> u64 {
        self.estimate_ns as u64
    }

    /// A sleep that was meant to end at `target_ns` ended `late_ns` after it.
    pub fn observe(&mut self, late_ns: u64, max_ns: u64) {
        let step = if late_ns as f64 > self.estimate_ns {
            LATENESS_QUANTILE * LATENESS_STEP_NS
        } else {
            -(1.0 - LATENESS_QUANTILE) * LATENESS_STEP_NS
        };
        self.estimate_ns = (self.estimate_ns + step).clamp(0.0, max_ns as f64);
    }

    /// A period in which the estimate made sleeping pointless, so nothing was measured:
    /// drift down as if the wake-up had been on time, so that sleeping is tried again
    /// once the machine is quieter.
    pub fn skipped(&mut self) {
        self.observe(0, u64::MAX);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_is_recovered_through_producer_jitter() {
        let period = 50_000u64;
        let start = 1_000_000_000u64;
        let mut c = Cadence::new(period);
        // Deterministic jitter 0..40 µs, one sample in eight on time.
        for k in 0..100u64 {
            let jitter = if k % 8 == 0 { 0 } else { (k * 7919) % 40_000 };
            c.observe(k, start + k * period + jitter);
        }
        assert_eq!(c.next_due_ns(), Some(start + 100 * period));
    }

    #[test]
    fn a_moved_schedule_and_a_restart_are_followed_at_once() {
        let period = 50_000u64;
        let mut c = Cadence::new(period);
        for k in 0..10u64 {
            c.observe(k, k * period);
        }
        // A 20 ms stall re-anchored the producer: same sequence numbers, later times.
        let shift = 20_000_000u64;
        c.observe(10, 10 * period + shift);
        assert_eq!(c.next_due_ns(), Some(11 * period + shift));
        // A late sample (within two periods) does not move the schedule.
        c.observe(11, 11 * period + shift + 60_000);
        assert_eq!(c.next_due_ns(), Some(12 * period + shift));
        // A restarted producer begins again at sequence 0.
        c.observe(0, 5_000_000_000);
        assert_eq!(c.next_due_ns(), Some(5_000_000_000 + period));
    }

    #[test]
    fn the_window_forgets_an_early_outlier() {
        let period = 1_000u64;
        let mut c = Cadence::new(period);
        // One sample 500 ns "early" (say, the first after a clock step), then a steady
        // schedule: after two windows the outlier no longer sets the phase.
        c.observe(0, 10_000);
        for k in 1..=(2 * u64::from(PHASE_WINDOW) + 1) {
            c.observe(k, 10_500 + k * period);
        }
        let last = 2 * u64::from(PHASE_WINDOW) + 1;
        assert_eq!(c.next_due_ns(), Some(10_500 + (last + 1) * period));
    }

    #[test]
    fn lateness_converges_to_its_90th_percentile() {
        let mut w = WakeLateness::default();
        // Lateness uniform over 0..100 µs (deterministic sequence).
        for k in 0..20_000u64 {
            w.observe((k * 7919) % 100_000, 1_000_000);
        }
        let est = w.estimate_ns();
        assert!((85_000..=95_000).contains(&est), "estimate {est} ns");
        for _ in 0..10_000 {
            w.skipped();
        }
        assert_eq!(w.estimate_ns(), 0, "drifts back when nothing is measured");
        for _ in 0..100 {
            w.observe(5_000_000, 30_000);
        }
        assert_eq!(w.estimate_ns(), 30_000, "clamped to the maximum");
    }
}
