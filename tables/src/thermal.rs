//! A lumped-parameter thermal model of the motor (magnet and winding nodes, coolant as
//! boundary) and its identification from recordings with thermocouples.
//!
//! The voltage model of eq. (3) says nothing at standstill, at low speed or while the
//! current controller is still moving; the magnet's thermal time constant is minutes,
//! so a thermal model can carry the estimate through those stretches. The estimator
//! fuses the two in a Kalman filter ([`crate::fusion`]).
//!
//! ## Model, per node, in kelvin per second
//!
//! ```text
//! dTm/dt = g_mw (Tw − Tm) + g_mc (Tc − Tm) + k_fe ω̃² + k_fe_i ω̃² ĩ² + c_m
//! dTw/dt = g_wm (Tm − Tw) + g_wc (Tc − Tw) + k_cu ĩ² (1 + α_cu (Tw − 20 °C)) + k_s |ω̃|^1.5 + c_w
//! ```
//!
//! with ω̃ = ωe / `speed_ref_rad_s`, ĩ = |i| / `current_ref_a` (dq current magnitude).
//! The terms are the usual loss laws: rotor eddy-current and iron losses grow with
//! frequency squared (and with current, through the harmonics the current brings),
//! copper loss with Ra(Tw)·|i|², stator iron loss with about f^1.5. `c_m`, `c_w` absorb
//! what the network lacks (a constant path to ambient air). Coefficients are divided by
//! the heat capacity, so no capacity needs to be known.
//!
//! ## Identification ([`identify`])
//! Every recording is cut into blocks of `block_s` of contiguous samples; block means
//! of temperatures and loss features make one regression row per block, with the node's
//! rate from the neighbouring blocks' means (central difference). The conductances and
//! loss coefficients are fitted non-negative (a negative conductance is not physics),
//! the offsets free. Then the fitted magnet node is run free from measured starts over
//! horizons of 10 to 120 s on the same data; the mean squared free-run error per second
//! of horizon becomes the process noise, so the predicted variance grows at least as
//! fast as the model's real error did.

use crate::recording::Recording;
use serde::{Deserialize, Serialize};

/// Temperature coefficient of copper resistance, 1/K (at 20 °C).
pub const COPPER_ALPHA_PER_K: f64 = 0.003_93;
const COPPER_REF_C: f64 = 20.0;

/// The magnet node's coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MagnetNode {
    /// g_mw: conductance to the winding over capacity, 1/s.
    pub to_winding_per_s: f64,
    /// g_mc: conductance to the coolant over capacity, 1/s.
    pub to_coolant_per_s: f64,
    /// k_fe: heating at ω̃ = 1 and no current, K/s.
    pub speed_sq_k_per_s: f64,
    /// k_fe_i: extra heating at ω̃ = 1, ĩ = 1, K/s.
    pub speed_sq_current_sq_k_per_s: f64,
    /// c_m, K/s.
    pub offset_k_per_s: f64,
}

/// The winding node's coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct WindingNode {
    /// g_wm: conductance to the magnet over capacity, 1/s.
    pub to_magnet_per_s: f64,
    /// g_wc: conductance to the coolant over capacity, 1/s.
    pub to_coolant_per_s: f64,
    /// k_cu: copper heating at ĩ = 1 and 20 °C, K/s.
    pub current_sq_k_per_s: f64,
    /// k_s: stator iron heating at ω̃ = 1, K/s.
    pub speed_k_per_s: f64,
    /// c_w, K/s.
    pub offset_k_per_s: f64,
}

/// How well the model fitted its identification data.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ThermalFit {
    /// Blocks (regression rows) used.
    pub blocks: u64,
    /// Length of one block, s.
    pub block_s: f64,
    /// RMS residual of the magnet rate regression, K/s.
    pub magnet_rate_rms_k_per_s: f64,
    /// RMS residual of the winding rate regression, K/s.
    pub winding_rate_rms_k_per_s: f64,
    /// Free-run RMS error of the magnet node (measured winding and coolant as inputs),
    /// per horizon: `(horizon_s, rms_c)`.
    pub magnet_free_run_rms_c: Vec<(f64, f64)>,
    /// Free-run RMS error of the winding node (measured magnet and coolant as inputs).
    pub winding_free_run_rms_c: Vec<(f64, f64)>,
}

/// The thermal network's coefficients: what the filter runs on (copyable, so the
/// estimator holds it without allocation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThermalDynamics {
    /// ω̃ = ωe / this.
    pub speed_ref_rad_s: f64,
    /// ĩ = |i| / this.
    pub current_ref_a: f64,
    pub magnet: MagnetNode,
    pub winding: WindingNode,
    /// Mean coolant temperature of the identification data: the boundary assumed
    /// when a drive reports no coolant temperature.
    pub reference_coolant_c: f64,
}

/// How fast the magnet's temperature moved in the calibration recordings, from their
/// thermocouple: the pace the estimator's fusion filter must follow when it has no
/// thermal model to predict the heating (table file format 4).
///
/// A bench that compresses the thermal run (the simulator's calibration and
/// validation scenarios heat the magnet at 1–3 K/s, thirty times a real motor) needs a
/// filter that expects such rates; a real-pace bench measures a few hundredths of a
/// K/s, below the estimator's default, which then stays.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MagnetHeatingRate {
    /// RMS of dTm/dt between successive steady segments, K/s.
    pub rms_k_per_s: f64,
    /// Pairs of segments it was measured from.
    pub pairs: usize,
}

impl MagnetHeatingRate {
    /// A difference over a longer interval averages the rate over it (a heating and a
    /// cooling between two segments would cancel).
    pub const MAX_PAIR_INTERVAL_S: f64 = 10.0;
    /// Fewer pairs say nothing about a recording's pace.
    pub const MIN_PAIRS: usize = 10;

    /// From `(t_mid_s, t_magnet_c)` of successive steady segments of each recording;
    /// `None` with too few usable pairs.
    pub fn from_segments<'a>(
        recordings: impl IntoIterator<Item = &'a [(f64, f64)]>,
    ) -> Option<Self> {
        let mut sum_sq = 0.0;
        let mut pairs = 0usize;
        for segments in recordings {
            for w in segments.windows(2) {
                let ((t0, m0), (t1, m1)) = (w[0], w[1]);
                let dt = t1 - t0;
                let rate = (m1 - m0) / dt;
                if dt > 0.0 && dt <= Self::MAX_PAIR_INTERVAL_S && rate.is_finite() {
                    sum_sq += rate * rate;
                    pairs += 1;
                }
            }
        }
        (pairs >= Self::MIN_PAIRS).then(|| Self {
            rms_k_per_s: (sum_sq / pairs as f64).sqrt(),
            pairs,
        })
    }

    /// Process noise density of a first-order Gauss-Markov heating rate of correlation
    /// time `correlation_s` whose stationary RMS is this one, K²/s³.
    pub fn rate_noise_k2_per_s3(&self, correlation_s: f64) -> f64 {
        2.0 * self.rms_k_per_s * self.rms_k_per_s / correlation_s
    }

    pub fn validate(&self) -> Result<(), ThermalModelError> {
        if !self.rms_k_per_s.is_finite() || self.rms_k_per_s < 0.0 {
            return Err(ThermalModelError::Field {
                field: "heating_rate.rms_k_per_s",
                value: self.rms_k_per_s,
                reason: "must be finite and not negative",
            });
        }
        Ok(())
    }
}

/// The identified thermal model, stored in the table file (format 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThermalModel {
    pub dynamics: ThermalDynamics,
    /// Growth of the magnet prediction's variance, K²/s (from the free-run errors).
    pub magnet_process_noise_k2_per_s: f64,
    /// Growth of the winding prediction's variance, K²/s.
    pub winding_process_noise_k2_per_s: f64,
    pub fit: ThermalFit,
}

/// Loss-law features of one operating point (or the mean over a block).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LossFeatures {
    /// ω̃².
    pub speed_sq: f64,
    /// ω̃² ĩ².
    pub speed_sq_current_sq: f64,
    /// ĩ².
    pub current_sq: f64,
    /// |ω̃|^1.5.
    pub speed_1p5: f64,
}

impl ThermalDynamics {
    /// The loss features at electrical speed `omega_e_rad_s` and dq current magnitude
    /// squared `current_sq_a2`.
    #[inline]
    pub fn features(&self, omega_e_rad_s: f64, current_sq_a2: f64) -> LossFeatures {
        let w = (omega_e_rad_s / self.speed_ref_rad_s).abs();
        let i2 = current_sq_a2 / (self.current_ref_a * self.current_ref_a);
        LossFeatures {
            speed_sq: w * w,
            speed_sq_current_sq: w * w * i2,
            current_sq: i2,
            speed_1p5: w * w.sqrt(),
        }
    }

    /// dTm/dt, K/s.
    #[inline]
    pub fn magnet_rate(&self, tm_c: f64, tw_c: f64, tc_c: f64, f: &LossFeatures) -> f64 {
        let m = &self.magnet;
        m.to_winding_per_s * (tw_c - tm_c)
            + m.to_coolant_per_s * (tc_c - tm_c)
            + m.speed_sq_k_per_s * f.speed_sq
            + m.speed_sq_current_sq_k_per_s * f.speed_sq_current_sq
            + m.offset_k_per_s
    }

    /// dTw/dt, K/s.
    #[inline]
    pub fn winding_rate(&self, tm_c: f64, tw_c: f64, tc_c: f64, f: &LossFeatures) -> f64 {
        let w = &self.winding;
        w.to_magnet_per_s * (tm_c - tw_c)
            + w.to_coolant_per_s * (tc_c - tw_c)
            + w.current_sq_k_per_s
                * f.current_sq
                * (1.0 + COPPER_ALPHA_PER_K * (tw_c - COPPER_REF_C))
            + w.speed_k_per_s * f.speed_1p5
            + w.offset_k_per_s
    }

    /// ∂(dTw/dt)/∂Tw, 1/s (the copper term makes the winding node's self-coupling
    /// depend on the current).
    #[inline]
    pub fn winding_self_per_s(&self, f: &LossFeatures) -> f64 {
        let w = &self.winding;
        -(w.to_magnet_per_s + w.to_coolant_per_s)
            + w.current_sq_k_per_s * f.current_sq * COPPER_ALPHA_PER_K
    }
}

impl ThermalModel {
    pub fn validate(&self) -> Result<(), ThermalModelError> {
        let d = &self.dynamics;
        let m = &d.magnet;
        let w = &d.winding;
        let fields = [
            ("speed_ref_rad_s", d.speed_ref_rad_s, true),
            ("current_ref_a", d.current_ref_a, true),
            ("magnet.to_winding_per_s", m.to_winding_per_s, false),
            ("magnet.to_coolant_per_s", m.to_coolant_per_s, false),
            ("magnet.speed_sq_k_per_s", m.speed_sq_k_per_s, false),
            (
                "magnet.speed_sq_current_sq_k_per_s",
                m.speed_sq_current_sq_k_per_s,
                false,
            ),
            ("winding.to_magnet_per_s", w.to_magnet_per_s, false),
            ("winding.to_coolant_per_s", w.to_coolant_per_s, false),
            ("winding.current_sq_k_per_s", w.current_sq_k_per_s, false),
            ("winding.speed_k_per_s", w.speed_k_per_s, false),
            (
                "magnet_process_noise_k2_per_s",
                self.magnet_process_noise_k2_per_s,
                false,
            ),
            (
                "winding_process_noise_k2_per_s",
                self.winding_process_noise_k2_per_s,
                false,
            ),
        ];
        for (field, value, strictly) in fields {
            let ok = value.is_finite() && if strictly { value > 0.0 } else { value >= 0.0 };
            if !ok {
                return Err(ThermalModelError::Field {
                    field,
                    value,
                    reason: if strictly {
                        "must be a positive number"
                    } else {
                        "must be finite and not negative"
                    },
                });
            }
        }
        for (field, value) in [
            ("magnet.offset_k_per_s", m.offset_k_per_s),
            ("winding.offset_k_per_s", w.offset_k_per_s),
            ("reference_coolant_c", d.reference_coolant_c),
        ] {
            if !value.is_finite() {
                return Err(ThermalModelError::Field {
                    field,
                    value,
                    reason: "must be finite",
                });
            }
        }
        Ok(())
    }
}

/// Why a thermal model cannot be used or identified.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ThermalModelError {
    #[error("thermal model `{field}` = {value}: {reason}")]
    Field {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error(
        "thermal identification needs the channels t_magnet_c, t_winding_c and t_coolant_c; recording {index} lacks `{channel}`"
    )]
    MissingChannel { index: usize, channel: &'static str },
    #[error(
        "thermal identification found {found} usable blocks of {block_s} s, it needs at least {needed}: record longer (tens of minutes with varied load), the magnet must move by several kelvin"
    )]
    TooLittleData {
        found: usize,
        needed: usize,
        block_s: f64,
    },
    #[error(
        "thermal identification: the data do not determine the {node} node (its regression is singular); vary speed, current and coolant temperature during the recording"
    )]
    Singular { node: &'static str },
}

/// Settings of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalIdOptions {
    /// Block length, s: long against sensor noise and the dead-time ripple, short
    /// against the thermal time constants.
    pub block_s: f64,
    /// Free-run horizons, s.
    pub horizons_s: Vec<f64>,
}

impl Default for ThermalIdOptions {
    fn default() -> Self {
        Self {
            block_s: 1.0,
            horizons_s: vec![10.0, 30.0, 60.0, 120.0],
        }
    }
}

/// One block of contiguous samples, means of everything the model reads.
#[derive(Debug, Clone, Copy)]
struct Block {
    t_s: f64,
    tm_c: f64,
    tw_c: f64,
    tc_c: f64,
    omega_sq: f64,
    omega_sq_i_sq: f64,
    i_sq: f64,
    omega_1p5: f64,
    /// Index of the contiguous run the block belongs to.
    run: usize,
}

/// Minimum number of regression rows.
const MIN_BLOCKS: usize = 100;

/// Identifies a [`ThermalModel`] from recordings with magnet, winding and coolant
/// thermocouples.
pub fn identify(
    recordings: &[&Recording],
    options: &ThermalIdOptions,
) -> Result<ThermalModel, ThermalModelError> {
    let mut speed_ref = 0.0f64;
    let mut current_ref = 0.0f64;
    for (index, r) in recordings.iter().enumerate() {
        for (channel, present) in [
            ("t_magnet_c", r.t_magnet_c.is_some()),
            ("t_winding_c", r.t_winding_c.is_some()),
            ("t_coolant_c", r.t_coolant_c.is_some()),
        ] {
            if !present {
                return Err(ThermalModelError::MissingChannel { index, channel });
            }
        }
        for i in 0..r.len() {
            let w = r.omega_e_rad_s[i].abs();
            let c = r.id_a[i].hypot(r.iq_a[i]);
            if w.is_finite() {
                speed_ref = speed_ref.max(w);
            }
            if c.is_finite() {
                current_ref = current_ref.max(c);
            }
        }
    }
    // References only scale the features; any positive value works.
    let speed_ref = if speed_ref > 0.0 { speed_ref } else { 1.0 };
    let current_ref = if current_ref > 0.0 { current_ref } else { 1.0 };

    let blocks = make_blocks(recordings, options.block_s, speed_ref, current_ref);
    let rows: Vec<(usize, f64, f64)> = (1..blocks.len().saturating_sub(1))
        .filter(|&b| blocks[b - 1].run == blocks[b].run && blocks[b + 1].run == blocks[b].run)
        .map(|b| {
            let dt = blocks[b + 1].t_s - blocks[b - 1].t_s;
            (
                b,
                (blocks[b + 1].tm_c - blocks[b - 1].tm_c) / dt,
                (blocks[b + 1].tw_c - blocks[b - 1].tw_c) / dt,
            )
        })
        .collect();
    if rows.len() < MIN_BLOCKS {
        return Err(ThermalModelError::TooLittleData {
            found: rows.len(),
            needed: MIN_BLOCKS,
            block_s: options.block_s,
        });
    }

    // Columns: four non-negative coefficients, then the free offset.
    let magnet_x: Vec<[f64; 5]> = rows
        .iter()
        .map(|&(b, _, _)| {
            let k = &blocks[b];
            [
                k.tw_c - k.tm_c,
                k.tc_c - k.tm_c,
                k.omega_sq,
                k.omega_sq_i_sq,
                1.0,
            ]
        })
        .collect();
    let magnet_y: Vec<f64> = rows.iter().map(|r| r.1).collect();
    let winding_x: Vec<[f64; 5]> = rows
        .iter()
        .map(|&(b, _, _)| {
            let k = &blocks[b];
            [
                k.tm_c - k.tw_c,
                k.tc_c - k.tw_c,
                k.i_sq * (1.0 + COPPER_ALPHA_PER_K * (k.tw_c - COPPER_REF_C)),
                k.omega_1p5,
                1.0,
            ]
        })
        .collect();
    let winding_y: Vec<f64> = rows.iter().map(|r| r.2).collect();
    let (a, magnet_rms) = non_negative_fit(&magnet_x, &magnet_y)
        .ok_or(ThermalModelError::Singular { node: "magnet" })?;
    let (b, winding_rms) = non_negative_fit(&winding_x, &winding_y)
        .ok_or(ThermalModelError::Singular { node: "winding" })?;

    let reference_coolant_c = blocks.iter().map(|k| k.tc_c).sum::<f64>() / blocks.len() as f64;
    let mut model = ThermalModel {
        dynamics: ThermalDynamics {
            speed_ref_rad_s: speed_ref,
            current_ref_a: current_ref,
            magnet: MagnetNode {
                to_winding_per_s: a[0],
                to_coolant_per_s: a[1],
                speed_sq_k_per_s: a[2],
                speed_sq_current_sq_k_per_s: a[3],
                offset_k_per_s: a[4],
            },
            winding: WindingNode {
                to_magnet_per_s: b[0],
                to_coolant_per_s: b[1],
                current_sq_k_per_s: b[2],
                speed_k_per_s: b[3],
                offset_k_per_s: b[4],
            },
            reference_coolant_c,
        },
        magnet_process_noise_k2_per_s: 0.0,
        winding_process_noise_k2_per_s: 0.0,
        fit: ThermalFit {
            blocks: rows.len() as u64,
            block_s: options.block_s,
            magnet_rate_rms_k_per_s: magnet_rms,
            winding_rate_rms_k_per_s: winding_rms,
            ..ThermalFit::default()
        },
    };
    let (magnet_free, magnet_q) = free_run(
        &model.dynamics,
        &blocks,
        &options.horizons_s,
        options.block_s,
        Node::Magnet,
    );
    let (winding_free, winding_q) = free_run(
        &model.dynamics,
        &blocks,
        &options.horizons_s,
        options.block_s,
        Node::Winding,
    );
    // A floor keeps the filter from trusting a model fitted to noise-free data forever.
    model.magnet_process_noise_k2_per_s = magnet_q.max(1e-6);
    model.winding_process_noise_k2_per_s = winding_q.max(1e-6);
    model.fit.magnet_free_run_rms_c = magnet_free;
    model.fit.winding_free_run_rms_c = winding_free;
    model.validate()?;
    Ok(model)
}

fn make_blocks(
    recordings: &[&Recording],
    block_s: f64,
    speed_ref: f64,
    current_ref: f64,
) -> Vec<Block> {
    let mut blocks = Vec::new();
    let mut run = 0usize;
    for r in recordings {
        let (Some(tm), Some(tw), Some(tc)) = (&r.t_magnet_c, &r.t_winding_c, &r.t_coolant_c) else {
            continue;
        };
        let n = r.len();
        if n < 2 {
            continue;
        }
        let mut intervals: Vec<f64> = r.t_s.windows(2).map(|w| w[1] - w[0]).collect();
        intervals.sort_by(f64::total_cmp);
        let median_dt = intervals[intervals.len() / 2];
        let max_gap = (2.0 * median_dt).max(1e-9);
        run += 1;
        let mut start = 0usize;
        let mut acc = [0.0f64; 8];
        let mut count = 0usize;
        let mut bad = false;
        for i in 0..n {
            if i > start && (r.t_s[i] - r.t_s[i - 1] > max_gap || !(r.t_s[i] > r.t_s[i - 1])) {
                // A gap ends the run: rates across it would be wrong.
                run += 1;
                start = i;
                acc = [0.0; 8];
                count = 0;
                bad = false;
            }
            let w = r.omega_e_rad_s[i] / speed_ref;
            let i2 = (r.id_a[i] * r.id_a[i] + r.iq_a[i] * r.iq_a[i]) / (current_ref * current_ref);
            let values = [
                r.t_s[i],
                tm[i],
                tw[i],
                tc[i],
                w * w,
                w * w * i2,
                i2,
                w.abs() * w.abs().sqrt(),
            ];
            if values.iter().any(|v| !v.is_finite()) {
                bad = true;
            }
            for (a, v) in acc.iter_mut().zip(values) {
                *a += v;
            }
            count += 1;
            if r.t_s[i] - r.t_s[start] >= block_s - 0.5 * median_dt {
                if !bad {
                    let c = count as f64;
                    blocks.push(Block {
                        t_s: acc[0] / c,
                        tm_c: acc[1] / c,
                        tw_c: acc[2] / c,
                        tc_c: acc[3] / c,
                        omega_sq: acc[4] / c,
                        omega_sq_i_sq: acc[5] / c,
                        i_sq: acc[6] / c,
                        omega_1p5: acc[7] / c,
                        run,
                    });
                } else {
                    // A block with a glitch breaks the run, so no rate spans it.
                    run += 1;
                }
                start = i + 1;
                acc = [0.0; 8];
                count = 0;
                bad = false;
            }
        }
    }
    blocks
}

/// Least squares with the first four coefficients held non-negative (active set:
/// the most negative one is fixed at zero and the rest refitted). Returns the
/// coefficients and the RMS residual; `None` when the system is singular.
fn non_negative_fit(x: &[[f64; 5]], y: &[f64]) -> Option<([f64; 5], f64)> {
    let mut active = [true; 5];
    loop {
        let columns: Vec<usize> = (0..5).filter(|&j| active[j]).collect();
        let a = nalgebra::DMatrix::from_fn(x.len(), columns.len(), |r, c| x[r][columns[c]]);
        let b = nalgebra::DVector::from_column_slice(y);
        let svd = a.clone().svd(true, true);
        let max_sv = svd.singular_values.max();
        if !(max_sv > 0.0) || svd.singular_values.min() < max_sv * 1e-10 {
            return None;
        }
        let solution = svd.solve(&b, max_sv * 1e-12).ok()?;
        let mut coefficients = [0.0; 5];
        for (c, &j) in columns.iter().enumerate() {
            coefficients[j] = solution[c];
        }
        let most_negative = (0..4)
            .filter(|&j| active[j] && coefficients[j] < 0.0)
            .min_by(|&p, &q| coefficients[p].total_cmp(&coefficients[q]));
        match most_negative {
            Some(j) => active[j] = false,
            None => {
                let residual = &a * &solution - &b;
                let rms = (residual.norm_squared() / x.len() as f64).sqrt();
                return Some((coefficients, rms));
            }
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Node {
    Magnet,
    Winding,
}

/// Runs one node free from measured starts (the other node and the coolant measured)
/// and returns the RMS error per horizon and the process noise that covers it: the
/// largest mean squared error per second of horizon.
fn free_run(
    model: &ThermalDynamics,
    blocks: &[Block],
    horizons_s: &[f64],
    block_s: f64,
    node: Node,
) -> (Vec<(f64, f64)>, f64) {
    let mut out = Vec::new();
    let mut q = 0.0f64;
    for &horizon in horizons_s {
        let mut sum_sq = 0.0;
        let mut count = 0usize;
        // Starts spaced by a tenth of the horizon: enough samples, bounded work.
        let stride = ((horizon / 10.0) / block_s.max(1e-9)).max(1.0) as usize;
        let mut start = 0usize;
        while start < blocks.len() {
            let run = blocks[start].run;
            let mut temp = match node {
                Node::Magnet => blocks[start].tm_c,
                Node::Winding => blocks[start].tw_c,
            };
            let mut k = start;
            let mut reached = false;
            while k + 1 < blocks.len() && blocks[k + 1].run == run {
                let b = &blocks[k];
                let f = LossFeatures {
                    speed_sq: b.omega_sq,
                    speed_sq_current_sq: b.omega_sq_i_sq,
                    current_sq: b.i_sq,
                    speed_1p5: b.omega_1p5,
                };
                let dt = blocks[k + 1].t_s - b.t_s;
                temp += dt
                    * match node {
                        Node::Magnet => model.magnet_rate(temp, b.tw_c, b.tc_c, &f),
                        Node::Winding => model.winding_rate(b.tm_c, temp, b.tc_c, &f),
                    };
                k += 1;
                if blocks[k].t_s - blocks[start].t_s >= horizon {
                    reached = true;
                    break;
                }
            }
            if reached {
                let truth = match node {
                    Node::Magnet => blocks[k].tm_c,
                    Node::Winding => blocks[k].tw_c,
                };
                sum_sq += (temp - truth).powi(2);
                count += 1;
            }
            start += stride;
        }
        if count > 0 {
            let mse = sum_sq / count as f64;
            out.push((horizon, mse.sqrt()));
            q = q.max(mse / horizon);
        }
    }
    (out, q)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recording generated by the model's own equations: identification must find
    /// the coefficients back.
    fn synthetic(truth: &ThermalDynamics, seconds: f64, rate_hz: f64) -> Recording {
        let n = (seconds * rate_hz) as usize;
        let dt = 1.0 / rate_hz;
        let mut r = Recording::default();
        let (mut tm, mut tw) = (40.0, 45.0);
        let (mut mag, mut win, mut cool) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..n {
            let t = k as f64 * dt;
            // Load blocks of 60 s cycling through speeds and currents.
            let block = (t / 60.0) as usize;
            let omega = [0.0, 400.0, 900.0, 1400.0, 700.0][block % 5];
            let iq = [150.0, 40.0, 120.0, 0.0, 200.0, 80.0, 10.0][block % 7];
            let tc = 35.0 + 10.0 * (t / seconds);
            let f = truth.features(omega, iq * iq);
            let dm = truth.magnet_rate(tm, tw, tc, &f);
            let dw = truth.winding_rate(tm, tw, tc, &f);
            r.t_s.push(t);
            r.id_a.push(0.0);
            r.iq_a.push(iq);
            r.vd_ref_v.push(0.0);
            r.vq_ref_v.push(0.0);
            r.omega_e_rad_s.push(omega);
            mag.push(tm);
            win.push(tw);
            cool.push(tc);
            tm += dt * dm;
            tw += dt * dw;
        }
        r.t_magnet_c = Some(mag);
        r.t_winding_c = Some(win);
        r.t_coolant_c = Some(cool);
        r
    }

    fn truth() -> ThermalDynamics {
        ThermalDynamics {
            speed_ref_rad_s: 1400.0,
            current_ref_a: 200.0,
            magnet: MagnetNode {
                to_winding_per_s: 6.0 / 9000.0,
                to_coolant_per_s: 4.0 / 9000.0,
                speed_sq_k_per_s: 240.0 / 9000.0,
                speed_sq_current_sq_k_per_s: 560.0 / 9000.0,
                offset_k_per_s: -0.001,
            },
            winding: WindingNode {
                to_magnet_per_s: 6.0 / 6000.0,
                to_coolant_per_s: 45.0 / 6000.0,
                current_sq_k_per_s: 800.0 / 6000.0,
                speed_k_per_s: 300.0 / 6000.0,
                offset_k_per_s: 0.0,
            },
            reference_coolant_c: 40.0,
        }
    }

    #[test]
    fn identification_recovers_the_coefficients_of_its_own_model() {
        let t = truth();
        let r = synthetic(&t, 3600.0, 20.0);
        let model = identify(&[&r], &ThermalIdOptions::default()).unwrap();
        let m = &model.dynamics;
        let close = |a: f64, b: f64, what: &str| {
            assert!((a - b).abs() <= 0.05 * b.abs() + 5e-4, "{what}: {a} vs {b}");
        };
        // The features scale with the data's own references; compare the rates.
        for (omega, iq) in [(0.0, 150.0), (900.0, 40.0), (1400.0, 200.0)] {
            let ft = t.features(omega, iq * iq);
            let fm = m.features(omega, iq * iq);
            close(
                m.magnet_rate(60.0, 70.0, 40.0, &fm),
                t.magnet_rate(60.0, 70.0, 40.0, &ft),
                "magnet rate",
            );
            close(
                m.winding_rate(60.0, 70.0, 40.0, &fm),
                t.winding_rate(60.0, 70.0, 40.0, &ft),
                "winding rate",
            );
        }
        let worst = model
            .fit
            .magnet_free_run_rms_c
            .iter()
            .map(|h| h.1)
            .fold(0.0, f64::max);
        assert!(
            worst < 0.2,
            "free run {:?}",
            model.fit.magnet_free_run_rms_c
        );
    }

    #[test]
    fn missing_channel_and_short_data_are_named() {
        let t = truth();
        let mut r = synthetic(&t, 50.0, 10.0);
        let e = identify(&[&r], &ThermalIdOptions::default()).unwrap_err();
        assert!(matches!(e, ThermalModelError::TooLittleData { .. }), "{e}");
        r.t_winding_c = None;
        let e = identify(&[&r], &ThermalIdOptions::default()).unwrap_err();
        assert!(e.to_string().contains("t_winding_c"), "{e}");
    }
}
