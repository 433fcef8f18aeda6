//! ASAM MDF4 recordings (`.mf4`, read only), through the `mf4-rs` crate: what Vector
//! CANape, ETAS INCA, dSPACE and test-bench automation write.
//!
//! Channels are found by name (any channel group) and read with the same column plan
//! as CSV, so `--columns` maps and scales them alike; the master (time) channel of a
//! group becomes `t_s`. Conversions in the file (linear, tables) are applied by
//! `mf4-rs`; samples flagged invalid read as NaN.
//!
//! Several channel groups: the group that holds the currents, voltages and speed sets
//! the rows. Those channels must share one time base (one group, or groups with equal
//! master values), otherwise the file is rejected naming the groups and their rates:
//! an estimate needs current and voltage of the same instant, and resampling one of
//! them would invent it. Every other channel (thermocouples, DC link, auxiliary) is
//! resampled onto those rows by holding its last sample (what the daemon sees of a
//! slow CAN message); rows before its first sample are NaN.
//!
//! The whole file is read into memory (the crate parses from one buffer). A damaged
//! header cannot ask for more than the file holds: every group's claimed record count
//! is checked against the file size before it is decoded.

use std::path::Path;

use mf4_rs::api::mdf::MDF;
use pmtemp_tables::recording::Recording;

use crate::error::{Location, RecordingError};
use crate::schema::{Builder, Checker, Mode, Plan, ReadOptions, Slot};

fn bad(path: &Path, message: String) -> RecordingError {
    RecordingError::InvalidRecording {
        path: path.to_path_buf(),
        message,
    }
}

/// One channel group as read: its label for messages, time axis and named channels.
struct Group {
    label: String,
    time_s: Vec<f64>,
    channels: Vec<(String, Vec<f64>)>,
}

fn rate_text(t: &[f64]) -> String {
    match (t.first(), t.last()) {
        (Some(a), Some(b)) if t.len() > 1 && b > a => {
            format!(
                "{} samples, {:.4} Hz",
                t.len(),
                (t.len() - 1) as f64 / (b - a)
            )
        }
        _ => format!("{} samples", t.len()),
    }
}

/// Reads every channel group of `bytes`; a panic inside the MDF crate on damaged input
/// is turned into an error, so that a bad file is a message, not a crash.
fn groups(bytes: Vec<u8>, path: &Path) -> Result<Vec<Group>, RecordingError> {
    let file_len = bytes.len() as u64;
    let parse = std::panic::catch_unwind(move || -> Result<Vec<Group>, String> {
        let mdf = MDF::from_bytes(bytes).map_err(|e| decoder_message(&e))?;
        let mut out = Vec::new();
        for (g, group) in mdf.channel_groups().iter().enumerate() {
            let cg = &group.raw_channel_group().block;
            let record_id = u64::from(group.raw_data_group().block.record_id_len);
            let record_bytes =
                record_id + u64::from(cg.samples_byte_nr) + u64::from(cg.invalidation_bytes_nr);
            if cg.cycles_nr.saturating_mul(record_bytes.max(1)) > file_len {
                return Err(format!(
                    "channel group {g} claims {} records of {record_bytes} bytes, more than the file holds (damaged or compressed data, which is not supported)",
                    cg.cycles_nr
                ));
            }
            let name = group.name().ok().flatten();
            let comment = group.comment().ok().flatten();
            let label = match name.or(comment) {
                Some(n) if !n.trim().is_empty() => format!("group {g} (`{}`)", n.trim()),
                _ => format!("group {g}"),
            };
            let Some(master) = group.master_channel() else {
                return Err(format!("{label} has no master (time) channel"));
            };
            let time_s = master
                .values_as_f64()
                .map_err(|e| format!("{label}, time: {}", decoder_message(&e)))?;
            let mut channels = Vec::new();
            for ch in group.channels() {
                if matches!(ch.block().channel_type, 2 | 3) {
                    continue;
                }
                let name = ch
                    .name()
                    .map_err(|e| format!("{label}: {}", decoder_message(&e)))?
                    .unwrap_or_default();
                let values = ch
                    .values_as_f64()
                    .map_err(|e| format!("{label}, channel `{name}`: {}", decoder_message(&e)))?;
                if values.len() != time_s.len() {
                    return Err(format!(
                        "{label}, channel `{name}` has {} values for {} time stamps",
                        values.len(),
                        time_s.len()
                    ));
                }
                channels.push((name, values));
            }
            out.push(Group {
                label,
                time_s,
                channels,
            });
        }
        Ok(out)
    });
    match parse {
        Ok(Ok(g)) => Ok(g),
        Ok(Err(m)) => Err(bad(path, format!("not a readable MDF4 file: {m}"))),
        Err(_) => Err(bad(
            path,
            "not a readable MDF4 file: the MDF4 decoder (mf4-rs) failed on it; the file is damaged or uses a feature it does not know".into(),
        )),
    }
}

/// What the decoder says, without the decoder's own source location (which its
/// "buffer too small" message carries).
fn decoder_message(e: &mf4_rs::error::MdfError) -> String {
    match e {
        mf4_rs::error::MdfError::TooShortBuffer {
            actual, expected, ..
        } => format!(
            "a block needs {expected} bytes where {actual} are left: the file is cut short or damaged"
        ),
        other => other.to_string(),
    }
}

/// `values` (sampled at `from_t`) at the times `to_t`: the last sample at or before
/// each time, NaN before the first.
fn hold(from_t: &[f64], values: &[f64], to_t: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(to_t.len());
    let mut k = 0usize;
    for &t in to_t {
        while k < from_t.len() && from_t[k] <= t {
            k += 1;
        }
        out.push(if k == 0 { f64::NAN } else { values[k - 1] });
    }
    out
}

/// Reads a whole MDF4 recording from memory; `path` labels errors.
pub fn read_mdf(
    bytes: Vec<u8>,
    path: &Path,
    opts: &ReadOptions,
) -> Result<Recording, RecordingError> {
    let groups = groups(bytes, path)?;
    // Which group each channel name is in.
    let mut header = vec!["t_s".to_string()];
    let mut origin = vec![usize::MAX];
    for (g, group) in groups.iter().enumerate() {
        for (k, (name, _)) in group.channels.iter().enumerate() {
            if name.is_empty() {
                return Err(bad(
                    path,
                    format!(
                        "{}: channel {k} has no name; pmtemp finds channels by name",
                        group.label
                    ),
                ));
            }
            if let Some(i) = header.iter().position(|h| h == name) {
                let other = if origin[i] == usize::MAX {
                    "the master channel".to_string()
                } else {
                    groups[origin[i]].label.clone()
                };
                return Err(bad(
                    path,
                    format!(
                        "channel `{name}` is in {other} and in {}; pmtemp finds channels by name, so each name must be unique",
                        group.label
                    ),
                ));
            }
            header.push(name.clone());
            origin.push(g);
        }
    }
    let plan = Plan::resolve(path, &header, &[], opts, Mode::Read)?;
    // The groups of the channels an estimate needs.
    let required: Vec<usize> = plan
        .columns
        .iter()
        .enumerate()
        .filter(|(i, c)| {
            *i > 0
                && matches!(
                    c.slot,
                    Slot::Id | Slot::Iq | Slot::Vd | Slot::Vq | Slot::OmegaE | Slot::SpeedRpm
                )
                && c.required
        })
        .map(|(i, _)| origin[i])
        .collect();
    let base = required.first().copied().unwrap_or(0);
    for &g in &required {
        if groups[g].time_s != groups[base].time_s {
            return Err(bad(
                path,
                format!(
                    "the currents, voltages and speed are in channel groups with different time bases: {} ({}) and {} ({}); an estimate needs them at the same instants: record them in one group, or resample them onto one time base before",
                    groups[base].label,
                    rate_text(&groups[base].time_s),
                    groups[g].label,
                    rate_text(&groups[g].time_s)
                ),
            ));
        }
    }
    let t = groups
        .get(base)
        .map(|g| g.time_s.clone())
        .unwrap_or_default();
    let mut builder = Builder::new(&plan);
    let mut checker = Checker::default();
    for (i, c) in plan.columns.iter().enumerate() {
        let mut values = if i == 0 {
            t.clone()
        } else {
            let group = &groups[origin[i]];
            let k = group
                .channels
                .iter()
                .position(|(n, _)| *n == c.file_name)
                .unwrap_or(0);
            let v = &group.channels[k].1;
            if origin[i] == base || group.time_s == t {
                v.clone()
            } else {
                hold(&group.time_s, v, &t)
            }
        };
        if c.factor != 1.0 {
            values.iter_mut().for_each(|v| *v *= c.factor);
        }
        checker.check_slice(&plan, i, &values, |k| Location::Row(k as u64))?;
        builder.values[i] = values;
    }
    Ok(builder.take(&plan))
}

/// Reads a whole MDF4 recording file.
pub fn read_mdf_file(path: &Path, opts: &ReadOptions) -> Result<Recording, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, "cannot read", e))?;
    read_mdf(bytes, path, opts)
}
