//! Parquet recordings (`.parquet`), through arrow-rs: what pandas, polars, DuckDB and
//! Spark read and write.
//!
//! One column per channel, by name, read with the same column plan as CSV (mapping,
//! scaling, `speed_rpm`, required columns). Floating-point and integer columns are read
//! as `f64`; a null is an empty cell (NaN). The recording's metadata lines are the
//! file's key-value metadata, in order (`ARROW:schema` and `pandas`, which the writers
//! put there for themselves, are left out). Written with 65 536-row row groups, Snappy
//! compressed (pandas' default), no dictionary encoding (floats rarely repeat).
//!
//! Integrity: Parquet's index is its footer, so a file cut short cannot be read at all
//! (`.pmrec` keeps the blocks before the damage); the error says so.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type, UInt16Type,
    UInt32Type, UInt64Type,
};
use arrow_array::{Array, ArrayRef, Float64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReader,
    ParquetRecordBatchReaderBuilder,
};
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use pmtemp_tables::recording::Recording;

use crate::csv_io::channels_matching;
use crate::error::{Location, RecordingError};
use crate::parquet_pages::check_page_sizes;
use crate::schema::{Builder, Checker, Mode, Plan, ReadOptions, validate_for_writing};

/// Rows per row group the writer uses, and per batch the reader decodes.
pub const ROW_GROUP_ROWS: usize = 65_536;

/// Key-value metadata that Arrow writers keep for themselves.
fn foreign_key(k: &str) -> bool {
    k == "ARROW:schema" || k == "pandas"
}

fn bad(path: &Path, message: String) -> RecordingError {
    RecordingError::InvalidRecording {
        path: path.to_path_buf(),
        message,
    }
}

fn parquet_error(path: &Path, e: impl std::fmt::Display) -> RecordingError {
    bad(
        path,
        format!(
            "not a readable Parquet file ({e}); a Parquet file cut short has lost its footer and cannot be salvaged: copy it again or re-export it"
        ),
    )
}

/// Runs one step of the parquet crate's decoder. It panics on some damaged files (found
/// by the mutation proptests, e.g. in its byte-stream-split decoder): such a file is
/// then an error naming `what` was damaged, not a crash.
fn decoder_guarded<T, E: std::fmt::Display>(
    what: &str,
    step: impl FnOnce() -> Result<T, E>,
) -> Result<T, String> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(step)) {
        Ok(result) => result.map_err(|e| e.to_string()),
        Err(_) => Err(format!("{what} (the decoder gave up)")),
    }
}

/// Reads a Parquet recording batch by batch.
pub struct ParquetReader {
    plan: Plan,
    batches: ParquetRecordBatchReader,
    builder: Builder,
    checker: Checker,
    rows: u64,
    done: bool,
    /// Rows the footer claims, at most one per byte of the file (a damaged footer may
    /// claim billions).
    claimed_rows: usize,
}

impl ParquetReader {
    /// Opens `path` and resolves its columns.
    pub fn open(path: &Path, opts: &ReadOptions) -> Result<Self, RecordingError> {
        let file = File::open(path).map_err(|e| RecordingError::io(path, "cannot open", e))?;
        Self::new(file, path, opts)
    }

    /// Reads the footer of `input`; `path` labels errors.
    pub fn new<T: parquet::file::reader::ChunkReader + 'static>(
        input: T,
        path: &Path,
        opts: &ReadOptions,
    ) -> Result<Self, RecordingError> {
        let file_len = input.len();
        let footer = decoder_guarded("damaged footer", || {
            ArrowReaderMetadata::load(&input, ArrowReaderOptions::default())
        })
        .map_err(|e| parquet_error(path, e))?;
        check_page_sizes(&input, footer.metadata()).map_err(|e| {
            bad(
                path,
                format!("damaged Parquet file: {e}; copy it again or re-export it"),
            )
        })?;
        let builder = ParquetRecordBatchReaderBuilder::new_with_metadata(input, footer);
        let claimed_rows = builder.metadata().file_metadata().num_rows();
        let metadata: Vec<(String, String)> = builder
            .metadata()
            .file_metadata()
            .key_value_metadata()
            .map(|kv| {
                kv.iter()
                    .filter(|kv| !foreign_key(&kv.key))
                    .map(|kv| (kv.key.clone(), kv.value.clone().unwrap_or_default()))
                    .collect()
            })
            .unwrap_or_default();
        let schema = builder.schema().clone();
        let header: Vec<String> = schema.fields().iter().map(|f| f.name().clone()).collect();
        for f in schema.fields() {
            if !numeric(f.data_type()) {
                return Err(bad(
                    path,
                    format!(
                        "column `{}` holds {}, not numbers; pmtemp reads integer and floating-point columns: drop or convert it",
                        f.name(),
                        f.data_type()
                    ),
                ));
            }
        }
        let plan = Plan::resolve(path, &header, &metadata, opts, Mode::Read)?;
        let batches = decoder_guarded("damaged column metadata", || {
            builder.with_batch_size(ROW_GROUP_ROWS).build()
        })
        .map_err(|e| parquet_error(path, e))?;
        Ok(ParquetReader {
            builder: Builder::new(&plan),
            plan,
            batches,
            checker: Checker::default(),
            rows: 0,
            done: false,
            claimed_rows: usize::try_from(claimed_rows)
                .unwrap_or(0)
                .min(usize::try_from(file_len).unwrap_or(usize::MAX)),
        })
    }

    pub fn metadata(&self) -> &[(String, String)] {
        &self.plan.metadata
    }

    /// Channel names of the recordings this reader hands out.
    pub fn channel_names(&self) -> Vec<String> {
        self.plan.output_names()
    }

    fn take_batch(&mut self, batch: &RecordBatch) -> Result<(), RecordingError> {
        let first = self.rows;
        let before = self.builder.rows();
        for (c, column) in batch.columns().iter().enumerate() {
            let col = &self.plan.columns[c];
            let dst = &mut self.builder.values[c];
            append_f64(dst, column, col.factor);
            // A null is an empty cell: an error in a required column unless bad values
            // are kept.
            if column.null_count() > 0
                && col.required
                && (!self.plan.allow_bad_values || self.plan.time_column == Some(c))
            {
                let k = (0..column.len()).find(|&k| column.is_null(k)).unwrap_or(0);
                let e = RecordingError::MissingValue {
                    path: self.plan.path.clone(),
                    location: Location::Row(first + k as u64),
                    column: col.label(),
                    what: "empty cell (null)",
                };
                for v in &mut self.builder.values {
                    v.truncate(before);
                }
                return Err(e);
            }
            let new = &self.builder.values[c][before..];
            if let Err(e) = self
                .checker
                .check_slice(&self.plan, c, new, |k| Location::Row(first + k as u64))
            {
                for v in &mut self.builder.values {
                    v.truncate(before);
                }
                return Err(e);
            }
        }
        self.rows += batch.num_rows() as u64;
        Ok(())
    }

    /// Reads whole batches until at least `min_rows` rows are collected or the file
    /// ends; `None` at the end.
    pub fn next_chunk(&mut self, min_rows: usize) -> Result<Option<Recording>, RecordingError> {
        while !self.done && self.builder.rows() < min_rows.max(1) {
            let batches = &mut self.batches;
            match decoder_guarded("damaged data page", || batches.next().transpose()) {
                Ok(None) => self.done = true,
                Err(e) => return Err(parquet_error(&self.plan.path, e)),
                Ok(Some(batch)) => self.take_batch(&batch)?,
            }
        }
        if self.done && self.builder.rows() == 0 {
            return Ok(None);
        }
        Ok(Some(self.builder.take(&self.plan)))
    }
}

fn numeric(t: &DataType) -> bool {
    use DataType::*;
    matches!(
        t,
        Float64 | Float32 | Int8 | Int16 | Int32 | Int64 | UInt8 | UInt16 | UInt32 | UInt64
    )
}

/// Appends `column` as `f64`, nulls as NaN, times `factor`.
fn append_f64(dst: &mut Vec<f64>, column: &ArrayRef, factor: f64) {
    let start = dst.len();
    macro_rules! ints {
        ($t:ty) => {
            dst.extend(
                column
                    .as_primitive::<$t>()
                    .values()
                    .iter()
                    .map(|&v| v as f64),
            )
        };
    }
    match column.data_type() {
        // The common case: one copy.
        DataType::Float64 => dst.extend_from_slice(column.as_primitive::<Float64Type>().values()),
        DataType::Float32 => ints!(Float32Type),
        DataType::Int8 => ints!(Int8Type),
        DataType::Int16 => ints!(Int16Type),
        DataType::Int32 => ints!(Int32Type),
        DataType::Int64 => ints!(Int64Type),
        DataType::UInt8 => ints!(UInt8Type),
        DataType::UInt16 => ints!(UInt16Type),
        DataType::UInt32 => ints!(UInt32Type),
        DataType::UInt64 => ints!(UInt64Type),
        // Checked when the file was opened.
        _ => dst.resize(start + column.len(), f64::NAN),
    }
    if let Some(nulls) = column.nulls() {
        for (k, valid) in nulls.iter().enumerate() {
            if !valid {
                dst[start + k] = f64::NAN;
            }
        }
    }
    if factor != 1.0 {
        dst[start..].iter_mut().for_each(|v| *v *= factor);
    }
}

/// Reads a whole Parquet recording.
pub fn read_parquet_file(path: &Path, opts: &ReadOptions) -> Result<Recording, RecordingError> {
    let mut r = ParquetReader::open(path, opts)?;
    // Room for every row up front, so that the columns are not moved as they grow.
    r.builder.reserve(r.claimed_rows);
    Ok(match r.next_chunk(usize::MAX)? {
        Some(rec) => rec,
        None => r.builder.take(&r.plan),
    })
}

/// Writes a Parquet recording chunk by chunk.
pub struct ParquetWriter {
    writer: ArrowWriter<File>,
    schema: Arc<Schema>,
    path: PathBuf,
    plan: Plan,
    checker: Checker,
    /// Rows handed to [`ParquetWriter::write_row`] not yet written.
    pending: Vec<Vec<f64>>,
    rows: u64,
}

impl ParquetWriter {
    /// Starts a file with these metadata and columns; `path` labels errors.
    pub fn new(
        output: File,
        path: &Path,
        metadata: &[(String, String)],
        columns: &[String],
    ) -> Result<Self, RecordingError> {
        validate_for_writing(path, metadata, columns)?;
        let plan = Plan::resolve(
            path,
            columns,
            metadata,
            &ReadOptions::default(),
            Mode::Write,
        )?;
        let schema = Arc::new(Schema::new(
            columns
                .iter()
                .map(|c| Field::new(c, DataType::Float64, false))
                .collect::<Vec<_>>(),
        ));
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_dictionary_enabled(false)
            .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
            .set_key_value_metadata(Some(
                metadata
                    .iter()
                    .map(|(k, v)| KeyValue::new(k.clone(), v.clone()))
                    .collect(),
            ))
            .build();
        let writer = ArrowWriter::try_new(output, schema.clone(), Some(props))
            .map_err(|e| bad(path, format!("cannot start the Parquet file: {e}")))?;
        Ok(ParquetWriter {
            writer,
            schema,
            path: path.to_path_buf(),
            pending: vec![Vec::new(); columns.len()],
            plan,
            checker: Checker::default(),
            rows: 0,
        })
    }

    fn write_columns(&mut self, columns: Vec<ArrayRef>) -> Result<(), RecordingError> {
        let batch = RecordBatch::try_new(self.schema.clone(), columns)
            .map_err(|e| bad(&self.path, format!("cannot write: {e}")))?;
        self.writer
            .write(&batch)
            .map_err(|e| bad(&self.path, format!("cannot write: {e}")))
    }

    fn flush_pending(&mut self) -> Result<(), RecordingError> {
        if self.pending.first().is_none_or(Vec::is_empty) {
            return Ok(());
        }
        let columns = self
            .pending
            .iter_mut()
            .map(|v| Arc::new(Float64Array::from(std::mem::take(v))) as ArrayRef)
            .collect();
        self.write_columns(columns)
    }

    /// One row, values in the order of the columns given at creation.
    pub fn write_row(&mut self, values: &[f64]) -> Result<(), RecordingError> {
        if values.len() != self.plan.columns.len() {
            return Err(bad(
                &self.path,
                format!(
                    "row {} has {} values for {} columns",
                    self.rows,
                    values.len(),
                    self.plan.columns.len()
                ),
            ));
        }
        let row = self.rows;
        self.checker
            .check_row(&self.plan, values, || Location::Row(row))?;
        for (dst, &v) in self.pending.iter_mut().zip(values) {
            dst.push(v);
        }
        self.rows += 1;
        if self.pending[0].len() >= ROW_GROUP_ROWS {
            self.flush_pending()?;
        }
        Ok(())
    }

    /// Every row of `rec`, whose channels must be the columns given at creation.
    pub fn write_recording(&mut self, rec: &Recording) -> Result<(), RecordingError> {
        self.flush_pending()?;
        let channels = channels_matching(&self.path, &self.plan, rec)?;
        let first = self.rows;
        for (c, values) in channels.iter().enumerate() {
            self.checker
                .check_slice(&self.plan, c, values, |k| Location::Row(first + k as u64))?;
        }
        let columns = channels
            .iter()
            .map(|v| Arc::new(Float64Array::from(v.to_vec())) as ArrayRef)
            .collect();
        self.write_columns(columns)?;
        self.rows += rec.len() as u64;
        Ok(())
    }

    /// Writes the footer and returns the file.
    pub fn finish(mut self) -> Result<File, RecordingError> {
        self.flush_pending()?;
        self.writer
            .into_inner()
            .map_err(|e| bad(&self.path, format!("cannot finish the Parquet file: {e}")))
    }
}
