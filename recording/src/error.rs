//! The one error type of the recording readers and writers.
//!
//! Every variant names the file (or the label of the stream) and, where it applies, the
//! line (CSV), block (binary) or row, and the column, and says what to do about it.

use std::fmt;
use std::ops::Range;
use std::path::PathBuf;

/// Where in a recording a problem was found.
#[derive(Debug, Clone, PartialEq)]
pub enum Location {
    /// 1-based line of a CSV file.
    Line(u64),
    /// A row of a binary file: its block, the rows that block holds and the row itself
    /// (0-based over the whole file).
    Block {
        block: u64,
        rows: Range<u64>,
        row: u64,
    },
    /// 0-based data row handed to a writer.
    Row(u64),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line(l) => write!(f, "line {l}"),
            Location::Block { block, rows, row } => write!(
                f,
                "block {block} (rows {}..{}), row {row}",
                rows.start, rows.end
            ),
            Location::Row(r) => write!(f, "row {r}"),
        }
    }
}

/// Reading or writing a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{}: {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        /// What was being done ("cannot open", "cannot write", ...).
        action: &'static str,
        #[source]
        source: std::io::Error,
    },

    #[error(
        "{}: unknown recording format (extension `{extension}`); use .csv (text), .parquet, .mf4 (ASAM MDF4, read only) or .pmrec (pmtemp's binary capture format)",
        path.display()
    )]
    UnknownFormat { path: PathBuf, extension: String },

    #[error("{}: {location}: {message}", path.display())]
    Csv {
        path: PathBuf,
        location: Location,
        message: String,
    },

    #[error(
        "{}: no header row found (the file is empty or holds only `#` lines); the first non-`#` line must name the columns, e.g. `t_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s`",
        path.display()
    )]
    NoHeader { path: PathBuf },

    #[error("{}: {location}: {message}", path.display())]
    BadMetadata {
        path: PathBuf,
        location: Location,
        message: String,
    },

    #[error("{}: {message}", path.display())]
    BadHeader { path: PathBuf, message: String },

    #[error(
        "{}: required column `{column}` is missing (the file has: {found}); {hint}",
        path.display()
    )]
    MissingColumn {
        path: PathBuf,
        column: String,
        found: String,
        hint: String,
    },

    #[error(
        "{}: the column mapping `{target}={source_column}` names `{source_column}`, which the file does not have (it has: {found}); fix the mapping",
        path.display()
    )]
    MappedColumnNotFound {
        path: PathBuf,
        target: String,
        source_column: String,
        found: String,
    },

    #[error(
        "{}: the file gives speed as `speed_rpm` (mechanical) but the number of pole pairs is unknown; add a `# pole_pairs=N` line before the header or pass --pole-pairs N",
        path.display()
    )]
    NoPolePairs { path: PathBuf },

    #[error(
        "{}: the file says `# pole_pairs={in_file}` but {given} pole pairs were asked for; drop --pole-pairs or fix the file",
        path.display()
    )]
    PolePairsConflict {
        path: PathBuf,
        in_file: u32,
        given: u32,
    },

    #[error(
        "{}: {location}: {line_fields} cells, but the header has {header_fields} columns; every row must have one cell per column",
        path.display()
    )]
    FieldCount {
        path: PathBuf,
        location: Location,
        line_fields: usize,
        header_fields: usize,
    },

    #[error(
        "{}: {location}, column `{column}`: `{text}` is not a number; fix the cell (numbers like 12.5, -3e-4, NaN)",
        path.display()
    )]
    BadNumber {
        path: PathBuf,
        location: Location,
        column: String,
        text: String,
    },

    #[error(
        "{}: {location}, column `{column}`: {what} in a required column; required columns (t_s, id_a, iq_a, vd_ref_v, vq_ref_v, speed) must hold a finite number in every row: fill or cut the rows",
        path.display()
    )]
    MissingValue {
        path: PathBuf,
        location: Location,
        column: String,
        /// "empty cell", "NaN", "infinite value".
        what: &'static str,
    },

    #[error(
        "{}: {location}: t_s = {t_s} does not increase (previous row has {previous_t_s}); t_s must strictly increase (gaps are allowed): sort the rows or split the file",
        path.display()
    )]
    NonIncreasingTime {
        path: PathBuf,
        location: Location,
        t_s: f64,
        previous_t_s: f64,
    },

    #[error(
        "{}: not a pmtemp binary recording (the first bytes are not the .pmrec magic); is it a CSV file with the wrong extension?",
        path.display()
    )]
    BadMagic { path: PathBuf },

    #[error(
        "{}: binary recording version {found}, but this pmtemp reads version {supported}; convert it with the pmtemp that wrote it (`pmtemp convert IN.pmrec OUT.csv`)",
        path.display()
    )]
    UnsupportedVersion {
        path: PathBuf,
        found: u32,
        supported: u32,
    },

    #[error("{}: corrupted header: {message}; the file cannot be read, re-create it from its source", path.display())]
    CorruptHeader { path: PathBuf, message: String },

    #[error(
        "{}: truncated in {part}: expected {expected} more bytes, found {found}; the file was cut short (copy interrupted or writer killed); {}",
        path.display(), salvage_hint(.first_bad_row)
    )]
    Truncated {
        path: PathBuf,
        /// "the header", "block 3 (rows 196608..262144)", "the end marker", ...
        part: String,
        expected: u64,
        found: u64,
        first_bad_row: u64,
    },

    #[error(
        "{}: block {block} (rows {}..{}) is corrupted: {message}; {}",
        path.display(), rows.start, rows.end, salvage_hint(&rows.start)
    )]
    CorruptBlock {
        path: PathBuf,
        block: u64,
        rows: Range<u64>,
        message: String,
    },

    #[error("{}: {message}", path.display())]
    InvalidRecording { path: PathBuf, message: String },

    #[error(
        "invalid column mapping `{entry}`: {message}; write TARGET=SOURCE or TARGET=SOURCE*FACTOR, e.g. vq_ref_v=u_q or iq_a=i_q*1.2247"
    )]
    ColumnMapSyntax { entry: String, message: String },
}

fn salvage_hint(intact_rows: &u64) -> String {
    if *intact_rows == 0 {
        "no rows before it can be recovered: re-create the file from its source".into()
    } else {
        format!(
            "the {intact_rows} rows before it are intact: read them with salvage (`pmtemp convert --salvage`)"
        )
    }
}

impl RecordingError {
    pub(crate) fn io(path: &std::path::Path, action: &'static str, source: std::io::Error) -> Self {
        RecordingError::Io {
            path: path.to_path_buf(),
            action,
            source,
        }
    }

    /// Where in the file the error is, for the errors about one place: lets a reader
    /// that learns the line only after parsing a row set it then.
    pub(crate) fn location_mut(&mut self) -> Option<&mut Location> {
        use RecordingError::*;
        match self {
            Csv { location, .. }
            | BadMetadata { location, .. }
            | FieldCount { location, .. }
            | BadNumber { location, .. }
            | MissingValue { location, .. }
            | NonIncreasingTime { location, .. } => Some(location),
            _ => None,
        }
    }
}
