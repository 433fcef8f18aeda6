//! In-memory form of a bench or field recording: named channels, one value per row.
//!
//! Columnar because calibration scans whole channels. Reading and writing files (CSV,
//! binary) lives in `pmtemp-recording`; this module is pure data so that the simulator,
//! calibration and the offline estimator share one type.

use pmtemp_shared::{AUX_CHANNELS, InverterSample, channel};

/// Column names of the recording format. Units are in the names.
pub mod names {
    pub const T_S: &str = "t_s";
    pub const ID_A: &str = "id_a";
    pub const IQ_A: &str = "iq_a";
    pub const VD_REF_V: &str = "vd_ref_v";
    pub const VQ_REF_V: &str = "vq_ref_v";
    pub const SPEED_RPM: &str = "speed_rpm";
    pub const OMEGA_E_RAD_S: &str = "omega_e_rad_s";
    pub const ID_REF_A: &str = "id_ref_a";
    pub const IQ_REF_A: &str = "iq_ref_a";
    pub const THETA_E_RAD: &str = "theta_e_rad";
    pub const VDC_V: &str = "vdc_v";
    pub const T_MAGNET_C: &str = "t_magnet_c";
    pub const T_WINDING_C: &str = "t_winding_c";
    pub const T_COOLANT_C: &str = "t_coolant_c";
}

/// A named channel that is not part of the standard set (kept for diagnosis).
#[derive(Debug, Clone, PartialEq)]
pub struct AuxChannel {
    pub name: String,
    pub values: Vec<f64>,
}

/// A recording. Every present channel has exactly `t_s.len()` values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recording {
    /// `# key=value` lines of the file header, in file order.
    pub metadata: Vec<(String, String)>,
    pub t_s: Vec<f64>,
    pub id_a: Vec<f64>,
    pub iq_a: Vec<f64>,
    pub vd_ref_v: Vec<f64>,
    pub vq_ref_v: Vec<f64>,
    /// Electrical angular speed (pole pairs × mechanical).
    pub omega_e_rad_s: Vec<f64>,
    pub id_ref_a: Option<Vec<f64>>,
    pub iq_ref_a: Option<Vec<f64>>,
    pub theta_e_rad: Option<Vec<f64>>,
    pub vdc_v: Option<Vec<f64>>,
    /// Thermocouple on the magnet: for calibration and diagnosis, never for estimation.
    pub t_magnet_c: Option<Vec<f64>>,
    pub t_winding_c: Option<Vec<f64>>,
    pub t_coolant_c: Option<Vec<f64>>,
    pub aux: Vec<AuxChannel>,
}

/// A recording whose channels do not all have the same length.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("channel `{channel}` has {found} values, expected {expected} (one per t_s)")]
pub struct LengthMismatch {
    pub channel: String,
    pub expected: usize,
    pub found: usize,
}

impl Recording {
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// Every channel's values, standard and auxiliary, for edits that treat all alike
    /// (dropping rows, rounding); absent optional channels are skipped.
    pub fn channels_mut(&mut self) -> impl Iterator<Item = &mut Vec<f64>> {
        [
            &mut self.t_s,
            &mut self.id_a,
            &mut self.iq_a,
            &mut self.vd_ref_v,
            &mut self.vq_ref_v,
            &mut self.omega_e_rad_s,
        ]
        .into_iter()
        .chain(
            [
                &mut self.id_ref_a,
                &mut self.iq_ref_a,
                &mut self.theta_e_rad,
                &mut self.vdc_v,
                &mut self.t_magnet_c,
                &mut self.t_winding_c,
                &mut self.t_coolant_c,
            ]
            .into_iter()
            .flatten(),
        )
        .chain(self.aux.iter_mut().map(|a| &mut a.values))
    }

    /// Every channel, standard and auxiliary, by its column name. Optional channels
    /// that are absent are skipped.
    pub fn channels(&self) -> Vec<(&str, &[f64])> {
        use names::*;
        let mut out: Vec<(&str, &[f64])> = vec![
            (T_S, &self.t_s),
            (ID_A, &self.id_a),
            (IQ_A, &self.iq_a),
            (VD_REF_V, &self.vd_ref_v),
            (VQ_REF_V, &self.vq_ref_v),
            (OMEGA_E_RAD_S, &self.omega_e_rad_s),
        ];
        let optional = [
            (ID_REF_A, &self.id_ref_a),
            (IQ_REF_A, &self.iq_ref_a),
            (THETA_E_RAD, &self.theta_e_rad),
            (VDC_V, &self.vdc_v),
            (T_MAGNET_C, &self.t_magnet_c),
            (T_WINDING_C, &self.t_winding_c),
            (T_COOLANT_C, &self.t_coolant_c),
        ];
        for (name, values) in optional {
            if let Some(v) = values {
                out.push((name, v));
            }
        }
        for a in &self.aux {
            out.push((&a.name, &a.values));
        }
        out
    }

    /// The channel called `name`, standard or auxiliary.
    pub fn channel(&self, name: &str) -> Option<&[f64]> {
        self.channels()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
    }

    pub fn check_lengths(&self) -> Result<(), LengthMismatch> {
        let expected = self.len();
        for (name, values) in self.channels() {
            if values.len() != expected {
                return Err(LengthMismatch {
                    channel: name.to_string(),
                    expected,
                    found: values.len(),
                });
            }
        }
        Ok(())
    }

    /// Row `i` as the sample a producer would publish. `aux_map[k]` names the recording
    /// channel carried in auxiliary slot `k`; the magnet thermocouple is carried along
    /// (marked valid) so that consumers can compare, but the estimator never reads it.
    pub fn sample(&self, i: usize, aux_map: &[Option<usize>; AUX_CHANNELS]) -> InverterSample {
        let mut s = InverterSample {
            id_a: self.id_a[i],
            iq_a: self.iq_a[i],
            vd_ref_v: self.vd_ref_v[i],
            vq_ref_v: self.vq_ref_v[i],
            omega_e_rad_s: self.omega_e_rad_s[i],
            ..InverterSample::default()
        };
        let mut set = |bit: u32, src: &Option<Vec<f64>>, dst: &mut f64| {
            if let Some(v) = src {
                *dst = v[i];
                s.valid_mask |= bit;
            }
        };
        set(channel::THETA, &self.theta_e_rad, &mut s.theta_e_rad);
        set(channel::VDC, &self.vdc_v, &mut s.vdc_v);
        set(channel::MAGNET, &self.t_magnet_c, &mut s.t_magnet_c);
        set(channel::WINDING, &self.t_winding_c, &mut s.t_winding_c);
        set(channel::COOLANT, &self.t_coolant_c, &mut s.t_coolant_c);
        if let (Some(d), Some(q)) = (&self.id_ref_a, &self.iq_ref_a) {
            s.id_ref_a = d[i];
            s.iq_ref_a = q[i];
            s.valid_mask |= channel::CURRENT_REF;
        }
        for (k, source) in aux_map.iter().enumerate() {
            if let Some(&idx) = source.as_ref() {
                s.aux[k] = self.aux[idx].values[i];
                s.valid_mask |= channel::aux(k);
            }
        }
        s.timestamp_ns = (self.t_s[i] * 1e9).max(0.0) as u64;
        s
    }

    /// Index of the auxiliary channel called `name`.
    pub fn aux_index(&self, name: &str) -> Option<usize> {
        self.aux.iter().position(|a| a.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_rows() -> Recording {
        Recording {
            t_s: vec![0.0, 0.1],
            id_a: vec![1.0, 2.0],
            iq_a: vec![3.0, 4.0],
            vd_ref_v: vec![5.0, 6.0],
            vq_ref_v: vec![7.0, 8.0],
            omega_e_rad_s: vec![9.0, 10.0],
            vdc_v: Some(vec![600.0, 610.0]),
            aux: vec![AuxChannel {
                name: "ambient".into(),
                values: vec![25.0, 26.0],
            }],
            ..Default::default()
        }
    }

    #[test]
    fn sample_carries_present_channels_and_their_validity() {
        let r = two_rows();
        let s = r.sample(1, &[Some(0), None, None, None]);
        assert_eq!(s.vq_ref_v, 8.0);
        assert_eq!(s.vdc_v, 610.0);
        assert!(s.has(channel::VDC | channel::aux(0)));
        assert!(!s.has(channel::MAGNET));
        assert_eq!(s.aux[0], 26.0);
        assert_eq!(s.timestamp_ns, 100_000_000);
    }

    #[test]
    fn length_mismatch_names_the_channel() {
        let mut r = two_rows();
        r.aux[0].values.pop();
        let e = r.check_lengths().unwrap_err();
        assert_eq!(e.channel, "ambient");
        assert_eq!(e.found, 1);
    }
}
