//! The bench of one family machine: its calibration runs and thermal identification as
//! scenarios (for `pmtemp simulate`), its motor file (for `pmtemp calibrate --motor`),
//! and its scored runs as recordings carrying the true magnet temperature.
//!
//! Every run is scaled to the machine: speeds to its rated speed (never below
//! [`super::MIN_BENCH_OMEGA_E_RAD_S`] electrical), currents to its rated current. The
//! runs are seconds long so that a machine goes through in well under a minute: the
//! calibration bench keeps the built-in five recordings with fewer current levels, and
//! the thermal network runs `time_scale` times faster than real time where
//! the magnet is not scripted (thermal identification and the scored runs).

use super::FamilyMachine;
use crate::scenario::{Scenario, ScenarioError, StepBlock};
use crate::signal::{Signal, Span, Values};
use pmtemp_tables::recording::{AuxChannel, Recording};

/// Auxiliary channel of the scored recordings holding the plant's true magnet
/// temperature (the thermocouple `t_magnet_c` has sensor noise and quantisation).
pub const TRUTH_CHANNEL: &str = "t_magnet_true_c";

/// Sample rate of the thermal identification run, Hz: a slower logger, as the
/// built-in `thermal-id`, because the thermal model reads 1 s block means.
pub const THERMAL_ID_SAMPLE_RATE_HZ: f64 = 1000.0;
/// Length of the thermal identification run, s: the identification needs 100 blocks
/// of 1 s and free runs of up to 120 s.
pub const THERMAL_ID_DURATION_S: f64 = 150.0;

/// d-current fractions of rated current of the grids (and the envelope's).
const GRID_ID: [f64; 4] = [0.0, -0.25, -0.5, -0.75];
/// q-current fractions of rated current of the grids.
const GRID_IQ: [f64; 7] = [-0.75, -0.4, -0.15, 0.0, 0.2, 0.5, 1.0];
/// Current magnitudes of the staircases, fractions of rated current: two below the
/// small/large region boundary (a quarter of rated current), three above.
const STAIRCASE_LEVELS: [f64; 5] = [0.05, 0.15, 0.3, 0.6, 1.0];
/// Deepest field weakening of a staircase, fraction of rated current.
const STAIRCASE_MAX_ID: f64 = 0.75;
/// Held-out steady points: (position between the lowest and the rated speed, id and iq
/// as fractions of rated current), none on the calibration grid.
const STEADY_POINTS: [(f64, f64, f64); 8] = [
    (0.2, 0.0, 0.45),
    (0.2, -0.35, 0.3),
    (0.5, 0.0, -0.55),
    (0.5, -0.6, 0.6),
    (0.8, -0.15, 0.8),
    (0.8, -0.45, -0.3),
    (1.0, -0.3, 0.35),
    (0.35, -0.1, -0.25),
];

/// One run of a machine's bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchRun {
    /// Stage 1: zero current at four speeds while the magnet warms 20 → 90 °C at about
    /// 2 K/s, the built-in `backemf`'s pace.
    Backemf,
    /// Stages 2-3: staircases in the three sign conditions, magnet near 30 °C.
    Staircase30,
    /// The same near 70 °C.
    Staircase70,
    /// ΔVq tables: an (id, iq) grid, magnet near 30 °C.
    Grid30,
    /// The same near 70 °C.
    Grid70,
    /// Thermal identification: random speed and current blocks, coolant drifting.
    ThermalId,
    /// Scored: held-out steady points off the grid, magnet scripted.
    Steady,
    /// Scored: a drive cycle with standstill, magnet from the thermal network.
    Cycle,
    /// Scored: the first recording of a joined run.
    JoinFirst,
    /// Scored: the second recording of a joined run, its temperatures shifted.
    JoinSecond,
}

impl BenchRun {
    /// The calibration bench, in the order `pmtemp calibrate --data` is given it.
    pub const CALIBRATION: [BenchRun; 5] = [
        BenchRun::Backemf,
        BenchRun::Staircase30,
        BenchRun::Staircase70,
        BenchRun::Grid30,
        BenchRun::Grid70,
    ];

    /// File stem of the run.
    pub fn name(self) -> &'static str {
        match self {
            BenchRun::Backemf => "backemf",
            BenchRun::Staircase30 => "staircase-30",
            BenchRun::Staircase70 => "staircase-70",
            BenchRun::Grid30 => "grid-30",
            BenchRun::Grid70 => "grid-70",
            BenchRun::ThermalId => "thermal-id",
            BenchRun::Steady => "steady",
            BenchRun::Cycle => "cycle",
            BenchRun::JoinFirst => "join-first",
            BenchRun::JoinSecond => "join-second",
        }
    }

    fn seed_offset(self) -> u64 {
        self as u64 + 1
    }
}

/// The true temperatures at the end of a run.
struct EndState {
    t_magnet_c: f64,
    t_winding_c: f64,
}

/// The scored recordings of a machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScoredRun {
    /// Held-out steady points, scored with the tables without a thermal model.
    Steady,
    /// The drive cycle, scored with the tables with the thermal model.
    Cycle,
    /// Two recordings joined across a gap with a magnet temperature jump.
    Joined,
}

impl ScoredRun {
    /// Every scored run.
    pub const ALL: [ScoredRun; 3] = [ScoredRun::Steady, ScoredRun::Cycle, ScoredRun::Joined];

    /// File stem of the recording.
    pub fn name(self) -> &'static str {
        match self {
            ScoredRun::Steady => "steady",
            ScoredRun::Cycle => "cycle",
            ScoredRun::Joined => "joined",
        }
    }
}

/// Every (id, iq) the benches command, as fractions of rated current, or a superset:
/// the voltage limit is checked on it at rated speed.
pub fn current_envelope() -> Vec<(f64, f64)> {
    let iq = [-1.0, -0.5, 0.0, 0.5, 1.0];
    GRID_ID
        .iter()
        .flat_map(|&d| iq.iter().map(move |&q| (d, q)))
        .collect()
}

fn block(speed_rpm: Values, id_a: Values, iq_a: Values, hold_s: Span) -> StepBlock {
    StepBlock {
        speed_rpm,
        id_a,
        iq_a,
        hold_s,
        ramp_s: Span::Fixed(0.0),
        speed_ramp_s: 0.5,
        repeat: 1,
        shuffle: false,
        duration_s: None,
        label: String::new(),
    }
}

fn scripted(value_c: f64, wander_k: f64) -> Option<Signal> {
    Some(Signal {
        random_amplitude: wander_k,
        random_period_s: 6.0,
        ..Signal::constant(value_c)
    })
}

impl FamilyMachine {
    /// The four calibrated speeds, min⁻¹: geometric from the lowest bench speed (just
    /// above the estimator's minimum, so that every speed it estimates at is
    /// calibrated) to rated speed, denser where eq. (3) is most sensitive.
    pub fn bench_speeds_rpm(&self) -> [f64; 4] {
        let hi = self.rated_speed_rpm;
        let lo = (super::MIN_BENCH_OMEGA_E_RAD_S * 60.0
            / (std::f64::consts::TAU * self.motor.pole_pairs as f64))
            .min(hi);
        let ratio = (hi / lo).powf(1.0 / 3.0);
        [lo, lo * ratio, lo * ratio * ratio, hi].map(|n| n.round())
    }

    fn amps(&self, fractions: &[f64]) -> Values {
        Values(
            fractions
                .iter()
                .map(|f| (f * self.rated_current_a).round())
                .collect(),
        )
    }

    /// The scenario of `run`.
    pub fn scenario(&self, run: BenchRun) -> Scenario {
        let mut s = Scenario {
            name: format!("family-{}-{}", self.index, run.name()),
            description: format!(
                "family machine {}: {} ({} pole pairs, {:.4} Wb, {} min^-1, {} A)",
                self.index,
                run.name(),
                self.motor.pole_pairs,
                self.motor.flux_wb,
                self.rated_speed_rpm,
                self.rated_current_a
            ),
            seed: 1000 * u64::from(self.index) + run.seed_offset(),
            sample_rate_hz: self.sample_rate_hz,
            motor: self.motor.clone(),
            inverter: self.inverter.clone(),
            control: self.control.clone(),
            thermal: self.thermal.clone(),
            sensors: self.sensors.clone(),
            ..Scenario::default()
        };
        match run {
            BenchRun::Backemf => self.backemf(&mut s),
            BenchRun::Staircase30 => self.staircase(&mut s, 30.0),
            BenchRun::Staircase70 => self.staircase(&mut s, 70.0),
            BenchRun::Grid30 => self.grid(&mut s, 30.0),
            BenchRun::Grid70 => self.grid(&mut s, 70.0),
            BenchRun::ThermalId => self.thermal_id(&mut s),
            BenchRun::Steady => self.steady(&mut s),
            BenchRun::Cycle => self.cycle(&mut s),
            BenchRun::JoinFirst => self.join_part(&mut s, false),
            BenchRun::JoinSecond => self.join_part(&mut s, true),
        }
        s
    }

    /// A soaked bench with the magnet scripted: coolant and winding start where the
    /// magnet is, the heatsink held at 40 °C, real-time thermal pace.
    fn soaked_bench(s: &mut Scenario, magnet: Option<Signal>, start_c: f64) {
        s.thermal.time_scale = 1.0;
        s.thermal.coolant_c = Signal::constant(start_c);
        s.thermal.initial_winding_c = Some(start_c);
        s.thermal.heatsink_c = Some(Signal::constant(40.0));
        s.thermal.magnet_c = magnet;
    }

    fn backemf(&self, s: &mut Scenario) {
        let mut b = block(
            Values(self.bench_speeds_rpm().to_vec()),
            Values::one(0.0),
            Values::one(0.0),
            Span::Fixed(0.6),
        );
        b.speed_ramp_s = 0.2;
        b.repeat = 12;
        s.steps = vec![b];
        let end_s = s.duration_s();
        let sweep = Signal {
            points: vec![[0.0, 20.0], [end_s, 90.0]],
            ..Signal::constant(20.0)
        };
        Self::soaked_bench(s, Some(sweep), 20.0);
    }

    fn staircase(&self, s: &mut Scenario, magnet_c: f64) {
        let speeds = Values(self.bench_speeds_rpm().to_vec());
        let levels = |sign: f64, scale: f64| {
            let f: Vec<f64> = STAIRCASE_LEVELS.iter().map(|l| sign * scale * l).collect();
            self.amps(&f)
        };
        let hold = Span::Fixed(0.5);
        s.steps = vec![
            block(
                speeds.clone(),
                levels(-1.0, STAIRCASE_MAX_ID),
                Values::one(0.0),
                hold.clone(),
            ),
            block(
                speeds.clone(),
                Values::one(0.0),
                levels(1.0, 1.0),
                hold.clone(),
            ),
            block(speeds, Values::one(0.0), levels(-1.0, 1.0), hold),
        ];
        Self::soaked_bench(s, scripted(magnet_c, 1.5), magnet_c);
    }

    fn grid(&self, s: &mut Scenario, magnet_c: f64) {
        s.steps = vec![block(
            Values(self.bench_speeds_rpm().to_vec()),
            self.amps(&GRID_ID),
            self.amps(&GRID_IQ),
            Span::Fixed(0.25),
        )];
        Self::soaked_bench(s, scripted(magnet_c, 1.5), magnet_c);
    }

    /// Random blocks of 4–12 s (real time: `time_scale` times more) of speed and
    /// current, while the coolant drifts by 8 K.
    fn thermal_id(&self, s: &mut Scenario) {
        s.sample_rate_hz = THERMAL_ID_SAMPLE_RATE_HZ;
        let speeds: Vec<f64> = [0.0, 0.3, 0.5, 0.7, 0.85, 1.0]
            .iter()
            .map(|f| (f * self.rated_speed_rpm).round())
            .collect();
        let mut b = block(
            Values(speeds),
            self.amps(&[0.0, -0.2, -0.4, -0.6]),
            self.amps(&[-0.9, -0.5, -0.2, 0.0, 0.2, 0.5, 0.9]),
            Span::Range {
                min: 4.0,
                max: 12.0,
            },
        );
        b.duration_s = Some(THERMAL_ID_DURATION_S);
        b.ramp_s = Span::Fixed(0.3);
        b.speed_ramp_s = 1.0;
        s.steps = vec![b];
        let coolant_c = self.conditions.cycle_coolant_c - 10.0;
        let half_s = 0.5 * THERMAL_ID_DURATION_S;
        s.thermal.coolant_c = Signal {
            points: vec![
                [0.0, coolant_c],
                [half_s, coolant_c + 8.0],
                [THERMAL_ID_DURATION_S, coolant_c + 4.0],
            ],
            random_amplitude: 0.5,
            random_period_s: 20.0,
            ..Signal::constant(coolant_c)
        };
        s.thermal.initial_magnet_c = Some(coolant_c + 5.0);
        s.thermal.initial_winding_c = Some(coolant_c + 5.0);
        s.thermal.initial_heatsink_c = Some(coolant_c);
    }

    fn steady(&self, s: &mut Scenario) {
        let [lo, .., hi] = self.bench_speeds_rpm();
        s.steps = STEADY_POINTS
            .iter()
            .map(|&(at, id, iq)| {
                let mut b = block(
                    Values::one((lo + at * (hi - lo)).round()),
                    self.amps(&[id]),
                    self.amps(&[iq]),
                    Span::Fixed(0.9),
                );
                b.ramp_s = Span::Fixed(0.05);
                b.speed_ramp_s = 0.3;
                b
            })
            .collect();
        let magnet_c = self.conditions.steady_magnet_c;
        Self::soaked_bench(s, scripted(magnet_c, 2.0), magnet_c - 5.0);
    }
}

/// A drive cycle of 24 s: (start s, end s, id fractions, iq fractions) per phase; the
/// speed profile below as (s, fraction of rated speed).
type CyclePhase = (f64, f64, &'static [f64], &'static [f64]);
const CYCLE_PHASES: [CyclePhase; 11] = [
    (0.0, 1.0, &[0.0], &[0.0, 0.05]),
    (1.0, 3.5, &[-0.2, -0.35, -0.5], &[0.55, 0.7, 0.85, 0.95]),
    (
        3.5,
        7.0,
        &[0.0, -0.05, -0.12],
        &[-0.1, 0.05, 0.15, 0.25, 0.35],
    ),
    (7.0, 9.0, &[-0.3, -0.45, -0.6], &[0.6, 0.75, 0.9]),
    (9.0, 13.0, &[-0.3, -0.45, -0.6], &[0.15, 0.3, 0.45, 0.6]),
    (13.0, 15.5, &[-0.2, -0.35, -0.5], &[-0.9, -0.7, -0.5]),
    (15.5, 18.0, &[0.0, -0.05, -0.12], &[0.0, 0.1, 0.2, 0.3]),
    (18.0, 19.5, &[0.0, -0.1], &[-0.6, -0.4, -0.2]),
    (19.5, 21.0, &[0.0], &[0.0, 0.05, 0.15]),
    (21.0, 22.5, &[-0.2, -0.4], &[0.6, 0.8]),
    (22.5, 24.0, &[-0.1, -0.2], &[0.2, 0.4]),
];
const CYCLE_SPEED: [[f64; 2]; 12] = [
    [0.0, 0.0],
    [1.0, 0.0],
    [3.5, 0.45],
    [7.0, 0.5],
    [9.0, 0.9],
    [13.0, 0.95],
    [15.5, 0.35],
    [18.0, 0.35],
    [19.5, 0.0],
    [21.0, 0.0],
    [22.5, 0.6],
    [24.0, 0.6],
];

impl FamilyMachine {
    fn cycle(&self, s: &mut Scenario) {
        s.speed_profile_rpm = Some(Signal {
            points: CYCLE_SPEED
                .iter()
                .map(|&[t, f]| [t, (f * self.rated_speed_rpm).round()])
                .collect(),
            ..Signal::constant(0.0)
        });
        s.steps = CYCLE_PHASES
            .iter()
            .map(|&(start_s, end_s, id, iq)| {
                let mut b = block(
                    Values(Vec::new()),
                    self.amps(id),
                    self.amps(iq),
                    Span::Range { min: 0.1, max: 1.0 },
                );
                b.duration_s = Some(end_s - start_s);
                b.ramp_s = Span::Choice(vec![0.0, 0.0, 0.2]);
                b
            })
            .collect();
        let c = self.conditions;
        s.thermal.coolant_c = Signal::constant(c.cycle_coolant_c);
        s.thermal.initial_magnet_c = Some(c.cycle_magnet_c);
        s.thermal.initial_winding_c = Some(c.cycle_magnet_c + 5.0);
        s.thermal.initial_heatsink_c = Some(c.cycle_coolant_c + 5.0);
    }

    /// 5 s at 70 % of rated speed under changing load; the second part starts with
    /// magnet and winding `join_jump_k` away from the first's start and the coolant
    /// half of that, as a recording of another day would.
    fn join_part(&self, s: &mut Scenario, second: bool) {
        let mut b = block(
            Values::one((0.7 * self.rated_speed_rpm).round()),
            self.amps(&[0.0, -0.2]),
            self.amps(&[0.2, 0.4, 0.6]),
            Span::Range { min: 0.8, max: 1.5 },
        );
        b.duration_s = Some(5.0);
        s.steps = vec![b];
        let c = self.conditions;
        let shift_k = if second { c.join_jump_k } else { 0.0 };
        let magnet_c = c.join_first_magnet_c + shift_k;
        s.thermal.coolant_c = Signal::constant(c.join_first_magnet_c - 15.0 + 0.5 * shift_k);
        s.thermal.initial_magnet_c = Some(magnet_c);
        s.thermal.initial_winding_c = Some(magnet_c + 3.0);
        s.thermal.initial_heatsink_c = Some(c.join_first_magnet_c - 10.0 + 0.5 * shift_k);
    }

    /// The recording of a scored run, with [`TRUTH_CHANNEL`] added. The joined run's
    /// second recording starts `join_gap_s` plus one sample interval after the
    /// first's last sample, its magnet and winding `join_jump_k` away from where the
    /// first ended (the [`BenchRun::JoinSecond`] scenario alone starts them from the
    /// first's start).
    pub fn scored_recording(&self, run: ScoredRun) -> Result<Recording, ScenarioError> {
        match run {
            ScoredRun::Steady => Ok(self.simulate_scored(self.scenario(BenchRun::Steady))?.0),
            ScoredRun::Cycle => Ok(self.simulate_scored(self.scenario(BenchRun::Cycle))?.0),
            ScoredRun::Joined => {
                let (first, end) = self.simulate_scored(self.scenario(BenchRun::JoinFirst))?;
                let mut second = self.scenario(BenchRun::JoinSecond);
                let jump_k = self.conditions.join_jump_k;
                second.thermal.initial_magnet_c = Some(end.t_magnet_c + jump_k);
                second.thermal.initial_winding_c = Some(end.t_winding_c + jump_k);
                let (second, _) = self.simulate_scored(second)?;
                Ok(join(first, second, self.conditions.join_gap_s))
            }
        }
    }

    /// `s` simulated with [`TRUTH_CHANNEL`] added; also the true state at its end.
    fn simulate_scored(&self, s: Scenario) -> Result<(Recording, EndState), ScenarioError> {
        let (mut rec, truth) = crate::simulate_with_truth(&s)?;
        let last = |v: &[f64]| v.last().copied().unwrap_or(f64::NAN);
        let end = EndState {
            t_magnet_c: last(&truth.t_magnet_c),
            t_winding_c: last(&truth.t_winding_c),
        };
        rec.aux.push(AuxChannel {
            name: TRUTH_CHANNEL.into(),
            values: truth.t_magnet_c,
        });
        Ok((rec, end))
    }

    /// Time of the first sample after the joined run's gap, s.
    pub fn join_time_s(&self) -> f64 {
        let first = self.scenario(BenchRun::JoinFirst);
        let dt_s = 1.0 / first.sample_rate_hz;
        (first.sample_count() as f64 - 1.0) * dt_s + dt_s + self.conditions.join_gap_s
    }

    /// The motor file for `pmtemp calibrate --motor`: the nameplate with the bounds a
    /// user would give, and calibration options scaled to the machine's current and
    /// speed where the defaults are in ampere or min⁻¹.
    pub fn motor_file_toml(&self) -> String {
        let n = self.nameplate;
        let i = self.rated_current_a;
        let dvq_bound_v = (3.0
            * (self.inverter.dead_time_s * self.f_sw_hz() * self.vdc_v()
                + self.inverter.threshold_v))
            .max(10.0)
            .round();
        let lowest_rpm = self.bench_speeds_rpm()[0];
        let sig = |v: f64| super::round_significant(v, 4);
        format!(
            "# Family machine {index} ({magnet}): the nameplate, off the true plant as a real one is.\n\
             motor_id = \"pmtemp-family-{index}\"\n\
             pole_pairs = {pp}\n\
             t0_c = 20.0\n\n\
             [design]\n\
             flux_wb = {{ value = {flux}, min = {flux_lo}, max = {flux_hi} }}\n\
             beta_per_k = {{ value = {beta}, min = {beta_lo}, max = {beta_hi} }}\n\
             ld_h = {{ value = {ld}, min = {ld_lo}, max = {ld_hi} }}\n\
             lq_h = {lq}\n\
             ra_ohm = {{ value = {ra}, min = {ra_lo}, max = {ra_hi} }}\n\
             dvq_v = {{ min = -{dvq}, max = {dvq} }}\n\n\
             [calibration]\n\
             zero_current_tolerance_a = {zero}\n\
             region_boundary_a = {region}\n\
             min_speed_rpm = {min_rpm}\n\n\
             [calibration.steady]\n\
             current_tolerance_a = {tol}\n\n\
             [calibration.grid]\n\
             id_step_a = {step}\n\
             iq_step_a = {step}\n",
            index = self.index,
            magnet = self.magnet.name(),
            pp = self.motor.pole_pairs,
            flux = n.flux_wb,
            flux_lo = sig(n.flux_wb * 0.9),
            flux_hi = sig(n.flux_wb * 1.1),
            beta = n.beta_per_k,
            beta_lo = sig(n.beta_per_k * 1.5),
            beta_hi = sig(n.beta_per_k * 0.5),
            ld = n.ld_h,
            ld_lo = sig(n.ld_h * 0.5),
            ld_hi = sig(n.ld_h * 1.5),
            lq = n.lq_h,
            ra = n.ra_ohm,
            ra_lo = sig(n.ra_ohm * 0.5),
            ra_hi = sig(n.ra_ohm * 2.0),
            dvq = dvq_bound_v,
            zero = sig((0.01 * i).max(0.3)),
            region = (0.25 * i).round(),
            min_rpm = (0.8 * lowest_rpm).round(),
            tol = sig((0.0075 * i).max(0.3)),
            step = (i / 8.0).round().max(1.0),
        )
    }
}

/// `second` appended to `first`, its times shifted to start one sample interval plus
/// `gap_s` after `first`'s last sample. Both must come from the same simulator (the
/// same channels in the same order).
pub fn join(mut first: Recording, mut second: Recording, gap_s: f64) -> Recording {
    let dt_s = match first.t_s.as_slice() {
        [.., a, b] => b - a,
        _ => 0.0,
    };
    let shift_s = first.t_s.last().copied().unwrap_or(0.0) + dt_s + gap_s
        - second.t_s.first().copied().unwrap_or(0.0);
    for t in &mut second.t_s {
        *t += shift_s;
    }
    for (a, b) in first.channels_mut().zip(second.channels_mut()) {
        a.append(b);
    }
    first
        .metadata
        .push(("joined_gap_s".into(), gap_s.to_string()));
    first
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_scenario_of_the_first_machines_is_valid() {
        for k in 0..24 {
            let m = FamilyMachine::draw(k);
            for run in [
                BenchRun::Backemf,
                BenchRun::Staircase30,
                BenchRun::Staircase70,
                BenchRun::Grid30,
                BenchRun::Grid70,
                BenchRun::ThermalId,
                BenchRun::Steady,
                BenchRun::Cycle,
                BenchRun::JoinFirst,
                BenchRun::JoinSecond,
            ] {
                let s = m.scenario(run);
                s.validate()
                    .unwrap_or_else(|e| panic!("machine {k} {}: {e}", run.name()));
                // What `pmtemp simulate --scenario FILE` reads back.
                let text = toml::to_string(&s).expect("scenario serialises");
                let back = Scenario::from_toml_str(&text)
                    .unwrap_or_else(|e| panic!("machine {k} {}: {e}", run.name()));
                assert_eq!(back, s);
            }
            let motor: toml::Table = m.motor_file_toml().parse().expect("motor file is TOML");
            assert_eq!(
                motor["pole_pairs"].as_integer(),
                Some(m.motor.pole_pairs.into())
            );
        }
    }

    #[test]
    fn a_joined_run_jumps_by_the_drawn_temperature_across_the_gap() {
        let m = FamilyMachine::draw(1);
        let rec = m.scored_recording(ScoredRun::Joined).expect("simulates");
        rec.check_lengths()
            .expect("one value per row in every channel");
        let at = rec
            .t_s
            .iter()
            .position(|&t| t >= m.join_time_s() - 1e-9)
            .expect("samples after the gap");
        assert!(
            (rec.t_s[at] - rec.t_s[at - 1] - m.conditions.join_gap_s).abs()
                < 1.01 / m.sample_rate_hz
        );
        let truth = rec.channel(TRUTH_CHANNEL).expect("truth channel");
        let jump_k = truth[at] - truth[at - 1];
        assert!(
            (jump_k - m.conditions.join_jump_k).abs() < 0.5,
            "jump {jump_k} K"
        );
    }
}
