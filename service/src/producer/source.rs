//! Where the producer's samples come from: the plant simulator running live, or a
//! recording replayed row by row.

use pmtemp_shared::{AUX_CHANNELS, InverterSample};
use pmtemp_tables::recording::Recording;

/// One sample from a source, with the source's own time (seconds from its start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceSample {
    pub t_s: f64,
    /// `drive_id`, `sequence` and `timestamp_ns` are set by the producer.
    pub sample: InverterSample,
}

pub trait SampleSource {
    /// The next sample, or `None` at the end.
    fn next_sample(&mut self) -> Option<SourceSample>;
    /// Typical spacing of the source's samples, seconds.
    fn nominal_period_s(&self) -> f64;
    /// One line for the log.
    fn describe(&self) -> String;
}

/// The plant simulator, stepped one sample at a time as the producer publishes.
pub struct SimSource {
    sim: pmtemp_sim::Simulator,
    label: String,
    rate_hz: f64,
}

impl SimSource {
    /// `name_or_path`: a built-in scenario name, or a scenario TOML file.
    pub fn open(name_or_path: &str) -> anyhow::Result<Self> {
        use anyhow::Context;
        let scenario = match pmtemp_sim::Scenario::builtin(name_or_path) {
            Some(s) => s,
            None => {
                let path = std::path::Path::new(name_or_path);
                if !path.exists() {
                    anyhow::bail!(
                        "`{name_or_path}` is neither a built-in scenario ({}) nor a file",
                        pmtemp_sim::Scenario::builtin_names().join(", ")
                    );
                }
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read scenario file {}", path.display()))?;
                pmtemp_sim::Scenario::from_toml_str(&text)
                    .with_context(|| format!("scenario file {}", path.display()))?
            }
        };
        let sim = pmtemp_sim::Simulator::new(&scenario)
            .with_context(|| format!("scenario `{name_or_path}`"))?;
        let rate_hz = sim.sample_rate_hz();
        Ok(Self {
            label: format!("scenario `{name_or_path}`"),
            sim,
            rate_hz,
        })
    }
}

impl SampleSource for SimSource {
    fn next_sample(&mut self) -> Option<SourceSample> {
        let s = self.sim.next_sample()?;
        Some(SourceSample {
            t_s: s.t_s,
            sample: s.sample,
        })
    }

    fn nominal_period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    fn describe(&self) -> String {
        format!(
            "live simulation of {} ({} samples at {:.1} kHz)",
            self.label,
            self.sim.len(),
            self.rate_hz / 1e3
        )
    }
}

/// Replays a recording in row order.
#[derive(Debug)]
pub struct ReplaySource {
    recording: Recording,
    aux_map: [Option<usize>; AUX_CHANNELS],
    next_row: usize,
    label: String,
    period_s: f64,
}

impl ReplaySource {
    /// `aux_names[k]` names the recording channel carried in auxiliary slot `k`.
    pub fn new(recording: Recording, aux_names: &[String], label: String) -> Result<Self, String> {
        if recording.is_empty() {
            return Err(format!("{label}: the recording has no rows"));
        }
        recording
            .check_lengths()
            .map_err(|e| format!("{label}: {e}"))?;
        if aux_names.len() > AUX_CHANNELS {
            return Err(format!(
                "{} auxiliary channels requested, the sample has {AUX_CHANNELS} slots",
                aux_names.len()
            ));
        }
        let mut aux_map = [None; AUX_CHANNELS];
        for (k, name) in aux_names.iter().enumerate() {
            aux_map[k] = Some(recording.aux_index(name).ok_or_else(|| {
                format!("{label}: no auxiliary channel `{name}` in the recording")
            })?);
        }
        if let Some(i) = recording
            .t_s
            .windows(2)
            .position(|w| w[1].partial_cmp(&w[0]).is_none_or(|o| o.is_lt()))
        {
            return Err(format!(
                "{label}: t_s goes backwards (or is NaN) at row {} ({} after {})",
                i + 1,
                recording.t_s[i + 1],
                recording.t_s[i]
            ));
        }
        let period_s = median_step_s(&recording.t_s);
        Ok(Self {
            recording,
            aux_map,
            next_row: 0,
            label,
            period_s,
        })
    }

    /// Reads a CSV or binary recording (format by extension) into memory.
    pub fn open(path: &std::path::Path, aux_names: &[String]) -> anyhow::Result<Self> {
        let recording = pmtemp_recording::read(path, &pmtemp_recording::ReadOptions::default())?;
        Self::new(recording, aux_names, path.display().to_string()).map_err(anyhow::Error::msg)
    }

    pub fn len(&self) -> usize {
        self.recording.len()
    }

    pub fn is_empty(&self) -> bool {
        self.recording.is_empty()
    }
}

/// Median of the time steps (robust against gaps in a recording); 50 µs if there is only
/// one row.
fn median_step_s(t_s: &[f64]) -> f64 {
    let mut steps: Vec<f64> = t_s
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .collect();
    if steps.is_empty() {
        return 50e-6;
    }
    let mid = steps.len() / 2;
    let (_, m, _) = steps.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

impl SampleSource for ReplaySource {
    fn next_sample(&mut self) -> Option<SourceSample> {
        let i = self.next_row;
        if i >= self.recording.len() {
            return None;
        }
        self.next_row += 1;
        Some(SourceSample {
            t_s: self.recording.t_s[i],
            sample: self.recording.sample(i, &self.aux_map),
        })
    }

    fn nominal_period_s(&self) -> f64 {
        self.period_s
    }

    fn describe(&self) -> String {
        format!(
            "replay of {} ({} rows, {:.1} kHz)",
            self.label,
            self.recording.len(),
            1e-3 / self.period_s
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmtemp_tables::recording::AuxChannel;

    fn rec(t_s: Vec<f64>) -> Recording {
        let n = t_s.len();
        Recording {
            t_s,
            id_a: vec![1.0; n],
            iq_a: vec![2.0; n],
            vd_ref_v: vec![3.0; n],
            vq_ref_v: (0..n).map(|i| i as f64).collect(),
            omega_e_rad_s: vec![500.0; n],
            aux: vec![AuxChannel {
                name: "ambient".into(),
                values: vec![25.0; n],
            }],
            ..Default::default()
        }
    }

    #[test]
    fn replays_rows_in_order_with_aux_mapping() {
        let mut src =
            ReplaySource::new(rec(vec![0.0, 1e-4, 2e-4]), &["ambient".into()], "r".into()).unwrap();
        assert!((src.nominal_period_s() - 1e-4).abs() < 1e-12);
        let a = src.next_sample().unwrap();
        let b = src.next_sample().unwrap();
        assert_eq!(a.sample.vq_ref_v, 0.0);
        assert_eq!(b.sample.vq_ref_v, 1.0);
        assert_eq!(b.sample.aux[0], 25.0);
        assert!(src.next_sample().is_some());
        assert!(src.next_sample().is_none());
    }

    #[test]
    fn refuses_time_going_backwards_and_unknown_aux() {
        let e = ReplaySource::new(rec(vec![0.0, 2e-4, 1e-4]), &[], "r.csv".into()).unwrap_err();
        assert!(e.contains("row 2"), "{e}");
        let e = ReplaySource::new(rec(vec![0.0]), &["nope".into()], "r.csv".into()).unwrap_err();
        assert!(e.contains("nope"), "{e}");
    }
}
