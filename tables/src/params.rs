//! Motor parameters of eq. (1)-(3) and their selection by operating condition.
//!
//! The paper fits one parameter set per current *sign condition* (section 4.2) and
//! found one set per condition not accurate enough: it splits each condition into a
//! small- and a large-current region because the q-axis voltage error is strongly
//! non-linear at small current (section 4.4). [`ParameterSets`] holds those 4 × 2 sets
//! and picks one for the present (id, iq).

use serde::{Deserialize, Serialize};

/// Parameters of the steady-state q-axis voltage equation (eq. 3) plus what the
/// simulator needs for the d axis.
///
/// dq quantities are power-invariant, as in the paper. `flux_wb` is Φn, the magnet flux
/// linkage at the reference temperature `t0_c`; eq. (2) makes it
/// `Φ(T) = Φn (1 + β (T − T0))`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotorParameters {
    /// Electrical speed = `pole_pairs` × mechanical speed.
    pub pole_pairs: u32,
    /// Reference temperature T0 of eq. (2).
    pub t0_c: f64,
    /// Φn: magnet flux linkage at `t0_c` (power-invariant dq).
    pub flux_wb: f64,
    /// β: relative flux change per kelvin; negative for every real magnet
    /// (NdFeB about −0.001 /K).
    pub beta_per_k: f64,
    pub ld_h: f64,
    /// Not used by eq. (3); kept for the d-axis equation (simulator, diagnosis).
    pub lq_h: f64,
    pub ra_ohm: f64,
}

/// A parameter that cannot be used in eq. (3).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("motor parameter `{field}` = {value}: {reason}")]
pub struct ParameterError {
    pub field: &'static str,
    pub value: f64,
    pub reason: &'static str,
}

impl MotorParameters {
    /// Parameters that reproduce the paper's Table 1 (75 kW, 6640 min⁻¹ IPM motor,
    /// 4 pole pairs), back-computed from its sensitivities: Φn·|β| = 7.0e-5 Wb/K from
    /// the ΔVq column, β = −0.1034 %/K from the difference of the Φn and β columns,
    /// Ld from the Ld column, Ra from the Ra column (see `sensitivity` and its tests).
    /// `lq_h` is not in Table 1; 0.3 mH is an assumed saliency of about 2.4. T0 = 20 °C
    /// is an assumption too (the paper does not state it).
    pub const PAPER_75KW: MotorParameters = MotorParameters {
        pole_pairs: 4,
        t0_c: 20.0,
        flux_wb: 0.0677,
        beta_per_k: -0.001_034,
        ld_h: 1.278e-4,
        lq_h: 3.0e-4,
        ra_ohm: 7.96e-3,
    };

    /// Flux linkage at magnet temperature `t_c`, eq. (2).
    pub fn flux_at_wb(&self, t_c: f64) -> f64 {
        self.flux_wb * (1.0 + self.beta_per_k * (t_c - self.t0_c))
    }

    /// Steady-state q-axis voltage reference that eq. (1) predicts for magnet
    /// temperature `t_c` and q-axis inverter error `dvq_v` (di/dt = 0).
    pub fn vq_steady_v(
        &self,
        omega_e_rad_s: f64,
        id_a: f64,
        iq_a: f64,
        t_c: f64,
        dvq_v: f64,
    ) -> f64 {
        self.ra_ohm * iq_a
            + omega_e_rad_s * self.ld_h * id_a
            + omega_e_rad_s * self.flux_at_wb(t_c)
            + dvq_v
    }

    /// Steady-state d-axis voltage reference of eq. (1) (di/dt = 0).
    pub fn vd_steady_v(&self, omega_e_rad_s: f64, id_a: f64, iq_a: f64, dvd_v: f64) -> f64 {
        self.ra_ohm * id_a - omega_e_rad_s * self.lq_h * iq_a + dvd_v
    }

    /// Eq. (3): magnet temperature from the q-axis voltage reference.
    ///
    /// Not defined at ωe = 0 (returns ±inf or NaN there); callers gate low speed.
    pub fn temperature_c(
        &self,
        vq_ref_v: f64,
        omega_e_rad_s: f64,
        id_a: f64,
        iq_a: f64,
        dvq_v: f64,
    ) -> f64 {
        let numerator = vq_ref_v
            - self.ra_ohm * iq_a
            - (self.ld_h * id_a + self.flux_wb) * omega_e_rad_s
            - dvq_v;
        self.t0_c + numerator / (self.flux_wb * self.beta_per_k * omega_e_rad_s)
    }

    /// Eq. (9)(10): the q-axis voltage error that makes eq. (3) return `t_magnet_c`.
    ///
    /// The paper prints eq. (10) as `ΔVq = (Tpm − T̂_w/oΔVq)·Φn β ωe`; consistent with
    /// its own eq. (3) the sign is the opposite, `ΔVq = (T̂_w/oΔVq − Tpm)·Φn β ωe`
    /// (subtracting ΔVq in the numerator of eq. 3 changes T̂ by −ΔVq/(Φn β ωe)).
    /// This implements the consistent form; the `eq3_inverts_eq1` test pins it.
    pub fn dvq_for_temperature_v(
        &self,
        vq_ref_v: f64,
        omega_e_rad_s: f64,
        id_a: f64,
        iq_a: f64,
        t_magnet_c: f64,
    ) -> f64 {
        let t_without = self.temperature_c(vq_ref_v, omega_e_rad_s, id_a, iq_a, 0.0);
        (t_without - t_magnet_c) * self.flux_wb * self.beta_per_k * omega_e_rad_s
    }

    /// Checks that eq. (3) is well defined with these parameters.
    pub fn validate(&self) -> Result<(), ParameterError> {
        let err = |field, value, reason| {
            Err(ParameterError {
                field,
                value,
                reason,
            })
        };
        if self.pole_pairs == 0 {
            return err("pole_pairs", 0.0, "must be at least 1");
        }
        let finite = [
            ("t0_c", self.t0_c),
            ("flux_wb", self.flux_wb),
            ("beta_per_k", self.beta_per_k),
            ("ld_h", self.ld_h),
            ("lq_h", self.lq_h),
            ("ra_ohm", self.ra_ohm),
        ];
        for (field, value) in finite {
            if !value.is_finite() {
                return err(field, value, "must be a finite number");
            }
        }
        if self.flux_wb <= 0.0 {
            return err(
                "flux_wb",
                self.flux_wb,
                "must be positive (magnet flux linkage at T0)",
            );
        }
        // Eq. (3) divides by Φn β ωe; a positive β would also invert every sensitivity.
        if self.beta_per_k >= 0.0 || self.beta_per_k < -0.1 {
            return err(
                "beta_per_k",
                self.beta_per_k,
                "must be negative and above -0.1 /K (NdFeB is about -0.001 /K; give it per kelvin, not in %)",
            );
        }
        for (field, value) in [("ld_h", self.ld_h), ("lq_h", self.lq_h)] {
            if value <= 0.0 {
                return err(field, value, "must be positive (henry)");
            }
        }
        if self.ra_ohm < 0.0 {
            return err("ra_ohm", self.ra_ohm, "must not be negative");
        }
        Ok(())
    }
}

/// The paper's current sign conditions (section 4.3), plus the general case that
/// section 5 covers with the voltage-error tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum OperatingCondition {
    /// id < 0, iq = 0: fits Ld (eq. 5).
    NegativeIdZeroIq = 0,
    /// id = 0, iq > 0: fits Ra (eq. 6), motoring.
    ZeroIdPositiveIq = 1,
    /// id = 0, iq < 0: fits Ra (eq. 6), generating.
    ZeroIdNegativeIq = 2,
    /// Anything else, including zero current and id > 0.
    General = 3,
}

impl OperatingCondition {
    pub const ALL: [OperatingCondition; 4] = [
        OperatingCondition::NegativeIdZeroIq,
        OperatingCondition::ZeroIdPositiveIq,
        OperatingCondition::ZeroIdNegativeIq,
        OperatingCondition::General,
    ];

    pub fn name(self) -> &'static str {
        match self {
            OperatingCondition::NegativeIdZeroIq => "id<0,iq=0",
            OperatingCondition::ZeroIdPositiveIq => "id=0,iq>0",
            OperatingCondition::ZeroIdNegativeIq => "id=0,iq<0",
            OperatingCondition::General => "general",
        }
    }
}

/// Current magnitude region within an operating condition (paper, section 4.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CurrentRegion {
    /// |I| ≤ `region_boundary_a`.
    Small = 0,
    /// |I| > `region_boundary_a`.
    Large = 1,
}

impl CurrentRegion {
    pub const ALL: [CurrentRegion; 2] = [CurrentRegion::Small, CurrentRegion::Large];

    pub fn name(self) -> &'static str {
        match self {
            CurrentRegion::Small => "small",
            CurrentRegion::Large => "large",
        }
    }
}

/// Number of parameter sets: 4 conditions × 2 regions.
pub const PARAMETER_SET_COUNT: usize = 8;

/// One parameter set per operating condition and current region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterSets {
    /// A current component with |x| ≤ this counts as zero when classifying.
    pub zero_current_tolerance_a: f64,
    /// Current magnitude |I| = √(id² + iq²) that separates the small and large regions.
    pub region_boundary_a: f64,
    /// `sets[condition as usize][region as usize]`.
    pub sets: [[MotorParameters; 2]; 4],
}

/// A [`ParameterSets`] that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParameterSetsError {
    #[error("parameter set {condition}/{region}: {source}")]
    Set {
        condition: &'static str,
        region: &'static str,
        #[source]
        source: ParameterError,
    },
    #[error("`{field}` = {value}: must be finite and not negative")]
    Threshold { field: &'static str, value: f64 },
    #[error(
        "parameter set {condition}/{region} has {found} pole pairs, set general/small has {expected}: all sets describe one motor"
    )]
    PolePairs {
        condition: &'static str,
        region: &'static str,
        expected: u32,
        found: u32,
    },
}

impl ParameterSets {
    /// The same parameters for every condition and region (design values, or a fit
    /// that did not split by condition).
    pub fn uniform(
        p: MotorParameters,
        zero_current_tolerance_a: f64,
        region_boundary_a: f64,
    ) -> Self {
        Self {
            zero_current_tolerance_a,
            region_boundary_a,
            sets: [[p; 2]; 4],
        }
    }

    /// Operating condition and current region of (id, iq).
    ///
    /// A non-finite current classifies as general/large; the estimator refuses such
    /// samples before it gets here.
    #[inline]
    pub fn classify(&self, id_a: f64, iq_a: f64) -> (OperatingCondition, CurrentRegion) {
        let tol = self.zero_current_tolerance_a;
        let id_zero = id_a.abs() <= tol;
        let iq_zero = iq_a.abs() <= tol;
        let condition = if iq_zero && id_a < -tol {
            OperatingCondition::NegativeIdZeroIq
        } else if id_zero && iq_a > tol {
            OperatingCondition::ZeroIdPositiveIq
        } else if id_zero && iq_a < -tol {
            OperatingCondition::ZeroIdNegativeIq
        } else {
            OperatingCondition::General
        };
        // Squared magnitudes: no square root on the per-sample path.
        let region = if id_a * id_a + iq_a * iq_a <= self.region_boundary_a * self.region_boundary_a
        {
            CurrentRegion::Small
        } else {
            CurrentRegion::Large
        };
        (condition, region)
    }

    /// Index (`condition * 2 + region`, 0..8) and parameters for (id, iq).
    #[inline]
    pub fn select(&self, id_a: f64, iq_a: f64) -> (u8, &MotorParameters) {
        let (condition, region) = self.classify(id_a, iq_a);
        let index = condition as usize * 2 + region as usize;
        (index as u8, &self.sets[condition as usize][region as usize])
    }

    /// Set by its index from [`ParameterSets::select`]; `None` beyond 7.
    pub fn by_index(&self, index: usize) -> Option<&MotorParameters> {
        self.sets.get(index / 2).and_then(|row| row.get(index % 2))
    }

    /// Condition and region of a set index.
    pub fn describe_index(index: usize) -> Option<(OperatingCondition, CurrentRegion)> {
        Some((
            *OperatingCondition::ALL.get(index / 2)?,
            *CurrentRegion::ALL.get(index % 2)?,
        ))
    }

    pub fn validate(&self) -> Result<(), ParameterSetsError> {
        for (field, value) in [
            ("zero_current_tolerance_a", self.zero_current_tolerance_a),
            ("region_boundary_a", self.region_boundary_a),
        ] {
            if !value.is_finite() || value < 0.0 {
                return Err(ParameterSetsError::Threshold { field, value });
            }
        }
        let expected = self.sets[3][0].pole_pairs;
        for condition in OperatingCondition::ALL {
            for region in CurrentRegion::ALL {
                let p = &self.sets[condition as usize][region as usize];
                p.validate().map_err(|source| ParameterSetsError::Set {
                    condition: condition.name(),
                    region: region.name(),
                    source,
                })?;
                if p.pole_pairs != expected {
                    return Err(ParameterSetsError::PolePairs {
                        condition: condition.name(),
                        region: region.name(),
                        expected,
                        found: p.pole_pairs,
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classify_sign_conditions_and_regions() {
        let sets = ParameterSets::uniform(MotorParameters::PAPER_75KW, 1.0, 50.0);
        use CurrentRegion::*;
        use OperatingCondition::*;
        assert_eq!(sets.classify(-30.0, 0.5), (NegativeIdZeroIq, Small));
        assert_eq!(sets.classify(-100.0, 0.0), (NegativeIdZeroIq, Large));
        assert_eq!(sets.classify(0.2, 60.0), (ZeroIdPositiveIq, Large));
        assert_eq!(sets.classify(0.0, -20.0), (ZeroIdNegativeIq, Small));
        assert_eq!(sets.classify(-40.0, 60.0), (General, Large));
        assert_eq!(sets.classify(0.0, 0.0), (General, Small));
        assert_eq!(sets.classify(30.0, 0.0), (General, Small));
        assert_eq!(sets.classify(f64::NAN, 0.0), (General, Large));
    }

    #[test]
    fn select_index_matches_layout() {
        let mut sets = ParameterSets::uniform(MotorParameters::PAPER_75KW, 1.0, 50.0);
        for c in 0..4 {
            for r in 0..2 {
                sets.sets[c][r].ra_ohm = (c * 2 + r) as f64;
            }
        }
        let (i, p) = sets.select(0.0, -200.0);
        assert_eq!(i, 5);
        assert_eq!(p.ra_ohm, 5.0);
        assert_eq!(sets.by_index(5).unwrap().ra_ohm, 5.0);
        assert_eq!(
            ParameterSets::describe_index(5),
            Some((OperatingCondition::ZeroIdNegativeIq, CurrentRegion::Large))
        );
        assert!(sets.by_index(8).is_none());
    }

    #[test]
    fn eq3_inverts_eq1() {
        let p = MotorParameters::PAPER_75KW;
        let vq = p.vq_steady_v(753.98, -69.3, 103.9, 63.0, 1.7);
        let t = p.temperature_c(vq, 753.98, -69.3, 103.9, 1.7);
        assert!((t - 63.0).abs() < 1e-9, "{t}");
        let dvq = p.dvq_for_temperature_v(vq, 753.98, -69.3, 103.9, 63.0);
        assert!((dvq - 1.7).abs() < 1e-12, "{dvq}");
    }

    #[test]
    fn validate_names_the_field() {
        let mut p = MotorParameters::PAPER_75KW;
        p.beta_per_k = -0.1034;
        let e = p.validate().unwrap_err();
        assert_eq!(e.field, "beta_per_k");
        assert!(e.to_string().contains("not in %"));
        p = MotorParameters::PAPER_75KW;
        p.ld_h = f64::NAN;
        assert_eq!(p.validate().unwrap_err().field, "ld_h");
        assert!(MotorParameters::PAPER_75KW.validate().is_ok());
    }
}
