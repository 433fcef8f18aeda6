//! Whether the fusion filter still fits its measurements.
//!
//! The filter's error bar is only a promise: it holds while the thermal model, the
//! tables and the signals are what the filter assumes. When they are not (two bench
//! runs joined across a gap with the magnet 40 K colder in the second, a remapped
//! signal, tables of another motor), the measurements disagree with the state by many
//! sigmas, and a filter that down-weights each of them as an outlier never moves. The
//! [`ConsistencyMonitor`] watches the normalised innovations ν = (z − T̂m)/√S of the
//! voltage-model measurements and tells three cases apart:
//!
//! * **An outlier**: a block beyond [`DISAGREEMENT_SIGMAS`] while the state is
//!   confirmed (a block that straddles a current zero crossing can read 10 K off). It
//!   stays down-weighted by the filter, and the estimate, which it did not move, stays
//!   `VALID`.
//! * **A break**: after a pause in the samples longer than a fusion block the state is
//!   a prediction across a time in which anything may have happened to the signals
//!   (logs joined, a producer restarted on another drive), so it is not `VALID` again
//!   until a measurement agrees with it. At standstill after a break the estimate goes
//!   on as a prediction with its growing error bar, without `VALID`.
//! * **A jump across a break**: [`RESEED_AFTER_BLOCKS`] blocks in a row beyond the
//!   limit on the same side before any has agreed since the break. The filter is
//!   re-seeded from the latest measurement.
//! * **A disagreement without a break** is left to the filter: at one operating point a
//!   table's local error beyond its sigma is more likely than a jump of the magnet.
//!   Re-seeding there moved the estimate onto that error (drive cycles of the default
//!   and the second motor: 5 and 8.6 °C off, `VALID`), and withholding `VALID` there
//!   refused most of the estimates of a model that lacks an effect (a DC link or a
//!   switching frequency away from the bench's) while their errors were still small.
//!
//! After a break, while the measurements (or the block being collected) disagree, the
//! estimate carries `INCONSISTENT` and never `VALID`.

/// |ν| beyond which a measurement disagrees with the state (the filter's Huber limit).
pub const DISAGREEMENT_SIGMAS: f64 = 3.0;

/// Disagreeing blocks in a row, on the same side, that make a lasting disagreement
/// (three 20 ms blocks: a jump is re-seeded within 0.1 s of the first block after it,
/// and a single outlier block never is).
pub const RESEED_AFTER_BLOCKS: u32 = 3;

/// Samples a block needs before its running mean is judged (fewer carry too much of
/// the dead-time ripple).
pub const PROVISIONAL_MIN_SAMPLES: u32 = 8;

/// What a completed measurement tells about the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Within the limit, or an outlier not (yet) repeated.
    Keep,
    /// The state no longer fits the measurements: re-seed it from the latest one.
    Reseed,
}

/// Tracks the normalised innovations of the fusion filter (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConsistencyMonitor {
    /// Disagreeing measurements in a row on the side `run_sign`.
    run: u32,
    run_sign: f64,
    /// The latest completed measurement disagreed (an outlier, or more).
    disagreeing: bool,
    /// The block being collected disagrees so far.
    provisional: bool,
    /// No measurement has agreed since the last break in the samples.
    unconfirmed: bool,
}

impl Default for ConsistencyMonitor {
    fn default() -> Self {
        Self::new()
    }
}

impl ConsistencyMonitor {
    /// A monitor that has seen nothing: the first measurement decides.
    pub const fn new() -> Self {
        Self {
            run: 0,
            run_sign: 0.0,
            disagreeing: false,
            provisional: false,
            unconfirmed: false,
        }
    }

    /// The samples paused for longer than a block: the state is unconfirmed until a
    /// measurement agrees with it.
    pub fn after_break(&mut self) {
        self.unconfirmed = true;
    }

    /// A new block starts: its running mean has not been judged yet.
    pub fn block_started(&mut self) {
        self.provisional = false;
    }

    /// Judges the running mean of the block being collected: `distance_c` from the
    /// state with innovation variance `innovation_var_k2`.
    #[inline]
    pub fn judge_running_mean(&mut self, distance_c: f64, innovation_var_k2: f64) {
        let limit = DISAGREEMENT_SIGMAS * DISAGREEMENT_SIGMAS * innovation_var_k2;
        // NaN compares false: an unjudgeable mean does not clear an earlier verdict.
        if distance_c * distance_c > limit {
            self.provisional = true;
        }
    }

    /// Takes the normalised innovation of a completed measurement (NaN: none could be
    /// formed, nothing changes).
    pub fn on_measurement(&mut self, normalised: f64) -> Verdict {
        if !normalised.is_finite() {
            return Verdict::Keep;
        }
        self.disagreeing = normalised.abs() > DISAGREEMENT_SIGMAS;
        if self.disagreeing {
            let sign = normalised.signum();
            self.run = if sign == self.run_sign {
                self.run + 1
            } else {
                1
            };
            self.run_sign = sign;
        } else {
            self.run = 0;
            self.run_sign = 0.0;
            self.unconfirmed = false;
        }
        if self.unconfirmed && self.run >= RESEED_AFTER_BLOCKS {
            Verdict::Reseed
        } else {
            Verdict::Keep
        }
    }

    /// The filter was re-seeded from the latest measurement: the disagreement that
    /// caused it is history, but the estimate stays unconfirmed until the next
    /// measurement agrees with the new state.
    pub fn reseeded(&mut self) {
        self.run = 0;
        self.run_sign = 0.0;
        self.disagreeing = false;
        self.unconfirmed = true;
    }

    /// The latest completed measurement agreed with the state.
    #[inline]
    pub fn last_agreed(&self) -> bool {
        !self.disagreeing
    }

    /// After a break, the measurements disagree with the state: the latest one, or
    /// the block being collected.
    #[inline]
    pub fn inconsistent(&self) -> bool {
        self.unconfirmed && (self.run >= 1 || self.provisional)
    }

    /// The estimate may be `VALID` as far as consistency goes.
    #[inline]
    pub fn allows_valid(&self) -> bool {
        !self.inconsistent() && !self.unconfirmed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_a_break_outliers_are_left_to_the_filter() {
        let mut m = ConsistencyMonitor::new();
        for _ in 0..10 {
            assert_eq!(m.on_measurement(0.7), Verdict::Keep);
        }
        for _ in 0..10 {
            m.block_started();
            m.judge_running_mean(10.0, 1.0);
            assert_eq!(m.on_measurement(6.0), Verdict::Keep);
            assert!(m.allows_valid() && !m.inconsistent());
        }
    }

    #[test]
    fn a_jump_across_a_break_is_reseeded_after_three_blocks_on_one_side() {
        let mut m = ConsistencyMonitor::new();
        m.on_measurement(0.2);
        m.after_break();
        assert_eq!(m.on_measurement(20.0), Verdict::Keep);
        assert_eq!(m.on_measurement(18.0), Verdict::Keep);
        assert_eq!(m.on_measurement(19.0), Verdict::Reseed);
        m.reseeded();
        assert!(!m.allows_valid());
        assert_eq!(m.on_measurement(0.5), Verdict::Keep);
        assert!(m.allows_valid());
    }

    #[test]
    fn outliers_alternating_in_sign_are_not_a_jump() {
        let mut m = ConsistencyMonitor::new();
        for _ in 0..50 {
            m.on_measurement(0.5);
        }
        for k in 0..4 {
            let nu = if k % 2 == 0 { 3.5 } else { -3.5 };
            assert_eq!(m.on_measurement(nu), Verdict::Keep);
        }
    }

    #[test]
    fn a_break_needs_an_agreeing_measurement() {
        let mut m = ConsistencyMonitor::new();
        m.on_measurement(0.1);
        m.after_break();
        assert!(!m.allows_valid() && !m.inconsistent());
        m.on_measurement(0.3);
        assert!(m.allows_valid());
    }

    #[test]
    fn a_running_mean_far_off_marks_the_block_until_the_next_starts() {
        let mut m = ConsistencyMonitor::new();
        m.judge_running_mean(1.0, 1.0);
        assert!(m.allows_valid());
        m.after_break();
        m.judge_running_mean(40.0, 2.0);
        assert!(m.inconsistent());
        m.judge_running_mean(f64::NAN, 1.0);
        assert!(m.inconsistent());
        m.block_started();
        assert!(!m.inconsistent() && !m.allows_valid());
    }
}
