//! Reading and writing recordings: the CSV interchange format and the `.pmrec` binary
//! capture format, both into and out of [`Recording`].
//!
//! # The CSV format
//!
//! `#` lines before the header carry metadata (`# key=value`, kept in
//! [`Recording::metadata`] and written back; `# text` without `=` is kept as a comment
//! with an empty key). The header names the columns, in any order:
//!
//! * required: `t_s` (strictly increasing; gaps are allowed and separate recordings),
//!   `id_a`, `iq_a`, `vd_ref_v`, `vq_ref_v`, and one of `omega_e_rad_s` (electrical) or
//!   `speed_rpm` (mechanical, converted with the pole pairs from `# pole_pairs=N` or
//!   [`ReadOptions::pole_pairs`]; with both, `omega_e_rad_s` is used and `speed_rpm`
//!   kept as an auxiliary channel);
//! * optional: `id_ref_a`, `iq_ref_a`, `theta_e_rad`, `vdc_v`, `t_magnet_c`,
//!   `t_winding_c`, `t_coolant_c`;
//! * every other column is kept by name in [`Recording::aux`].
//!
//! dq quantities are power-invariant, SI units as the names say.
//!
//! Missing values: a required column must hold a finite number in every row (an empty
//! cell, NaN or infinity is an error naming file, line and column). In optional and
//! auxiliary columns an empty cell or `NaN` is read as NaN and kept: loggers drop
//! values, and the stages downstream report what they leave out. A cell that is not a
//! number at all is always an error. Nothing is ever dropped silently.
//!
//! # Column mapping and units
//!
//! [`ColumnMap`] entries `TARGET=SOURCE` read the file's column `SOURCE` as `TARGET`;
//! `TARGET=SOURCE*FACTOR` also scales it. For the Paderborn "Electric Motor
//! Temperature" data set (2 Hz, no time column, speed in rpm, temperatures in °C):
//!
//! ```text
//! pmtemp convert measures_v2.csv paderborn.pmrec --sample-period-s 0.5 --pole-pairs P \
//!   --columns vd_ref_v=u_d,vq_ref_v=u_q,id_a=i_d,iq_a=i_q,speed_rpm=motor_speed \
//!   --columns t_magnet_c=pm,t_winding_c=stator_winding,t_coolant_c=coolant
//! ```
//!
//! (`profile_id`, `ambient`, `torque`, `stator_tooth`, `stator_yoke` become auxiliary
//! channels; `profile_id` tells the measurement sessions apart.)
//!
//! Unit mistakes the mapping can fix, and which the reader cannot detect by itself:
//! * amplitude-invariant dq (peak phase values, the usual convention in drive
//!   firmware) instead of power-invariant: multiply currents and voltages by
//!   √(3/2) ≈ 1.2247 (`iq_a=i_q*1.2247`);
//! * peak vs RMS phase quantities, mA or kV channels, per-unit logs: scale accordingly;
//! * mechanical speed in rad/s: map it as `speed_rpm=w*9.5493` (60/2π), or as
//!   electrical speed with the pole pairs folded in (`omega_e_rad_s=w*P`);
//! * electrical rpm logged as `speed_rpm` would be multiplied by the pole pairs twice:
//!   map it as `omega_e_rad_s=n*0.10472` (2π/60);
//! * temperatures in kelvin need an offset, which a factor cannot give: convert them
//!   before reading.
//!
//! # Parquet
//!
//! See [`parquet_io`]: a column per channel by the same names, metadata as the file's
//! key-value metadata.
//!
//! # MDF4
//!
//! See [`mdf_io`] (read only): channels by name from any channel group, the master
//! channel as `t_s`, slower groups held onto the rows of the current/voltage group.
//!
//! # The binary format
//!
//! See [`binary`]: column-chunked blocks of 65 536 rows with a CRC each, so that long
//! 10 kHz captures read at memory speed and damage is located to a block.

pub mod binary;
pub mod csv_io;
pub mod error;
pub mod mdf_io;
pub mod parquet_io;
mod parquet_pages;
pub mod schema;

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

pub use binary::{BinaryReader, BinaryWriter, DEFAULT_BLOCK_ROWS};
pub use csv_io::{CsvReader, CsvWriter, ReadReport};
pub use error::{Location, RecordingError};
pub use parquet_io::{ParquetReader, ParquetWriter};
use pmtemp_tables::recording::Recording;
pub use schema::{ColumnMap, ColumnMapping, POLE_PAIRS_KEY, ReadOptions};

/// File format, chosen by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Csv,
    Binary,
    Parquet,
    /// ASAM MDF4, read only.
    Mdf4,
}

impl Format {
    pub const MDF4_EXTENSION: &'static str = "mf4";
    pub const BINARY_EXTENSION: &'static str = "pmrec";
    pub const PARQUET_EXTENSION: &'static str = "parquet";

    pub fn from_path(path: &Path) -> Result<Format, RecordingError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "csv" => Ok(Format::Csv),
            Self::BINARY_EXTENSION => Ok(Format::Binary),
            Self::PARQUET_EXTENSION => Ok(Format::Parquet),
            Self::MDF4_EXTENSION => Ok(Format::Mdf4),
            _ => Err(RecordingError::UnknownFormat {
                path: path.to_path_buf(),
                extension: ext,
            }),
        }
    }
}

/// Reads a whole recording file (format by extension).
pub fn read(path: &Path, opts: &ReadOptions) -> Result<Recording, RecordingError> {
    read_counting(path, opts).map(|(r, _)| r)
}

/// Reads a whole recording file (format by extension) and says which rows were skipped
/// ([`ReadOptions::skip_bad_rows`]).
pub fn read_counting(
    path: &Path,
    opts: &ReadOptions,
) -> Result<(Recording, ReadReport), RecordingError> {
    match Format::from_path(path)? {
        Format::Csv => {
            let file = File::open(path).map_err(|e| RecordingError::io(path, "cannot open", e))?;
            let size = file.metadata().ok().map(|m| m.len());
            csv_io::read_csv_sized(file, size, path, opts)
        }
        Format::Binary => Ok((binary::read_binary_file(path, opts)?, ReadReport::default())),
        Format::Parquet => Ok((
            parquet_io::read_parquet_file(path, opts)?,
            ReadReport::default(),
        )),
        Format::Mdf4 => Ok((mdf_io::read_mdf_file(path, opts)?, ReadReport::default())),
    }
}

/// Writes a whole recording (format by extension). The file appears under its name only
/// once complete: an interrupted write leaves no half file that reads as a short one.
pub fn write(path: &Path, rec: &Recording) -> Result<(), RecordingError> {
    let columns: Vec<String> = rec
        .channels()
        .into_iter()
        .map(|(n, _)| n.to_string())
        .collect();
    let mut w = RecordingWriter::create_replacing(path, &rec.metadata, &columns)?;
    match w.write_recording(rec) {
        Ok(()) => w.finish(),
        Err(e) => {
            w.abandon();
            Err(e)
        }
    }
}

enum ReaderInner {
    Csv(Box<CsvReader<File>>),
    Binary(BinaryReader<BufReader<File>>),
    Parquet(Box<ParquetReader>),
    /// A format read whole (MDF4), handed out in chunks.
    Whole {
        rec: Recording,
        next_row: usize,
    },
}

/// Rows `range` of `rec`, with its metadata.
fn slice_rows(rec: &Recording, range: std::ops::Range<usize>) -> Recording {
    let s = |v: &Vec<f64>| v[range.clone()].to_vec();
    let o = |v: &Option<Vec<f64>>| v.as_ref().map(s);
    Recording {
        metadata: rec.metadata.clone(),
        t_s: s(&rec.t_s),
        id_a: s(&rec.id_a),
        iq_a: s(&rec.iq_a),
        vd_ref_v: s(&rec.vd_ref_v),
        vq_ref_v: s(&rec.vq_ref_v),
        omega_e_rad_s: s(&rec.omega_e_rad_s),
        id_ref_a: o(&rec.id_ref_a),
        iq_ref_a: o(&rec.iq_ref_a),
        theta_e_rad: o(&rec.theta_e_rad),
        vdc_v: o(&rec.vdc_v),
        t_magnet_c: o(&rec.t_magnet_c),
        t_winding_c: o(&rec.t_winding_c),
        t_coolant_c: o(&rec.t_coolant_c),
        aux: rec
            .aux
            .iter()
            .map(|a| pmtemp_tables::recording::AuxChannel {
                name: a.name.clone(),
                values: s(&a.values),
            })
            .collect(),
    }
}

/// Reads a recording file chunk by chunk, so that long captures need not fit in memory.
pub struct RecordingReader {
    inner: ReaderInner,
}

impl RecordingReader {
    /// Opens `path` (format by extension) and reads its header.
    pub fn open(path: &Path, opts: &ReadOptions) -> Result<Self, RecordingError> {
        let format = Format::from_path(path)?;
        let file = File::open(path).map_err(|e| RecordingError::io(path, "cannot open", e))?;
        let inner = match format {
            Format::Csv => {
                let size = file.metadata().ok().map(|m| m.len());
                let mut r = CsvReader::new(file, path, opts)?;
                if let Some(n) = size {
                    r.input_size(n);
                }
                ReaderInner::Csv(Box::new(r))
            }
            Format::Parquet => {
                ReaderInner::Parquet(Box::new(ParquetReader::new(file, path, opts)?))
            }
            Format::Mdf4 => ReaderInner::Whole {
                rec: mdf_io::read_mdf_file(path, opts)?,
                next_row: 0,
            },
            Format::Binary => ReaderInner::Binary(BinaryReader::new(
                BufReader::with_capacity(1 << 20, file),
                path,
                opts,
            )?),
        };
        Ok(RecordingReader { inner })
    }

    pub fn metadata(&self) -> &[(String, String)] {
        match &self.inner {
            ReaderInner::Csv(r) => r.metadata(),
            ReaderInner::Binary(r) => r.metadata(),
            ReaderInner::Parquet(r) => r.metadata(),
            ReaderInner::Whole { rec, .. } => &rec.metadata,
        }
    }

    /// Channel names of the recordings [`RecordingReader::next_chunk`] hands out.
    pub fn channel_names(&self) -> Vec<String> {
        match &self.inner {
            ReaderInner::Csv(r) => r.channel_names(),
            ReaderInner::Binary(r) => r.channel_names(),
            ReaderInner::Parquet(r) => r.channel_names(),
            ReaderInner::Whole { rec, .. } => rec
                .channels()
                .into_iter()
                .map(|(n, _)| n.to_string())
                .collect(),
        }
    }

    /// With [`ReadOptions::salvage`] (binary only): the truncation or damage reading
    /// stopped at, once [`RecordingReader::next_chunk`] has returned `None`.
    pub fn salvaged(&self) -> Option<&RecordingError> {
        match &self.inner {
            ReaderInner::Csv(_) | ReaderInner::Parquet(_) | ReaderInner::Whole { .. } => None,
            ReaderInner::Binary(r) => r.salvaged(),
        }
    }

    /// Rows skipped so far ([`ReadOptions::skip_bad_rows`]; text formats only).
    pub fn report(&self) -> Option<&ReadReport> {
        match &self.inner {
            ReaderInner::Csv(r) => Some(r.report()),
            _ => None,
        }
    }

    /// The next rows, about `rows` of them (CSV: at most `rows`; binary: whole blocks
    /// until at least `rows`), each chunk a recording with the file's metadata; `None`
    /// at the end. Time continuity is checked across chunks.
    pub fn next_chunk(&mut self, rows: usize) -> Result<Option<Recording>, RecordingError> {
        match &mut self.inner {
            ReaderInner::Csv(r) => r.next_chunk(rows),
            ReaderInner::Binary(r) => r.next_chunk(rows),
            ReaderInner::Parquet(r) => r.next_chunk(rows),
            ReaderInner::Whole { rec, next_row } => {
                if *next_row >= rec.len() {
                    return Ok(None);
                }
                let end = next_row.saturating_add(rows.max(1)).min(rec.len());
                let chunk = slice_rows(rec, *next_row..end);
                *next_row = end;
                Ok(Some(chunk))
            }
        }
    }
}

enum WriterInner {
    Csv(CsvWriter<File>),
    Binary(BinaryWriter<File>),
    Parquet(Box<ParquetWriter>),
}

/// Writes a recording file row by row or chunk by chunk (format by extension).
pub struct RecordingWriter {
    inner: WriterInner,
    /// Where the file is being written, and the name it gets on success.
    writing: PathBuf,
    final_path: Option<PathBuf>,
}

impl RecordingWriter {
    /// Creates `path` and writes its header; rows are written as they come, so a
    /// logger's file holds everything up to the last block (binary) or row (CSV).
    pub fn create(
        path: &Path,
        metadata: &[(String, String)],
        columns: &[String],
    ) -> Result<Self, RecordingError> {
        Self::create_at(path, path, metadata, columns, None)
    }

    /// Like [`RecordingWriter::create`], but writes to `PATH.partial` and renames it to
    /// `path` in [`RecordingWriter::finish`].
    pub fn create_replacing(
        path: &Path,
        metadata: &[(String, String)],
        columns: &[String],
    ) -> Result<Self, RecordingError> {
        let mut partial = path.as_os_str().to_owned();
        partial.push(".partial");
        Self::create_at(
            path,
            Path::new(&partial),
            metadata,
            columns,
            Some(path.to_path_buf()),
        )
    }

    fn create_at(
        path: &Path,
        writing: &Path,
        metadata: &[(String, String)],
        columns: &[String],
        final_path: Option<PathBuf>,
    ) -> Result<Self, RecordingError> {
        let format = Format::from_path(path)?;
        let file =
            File::create(writing).map_err(|e| RecordingError::io(writing, "cannot create", e))?;
        let made = match format {
            Format::Csv => CsvWriter::new(file, path, metadata, columns).map(WriterInner::Csv),
            Format::Binary => BinaryWriter::new(file, path, metadata, columns, DEFAULT_BLOCK_ROWS)
                .map(WriterInner::Binary),
            Format::Parquet => ParquetWriter::new(file, path, metadata, columns)
                .map(|w| WriterInner::Parquet(Box::new(w))),
            Format::Mdf4 => Err(RecordingError::InvalidRecording {
                path: path.to_path_buf(),
                message: "pmtemp reads MDF4 but does not write it; write .parquet, .csv or .pmrec"
                    .into(),
            }),
        };
        match made {
            Ok(inner) => Ok(RecordingWriter {
                inner,
                writing: writing.to_path_buf(),
                final_path,
            }),
            Err(e) => {
                let _ = std::fs::remove_file(writing);
                Err(e)
            }
        }
    }

    /// One row, values in the order of the columns given at creation.
    pub fn write_row(&mut self, values: &[f64]) -> Result<(), RecordingError> {
        match &mut self.inner {
            WriterInner::Csv(w) => w.write_row(values),
            WriterInner::Binary(w) => w.write_row(values),
            WriterInner::Parquet(w) => w.write_row(values),
        }
    }

    /// Every row of `rec`, whose channels must be the columns given at creation.
    pub fn write_recording(&mut self, rec: &Recording) -> Result<(), RecordingError> {
        match &mut self.inner {
            WriterInner::Csv(w) => w.write_recording(rec),
            WriterInner::Binary(w) => w.write_recording(rec),
            WriterInner::Parquet(w) => w.write_recording(rec),
        }
    }

    /// Completes the file (binary: last block and end marker) and, for
    /// [`RecordingWriter::create_replacing`], moves it to its name.
    pub fn finish(self) -> Result<(), RecordingError> {
        let file = match self.inner {
            WriterInner::Csv(w) => w.finish()?,
            WriterInner::Binary(w) => w.finish()?,
            WriterInner::Parquet(w) => w.finish()?,
        };
        file.sync_all()
            .map_err(|e| RecordingError::io(&self.writing, "cannot write", e))?;
        if let Some(to) = &self.final_path {
            std::fs::rename(&self.writing, to).map_err(|e| {
                RecordingError::io(to, "cannot move the finished file into place", e)
            })?;
        }
        Ok(())
    }

    /// Gives up: removes a `.partial` file (a [`RecordingWriter::create`] file is left
    /// for salvage).
    pub fn abandon(self) {
        if self.final_path.is_some() {
            drop(self.inner);
            let _ = std::fs::remove_file(&self.writing);
        }
    }
}

/// Whether row `i` of `rec` has a finite value in every channel the estimator needs
/// (currents, voltage references, speed); `t_s` is finite by construction.
fn row_usable(rec: &Recording, i: usize) -> bool {
    [
        &rec.id_a,
        &rec.iq_a,
        &rec.vd_ref_v,
        &rec.vq_ref_v,
        &rec.omega_e_rad_s,
    ]
    .iter()
    .all(|c| c.get(i).is_some_and(|v| v.is_finite()))
}

/// Rows of `rec` with NaN or an infinite value in a required channel (what
/// [`ReadOptions::allow_bad_values`] lets through).
pub fn bad_value_rows(rec: &Recording) -> usize {
    (0..rec.len()).filter(|&i| !row_usable(rec, i)).count()
}

/// Removes the rows [`bad_value_rows`] counts, from every channel, and returns how many.
/// For calibration and diagnosis: a sample without a usable value leaves its steady
/// segment one row shorter (the step in `t_s` it leaves is far below the segment
/// detector's gap), instead of making the segment's averages NaN.
pub fn drop_bad_value_rows(rec: &mut Recording) -> usize {
    let keep: Vec<bool> = (0..rec.len()).map(|i| row_usable(rec, i)).collect();
    let dropped = keep.iter().filter(|k| !**k).count();
    if dropped == 0 {
        return 0;
    }
    let retain = |v: &mut Vec<f64>| {
        let mut k = keep.iter();
        v.retain(|_| *k.next().unwrap_or(&true));
    };
    rec.channels_mut().for_each(retain);
    dropped
}
