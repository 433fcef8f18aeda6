//! Column roles shared by both formats: which header name is which channel, which
//! columns must hold a number in every row, the column mapping, and assembling parsed
//! columns into a [`Recording`].
//!
//! Both readers resolve a [`Plan`] from the header before touching any data, so that
//! every value can be checked as it is parsed and an error can name the line (CSV) or
//! block and row (binary) where it sits.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use pmtemp_tables::recording::{AuxChannel, Recording, names};

use crate::error::{Location, RecordingError};

/// Metadata key holding the number of pole pairs (used to turn `speed_rpm` into
/// `omega_e_rad_s`).
pub const POLE_PAIRS_KEY: &str = "pole_pairs";

/// One `TARGET=SOURCE[*FACTOR]` entry of a column mapping: the file's column `source`
/// is read as channel `target`, each value multiplied by `factor`.
#[derive(Debug, Clone, PartialEq)]
pub struct ColumnMapping {
    pub target: String,
    pub source: String,
    pub factor: f64,
}

impl FromStr for ColumnMapping {
    type Err = RecordingError;

    fn from_str(entry: &str) -> Result<Self, Self::Err> {
        let err = |message: &str| RecordingError::ColumnMapSyntax {
            entry: entry.to_string(),
            message: message.to_string(),
        };
        let (target, rest) = entry.split_once('=').ok_or_else(|| err("no `=`"))?;
        let (source, factor) = match rest.rsplit_once('*') {
            Some((s, f)) => {
                let factor: f64 = f
                    .trim()
                    .parse()
                    .map_err(|_| err(&format!("`{}` is not a number", f.trim())))?;
                if !factor.is_finite() || factor == 0.0 {
                    return Err(err("the factor must be finite and non-zero"));
                }
                (s, factor)
            }
            None => (rest, 1.0),
        };
        let (target, source) = (target.trim(), source.trim());
        if target.is_empty() {
            return Err(err("the target column name is empty"));
        }
        if source.is_empty() {
            return Err(err("the source column name is empty"));
        }
        Ok(ColumnMapping {
            target: target.to_string(),
            source: source.to_string(),
            factor,
        })
    }
}

/// How to read a recording whose columns are named or scaled differently.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ColumnMap {
    pub entries: Vec<ColumnMapping>,
}

impl ColumnMap {
    /// Parses `TARGET=SOURCE[*FACTOR]` entries; each string may itself be a comma list
    /// (what `--columns a=b,c=d` hands over).
    pub fn parse<S: AsRef<str>>(entries: &[S]) -> Result<Self, RecordingError> {
        let mut out = Vec::new();
        for e in entries {
            for part in e.as_ref().split(',') {
                if part.trim().is_empty() {
                    continue;
                }
                out.push(part.parse()?);
            }
        }
        Ok(ColumnMap { entries: out })
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// Options of the readers.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadOptions {
    /// Renames (and scales) file columns to channel names.
    pub column_map: ColumnMap,
    /// Pole pairs for converting `speed_rpm`; must agree with `# pole_pairs=N` if the
    /// file has both.
    pub pole_pairs: Option<u32>,
    /// For files without `t_s` (such as the Paderborn data set, sampled at 2 Hz): row `k`
    /// gets `t_s = k * sample_period_s`. An error if the file has `t_s`.
    pub sample_period_s: Option<f64>,
    /// Binary only: on a truncated file or a corrupted block, return the intact rows
    /// before it (with a warning) instead of failing.
    pub salvage: bool,
    /// Keep rows whose required channels (other than `t_s`) hold NaN, an empty cell or
    /// an infinite value, as NaN / ±inf, instead of failing: the estimator flags such a
    /// sample `BAD_INPUT` as the daemon does live, and calibration drops it from its
    /// segment. `t_s` must still be finite and increasing: a row without a time is not
    /// a sample.
    pub allow_bad_values: bool,
    /// Text formats: skip rows that cannot be read at all (wrong number of cells, text
    /// in a number column, `t_s` missing or not increasing) and count them
    /// ([`crate::ReadReport`]) instead of stopping at the first.
    pub skip_bad_rows: bool,
}

/// What a column is read as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Slot {
    T,
    Id,
    Iq,
    Vd,
    Vq,
    OmegaE,
    SpeedRpm,
    IdRef,
    IqRef,
    Theta,
    Vdc,
    TMagnet,
    TWinding,
    TCoolant,
    Aux,
}

impl Slot {
    fn of(name: &str) -> Slot {
        use names::*;
        match name {
            T_S => Slot::T,
            ID_A => Slot::Id,
            IQ_A => Slot::Iq,
            VD_REF_V => Slot::Vd,
            VQ_REF_V => Slot::Vq,
            OMEGA_E_RAD_S => Slot::OmegaE,
            SPEED_RPM => Slot::SpeedRpm,
            ID_REF_A => Slot::IdRef,
            IQ_REF_A => Slot::IqRef,
            THETA_E_RAD => Slot::Theta,
            VDC_V => Slot::Vdc,
            T_MAGNET_C => Slot::TMagnet,
            T_WINDING_C => Slot::TWinding,
            T_COOLANT_C => Slot::TCoolant,
            _ => Slot::Aux,
        }
    }
}

/// One column of the file and what it becomes.
#[derive(Debug, Clone)]
pub(crate) struct PlanColumn {
    /// Name in the file (what errors quote).
    pub file_name: String,
    /// Channel name after mapping.
    pub name: String,
    pub slot: Slot,
    pub factor: f64,
    /// Must hold a finite number in every row.
    pub required: bool,
}

impl PlanColumn {
    /// How errors name the column: the file's name, plus the channel it maps to.
    pub fn label(&self) -> String {
        if self.file_name == self.name {
            self.name.clone()
        } else {
            format!("{} (read as {})", self.file_name, self.name)
        }
    }
}

/// Whether the plan is for reading (full resolution) or for checking what a writer is
/// handed (no mapping, no speed conversion).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    Read,
    Write,
}

/// The resolved meaning of every column of one file.
#[derive(Debug, Clone)]
pub(crate) struct Plan {
    pub path: PathBuf,
    pub columns: Vec<PlanColumn>,
    pub time_column: Option<usize>,
    /// `Some(p)` when `speed_rpm` is converted with `p` pole pairs.
    pub pole_pairs: Option<u32>,
    pub sample_period_s: Option<f64>,
    /// [`ReadOptions::allow_bad_values`].
    pub allow_bad_values: bool,
    /// Metadata handed to every recording read with this plan.
    pub metadata: Vec<(String, String)>,
}

fn header_list(header: &[String]) -> String {
    header.join(", ")
}

impl Plan {
    pub fn resolve(
        path: &Path,
        header: &[String],
        metadata: &[(String, String)],
        opts: &ReadOptions,
        mode: Mode,
    ) -> Result<Plan, RecordingError> {
        let bad = |message: String| RecordingError::BadHeader {
            path: path.to_path_buf(),
            message,
        };
        for (i, h) in header.iter().enumerate() {
            if h.is_empty() {
                return Err(bad(format!(
                    "column {} of the header has no name; name every column",
                    i + 1
                )));
            }
            if header[..i].contains(h) {
                return Err(bad(format!(
                    "column `{h}` appears twice in the header; rename one of them"
                )));
            }
        }

        let mut columns: Vec<PlanColumn> = header
            .iter()
            .map(|h| PlanColumn {
                file_name: h.clone(),
                name: h.clone(),
                slot: Slot::Aux,
                factor: 1.0,
                required: false,
            })
            .collect();
        let mut mapped = vec![false; header.len()];
        for (k, m) in opts.column_map.entries.iter().enumerate() {
            let i = header.iter().position(|h| *h == m.source).ok_or_else(|| {
                RecordingError::MappedColumnNotFound {
                    path: path.to_path_buf(),
                    target: m.target.clone(),
                    source_column: m.source.clone(),
                    found: header_list(header),
                }
            })?;
            if mapped[i] {
                return Err(bad(format!(
                    "the column mapping names source column `{}` twice; map each file column once",
                    m.source
                )));
            }
            if opts.column_map.entries[..k]
                .iter()
                .any(|o| o.target == m.target)
            {
                return Err(bad(format!(
                    "the column mapping names target `{}` twice; map one file column to it",
                    m.target
                )));
            }
            mapped[i] = true;
            columns[i].name = m.target.clone();
            columns[i].factor = m.factor;
        }
        for i in 0..columns.len() {
            let dup = (0..i).find(|&j| columns[j].name == columns[i].name);
            if let Some(j) = dup {
                return Err(bad(format!(
                    "columns `{}` and `{}` would both be read as `{}`; drop or rename one (check --columns)",
                    columns[j].file_name, columns[i].file_name, columns[i].name
                )));
            }
        }
        for c in &mut columns {
            c.slot = Slot::of(&c.name);
        }

        let find = |slot: Slot| columns.iter().position(|c| c.slot == slot);
        let time_column = find(Slot::T);
        let sample_period_s = match (mode, opts.sample_period_s, time_column) {
            (Mode::Write, _, _) => None,
            (Mode::Read, Some(p), _) if !(p.is_finite() && p > 0.0) => {
                return Err(bad(format!("sample period {p} s is not a positive number")));
            }
            (Mode::Read, Some(_), Some(i)) => {
                return Err(bad(format!(
                    "the file has a time column (`{}`) and a sample period was given too; drop the sample period",
                    columns[i].file_name
                )));
            }
            (Mode::Read, p, _) => p,
        };

        let missing = |column: &str, hint: String| RecordingError::MissingColumn {
            path: path.to_path_buf(),
            column: column.to_string(),
            found: header_list(header),
            hint,
        };
        let map_hint =
            |c: &str| format!("if the file calls it differently, map it with --columns {c}=NAME");
        if time_column.is_none() && sample_period_s.is_none() {
            return Err(missing(
                names::T_S,
                format!(
                    "{}, or give the sample period (--sample-period-s) of a file sampled at a fixed rate",
                    map_hint(names::T_S)
                ),
            ));
        }
        for (slot, name) in [
            (Slot::Id, names::ID_A),
            (Slot::Iq, names::IQ_A),
            (Slot::Vd, names::VD_REF_V),
            (Slot::Vq, names::VQ_REF_V),
        ] {
            if find(slot).is_none() {
                return Err(missing(name, map_hint(name)));
            }
        }

        let mut out_metadata = metadata.to_vec();
        let mut pole_pairs = None;
        match (find(Slot::OmegaE), find(Slot::SpeedRpm)) {
            (None, None) => {
                return Err(missing(
                    "omega_e_rad_s or speed_rpm",
                    "map the file's speed column with --columns speed_rpm=NAME (mechanical rpm) or --columns omega_e_rad_s=NAME (electrical rad/s)".to_string(),
                ));
            }
            // Both present: the electrical speed is the one used; the rpm column is kept
            // as an auxiliary channel so nothing is lost.
            (Some(_), Some(i)) => columns[i].slot = Slot::Aux,
            (Some(_), None) => {}
            (None, Some(_)) if mode == Mode::Write => {}
            (None, Some(_)) => {
                let in_file = match metadata.iter().find(|(k, _)| k == POLE_PAIRS_KEY) {
                    Some((_, v)) => Some(parse_pole_pairs(path, v)?),
                    None => None,
                };
                let p = match (in_file, opts.pole_pairs) {
                    (Some(f), Some(g)) if f != g => {
                        return Err(RecordingError::PolePairsConflict {
                            path: path.to_path_buf(),
                            in_file: f,
                            given: g,
                        });
                    }
                    (Some(f), _) => f,
                    (None, Some(0)) => {
                        return Err(bad("0 pole pairs given; a motor has at least one".into()));
                    }
                    (None, Some(g)) => {
                        // Recorded so that the converted recording says how it was made.
                        out_metadata.push((POLE_PAIRS_KEY.to_string(), g.to_string()));
                        g
                    }
                    (None, None) => {
                        return Err(RecordingError::NoPolePairs {
                            path: path.to_path_buf(),
                        });
                    }
                };
                pole_pairs = Some(p);
            }
        }

        for c in &mut columns {
            c.required = matches!(
                c.slot,
                Slot::T | Slot::Id | Slot::Iq | Slot::Vd | Slot::Vq | Slot::OmegaE | Slot::SpeedRpm
            );
        }
        Ok(Plan {
            path: path.to_path_buf(),
            columns,
            time_column,
            pole_pairs,
            sample_period_s,
            allow_bad_values: opts.allow_bad_values && mode == Mode::Read,
            metadata: out_metadata,
        })
    }

    /// Channel names of the recordings this plan produces, in [`Recording::channels`]
    /// order.
    pub fn output_names(&self) -> Vec<String> {
        let mut b = Builder::new(self);
        b.take(self)
            .channels()
            .into_iter()
            .map(|(n, _)| n.to_string())
            .collect()
    }
}

fn parse_pole_pairs(path: &Path, v: &str) -> Result<u32, RecordingError> {
    match v.trim().parse::<u32>() {
        Ok(p) if p > 0 => Ok(p),
        _ => Err(RecordingError::BadHeader {
            path: path.to_path_buf(),
            message: format!(
                "metadata `{POLE_PAIRS_KEY}={v}` is not a positive whole number; fix the `#` line"
            ),
        }),
    }
}

/// Checks values as they arrive: finite required values, strictly increasing time.
#[derive(Debug, Clone, Default)]
pub(crate) struct Checker {
    last_t_s: Option<f64>,
}

impl Checker {
    /// Checks one value of column `col` of `plan`. `location` is only evaluated on error.
    #[inline]
    pub fn check(
        &mut self,
        plan: &Plan,
        col: usize,
        v: f64,
        location: impl FnOnce() -> Location,
    ) -> Result<(), RecordingError> {
        let c = &plan.columns[col];
        let strict = !plan.allow_bad_values || plan.time_column == Some(col);
        if c.required && strict && !v.is_finite() {
            return Err(RecordingError::MissingValue {
                path: plan.path.clone(),
                location: location(),
                column: c.label(),
                what: if v.is_nan() { "NaN" } else { "infinite value" },
            });
        }
        if plan.time_column == Some(col) {
            if let Some(prev) = self.last_t_s
                && v <= prev
            {
                return Err(RecordingError::NonIncreasingTime {
                    path: plan.path.clone(),
                    location: location(),
                    t_s: v,
                    previous_t_s: prev,
                });
            }
            self.last_t_s = Some(v);
        }
        Ok(())
    }

    /// Checks one row (values in plan column order); the time continuity advances only
    /// if the whole row passes, so that a skipped row leaves no trace.
    pub fn check_row(
        &mut self,
        plan: &Plan,
        row: &[f64],
        location: impl Fn() -> Location,
    ) -> Result<(), RecordingError> {
        let before = self.last_t_s;
        for (col, &v) in row.iter().enumerate() {
            if let Err(e) = self.check(plan, col, v, &location) {
                self.last_t_s = before;
                return Err(e);
            }
        }
        Ok(())
    }

    /// [`Checker::check_row`] looking only at the columns `checked` (ascending), which
    /// must include every required column and the time column: the others are never
    /// refused, and skipping them saves a visit per cell.
    pub fn check_row_columns(
        &mut self,
        plan: &Plan,
        checked: &[usize],
        row: &[f64],
        location: impl Fn() -> Location,
    ) -> Result<(), RecordingError> {
        let before = self.last_t_s;
        for &col in checked {
            if let Err(e) = self.check(plan, col, row[col], &location) {
                self.last_t_s = before;
                return Err(e);
            }
        }
        Ok(())
    }

    /// Checks a run of values of one column; `location(k)` names the `k`-th of them.
    pub fn check_slice(
        &mut self,
        plan: &Plan,
        col: usize,
        values: &[f64],
        location: impl Fn(usize) -> Location,
    ) -> Result<(), RecordingError> {
        let c = &plan.columns[col];
        if !c.required && plan.time_column != Some(col) {
            return Ok(());
        }
        for (k, &v) in values.iter().enumerate() {
            self.check(plan, col, v, || location(k))?;
        }
        Ok(())
    }
}

/// Collects parsed columns and turns them into [`Recording`]s.
#[derive(Debug)]
pub(crate) struct Builder {
    pub values: Vec<Vec<f64>>,
    /// Rows handed out in earlier chunks (for synthesised time).
    rows_before: u64,
}

impl Builder {
    pub fn new(plan: &Plan) -> Self {
        Builder {
            values: vec![Vec::new(); plan.columns.len()],
            rows_before: 0,
        }
    }

    pub fn reserve(&mut self, rows: usize) {
        for v in &mut self.values {
            v.reserve(rows);
        }
    }

    /// Appends one row, values in plan column order.
    #[inline]
    pub fn push_row(&mut self, row: &[f64]) {
        for (dst, &v) in self.values.iter_mut().zip(row) {
            dst.push(v);
        }
    }

    /// Gives back reserved room that is more than an eighth of the rows collected.
    pub fn shrink_oversized(&mut self) {
        for v in &mut self.values {
            if v.capacity() - v.len() > v.len() / 8 {
                v.shrink_to_fit();
            }
        }
    }

    /// Rows collected since the last [`Builder::take`].
    pub fn rows(&self) -> usize {
        self.values.first().map_or(0, Vec::len)
    }

    /// Hands out the rows collected so far as a recording and starts a new chunk.
    pub fn take(&mut self, plan: &Plan) -> Recording {
        let rows = self.rows();
        let mut rec = Recording {
            metadata: plan.metadata.clone(),
            ..Recording::default()
        };
        let mut speed_rpm = None;
        for (c, values) in plan.columns.iter().zip(self.values.iter_mut()) {
            let values = std::mem::take(values);
            match c.slot {
                Slot::T => rec.t_s = values,
                Slot::Id => rec.id_a = values,
                Slot::Iq => rec.iq_a = values,
                Slot::Vd => rec.vd_ref_v = values,
                Slot::Vq => rec.vq_ref_v = values,
                Slot::OmegaE => rec.omega_e_rad_s = values,
                Slot::SpeedRpm => speed_rpm = Some(values),
                Slot::IdRef => rec.id_ref_a = Some(values),
                Slot::IqRef => rec.iq_ref_a = Some(values),
                Slot::Theta => rec.theta_e_rad = Some(values),
                Slot::Vdc => rec.vdc_v = Some(values),
                Slot::TMagnet => rec.t_magnet_c = Some(values),
                Slot::TWinding => rec.t_winding_c = Some(values),
                Slot::TCoolant => rec.t_coolant_c = Some(values),
                Slot::Aux => rec.aux.push(AuxChannel {
                    name: c.name.clone(),
                    values,
                }),
            }
        }
        if let (Some(mut rpm), Some(p)) = (speed_rpm, plan.pole_pairs) {
            let k = 2.0 * PI / 60.0 * f64::from(p);
            rpm.iter_mut().for_each(|v| *v *= k);
            rec.omega_e_rad_s = rpm;
        }
        if let Some(period) = plan.sample_period_s {
            let first = self.rows_before;
            rec.t_s = (0..rows as u64)
                .map(|k| (first + k) as f64 * period)
                .collect();
        }
        self.rows_before += rows as u64;
        rec
    }
}

/// Checks that names and metadata survive both formats unchanged, so that a writer
/// never produces a file that reads back differently.
pub(crate) fn validate_for_writing(
    path: &Path,
    metadata: &[(String, String)],
    columns: &[String],
) -> Result<(), RecordingError> {
    let bad = |message: String| RecordingError::InvalidRecording {
        path: path.to_path_buf(),
        message,
    };
    let awkward = |s: &str| s.contains(['\n', '\r']) || s.trim() != s;
    for (k, v) in metadata {
        if awkward(k) || k.contains('=') || awkward(v) {
            return Err(bad(format!(
                "metadata `{k}={v}` cannot be stored: keys must not contain `=`, and neither key nor value may contain line breaks or start or end with spaces"
            )));
        }
        if k.is_empty() && v.contains('=') {
            return Err(bad(format!(
                "metadata comment `{v}` contains `=` and would read back as a key; give it a key"
            )));
        }
    }
    for c in columns {
        if c.is_empty() || awkward(c) || c.contains([',', '"']) || c.starts_with('#') {
            return Err(bad(format!(
                "column name `{c}` cannot be stored: names must be non-empty, must not contain commas, quotes or line breaks, nor start with `#` or spaces"
            )));
        }
    }
    Ok(())
}
