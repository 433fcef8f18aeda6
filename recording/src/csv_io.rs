//! The CSV interchange format.
//!
//! ```text
//! # pole_pairs=4
//! # scenario=fig3
//! t_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s,t_magnet_c,ambient
//! 0,0,100,-12.5,40.1,1256.6,30.2,25
//! ```
//!
//! `#` lines before the header carry metadata as `key=value` (a `#` line without `=`
//! is kept as a comment, key ""). Blank lines are skipped. Cells are trimmed. The writer
//! writes every value so that it reads back bit for bit (NaN as `NaN`), except that all
//! NaNs read back as the same NaN.
//!
//! Rows are split by the `csv` crate and numbers parsed by `fast-float2`: both are
//! maintained, fuzzed and several times faster than the line splitter and `str::parse`
//! this reader had before (`cargo bench -p pmtemp-recording --bench recording`, group
//! `csv_read`, keeps that old reader as the baseline).

use std::io::{BufRead, BufReader, BufWriter, Cursor, Read, Write};
use std::path::{Path, PathBuf};

use pmtemp_tables::recording::Recording;

use crate::error::{Location, RecordingError};
use crate::schema::{Builder, Checker, Mode, Plan, ReadOptions, validate_for_writing};

/// What the header reader leaves in its buffer, followed by the rest of the input.
type Rest<R> = std::io::Chain<Cursor<Vec<u8>>, R>;

/// The input of the `csv` reader, noting where each line ends: the `csv` crate's own
/// line count skips blank lines, and errors must name the line an editor shows.
struct LineEnds<R> {
    inner: R,
    /// Bytes read so far.
    offset: u64,
    /// Offsets of the `\n`s read but not yet passed by a record.
    ends: std::collections::VecDeque<u64>,
    /// `\n`s before the last record looked up.
    passed: u64,
}

impl<R: Read> Read for LineEnds<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        let base = self.offset;
        self.ends
            .extend(memchr::memchr_iter(b'\n', &buf[..n]).map(|i| base + i as u64));
        self.offset += n as u64;
        Ok(n)
    }
}

impl<R> LineEnds<R> {
    /// 0-based line (counted from the first line after the header) holding `byte`;
    /// bytes must be asked for in increasing order.
    fn line_of(&mut self, byte: u64) -> u64 {
        while self.ends.front().is_some_and(|&e| e < byte) {
            self.ends.pop_front();
            self.passed += 1;
        }
        self.passed
    }
}

/// Reads a CSV recording chunk by chunk.
///
/// The metadata lines and the header are read line by line (they are not CSV); the
/// rows by a `csv` reader positioned after the header, whose record positions give the
/// file line every error names (blank lines included). Cells may be quoted (`"1.5"`,
/// with `""` for a quote), also after leading spaces.
pub struct CsvReader<R: Read> {
    plan: Plan,
    rows: csv::Reader<LineEnds<Rest<R>>>,
    /// File line of the header: the `csv` reader counts lines from the one after it.
    header_line: u64,
    record: csv::ByteRecord,
    row: Vec<f64>,
    builder: Builder,
    checker: Checker,
    skip_bad_rows: bool,
    report: ReadReport,
    done: bool,
}

/// What a reader skipped ([`ReadOptions::skip_bad_rows`]).
#[derive(Debug, Default)]
pub struct ReadReport {
    /// Rows skipped because they could not be read.
    pub skipped_rows: u64,
    /// The first of them, as the error it would have been.
    pub first_skipped: Option<RecordingError>,
}

impl ReadReport {
    fn skip(&mut self, e: RecordingError) {
        self.skipped_rows += 1;
        if self.first_skipped.is_none() {
            self.first_skipped = Some(e);
        }
    }
}

fn parse_metadata_line(text: &str) -> (String, String) {
    match text.split_once('=') {
        Some((k, v)) => (k.trim().to_string(), v.trim().to_string()),
        None => (String::new(), text.trim().to_string()),
    }
}

/// A cell without surrounding spaces; a cell that is quoted after leading spaces (which
/// the `csv` crate keeps literally) unquoted, `""` becoming `"`.
fn clean_cell(field: &[u8]) -> std::borrow::Cow<'_, [u8]> {
    let t = field.trim_ascii();
    match t {
        [b'"', inner @ .., b'"'] => {
            let mut out = Vec::with_capacity(inner.len());
            let mut i = 0;
            while i < inner.len() {
                out.push(inner[i]);
                i += if inner[i] == b'"' && inner.get(i + 1) == Some(&b'"') {
                    2
                } else {
                    1
                };
            }
            let trimmed = out.trim_ascii().to_vec();
            std::borrow::Cow::Owned(trimmed)
        }
        _ => std::borrow::Cow::Borrowed(t),
    }
}

fn csv_builder() -> csv::ReaderBuilder {
    let mut b = csv::ReaderBuilder::new();
    // Rows are counted and checked here, so that the message names the header's count.
    b.has_headers(false).flexible(true).buffer_capacity(1 << 16);
    b
}

impl<R: Read> CsvReader<R> {
    /// Reads the metadata and header of `input`; `path` labels errors.
    pub fn new(input: R, path: &Path, opts: &ReadOptions) -> Result<Self, RecordingError> {
        let mut input = BufReader::with_capacity(1 << 16, input);
        let mut metadata = Vec::new();
        let mut line_no = 0u64;
        let mut raw = Vec::new();
        let header_text = loop {
            raw.clear();
            let n = input
                .read_until(b'\n', &mut raw)
                .map_err(|e| RecordingError::io(path, "cannot read", e))?;
            if n == 0 {
                return Err(RecordingError::NoHeader {
                    path: path.to_path_buf(),
                });
            }
            line_no += 1;
            let text = std::str::from_utf8(&raw).map_err(|_| RecordingError::Csv {
                path: path.to_path_buf(),
                location: Location::Line(line_no),
                message: "the line is not valid UTF-8; save the file as UTF-8 text".into(),
            })?;
            // Spreadsheet programs put a byte-order mark in front of the first line.
            let text = if line_no == 1 {
                text.trim_start_matches('\u{feff}')
            } else {
                text
            };
            let trimmed = text.trim();
            if trimmed.is_empty() {
                continue;
            }
            if let Some(rest) = trimmed.strip_prefix('#') {
                metadata.push(parse_metadata_line(rest));
                continue;
            }
            break trimmed.to_string();
        };
        let mut cells = csv::ByteRecord::new();
        let read_header = csv_builder()
            .from_reader(header_text.as_bytes())
            .read_byte_record(&mut cells);
        if let Err(e) = read_header {
            return Err(RecordingError::Csv {
                path: path.to_path_buf(),
                location: Location::Line(line_no),
                message: format!("the header cannot be split into cells: {e}"),
            });
        }
        let header: Vec<String> = cells
            .iter()
            .map(|c| String::from_utf8_lossy(&clean_cell(c)).into_owned())
            .collect();
        if header.len() == 1 {
            for sep in [';', '\t'] {
                if header[0].contains(sep) {
                    return Err(RecordingError::BadHeader {
                        path: path.to_path_buf(),
                        message: format!(
                            "line {line_no}: the header looks separated by `{}`; pmtemp reads comma-separated files: re-export with commas",
                            sep.escape_default()
                        ),
                    });
                }
            }
        }
        let plan = Plan::resolve(path, &header, &metadata, opts, Mode::Read)?;
        let builder = Builder::new(&plan);
        // The bytes the line reader has buffered beyond the header come first.
        let buffered = input.buffer().to_vec();
        let rest = Cursor::new(buffered).chain(input.into_inner());
        Ok(CsvReader {
            row: vec![0.0; plan.columns.len()],
            plan,
            rows: csv_builder().from_reader(LineEnds {
                inner: rest,
                offset: 0,
                ends: Default::default(),
                passed: 0,
            }),
            header_line: line_no,
            record: csv::ByteRecord::new(),
            builder,
            checker: Checker::default(),
            skip_bad_rows: opts.skip_bad_rows,
            report: ReadReport::default(),
            done: false,
        })
    }

    pub fn metadata(&self) -> &[(String, String)] {
        &self.plan.metadata
    }

    /// Channel names of the recordings this reader hands out.
    pub fn channel_names(&self) -> Vec<String> {
        self.plan.output_names()
    }

    /// Rows skipped so far ([`ReadOptions::skip_bad_rows`]).
    pub fn report(&self) -> &ReadReport {
        &self.report
    }

    /// Parses the current record into `self.row` and checks it.
    fn parse_row(&mut self, line_no: u64) -> Result<(), RecordingError> {
        let plan = &self.plan;
        let path = &plan.path;
        let location = || Location::Line(line_no);
        let n_cols = plan.columns.len();
        if self.record.len() != n_cols {
            let first = self.record.get(0).unwrap_or_default().trim_ascii_start();
            if first.starts_with(b"#") {
                return Err(RecordingError::Csv {
                    path: path.clone(),
                    location: location(),
                    message:
                        "`#` lines are allowed only before the header; move it up or delete it"
                            .into(),
                });
            }
            return Err(RecordingError::FieldCount {
                path: path.clone(),
                location: location(),
                line_fields: self.record.len(),
                header_fields: n_cols,
            });
        }
        for (i, (field, dst)) in self.record.iter().zip(self.row.iter_mut()).enumerate() {
            let col = &plan.columns[i];
            let mut text = field.trim_ascii();
            let unquoted;
            if text.first() == Some(&b'"') {
                unquoted = clean_cell(text);
                text = &unquoted;
            }
            *dst = if text.is_empty() {
                if col.required && !(plan.allow_bad_values && plan.time_column != Some(i)) {
                    return Err(RecordingError::MissingValue {
                        path: path.clone(),
                        location: location(),
                        column: col.label(),
                        what: "empty cell",
                    });
                }
                // Loggers leave cells empty when a channel drops out; kept as NaN so
                // that the later stages see (and report) the gap.
                f64::NAN
            } else {
                match fast_float2::parse::<f64, _>(text) {
                    Ok(v) => v * col.factor,
                    Err(_) => {
                        return Err(RecordingError::BadNumber {
                            path: path.clone(),
                            location: location(),
                            column: col.label(),
                            text: String::from_utf8_lossy(text).into_owned(),
                        });
                    }
                }
            };
        }
        self.checker.check_row(plan, &self.row, location)
    }

    /// Reads up to `max_rows` rows; `None` at the end of the file.
    pub fn next_chunk(&mut self, max_rows: usize) -> Result<Option<Recording>, RecordingError> {
        if self.done {
            return Ok(None);
        }
        while self.builder.rows() < max_rows {
            let line_no = match self.rows.read_byte_record(&mut self.record) {
                Ok(false) => {
                    self.done = true;
                    break;
                }
                // The line of the record's last byte (its line break): where a record
                // starts, the `csv` crate counts the blank lines before it in.
                Ok(true) => {
                    let end = self.rows.position().byte();
                    self.header_line + 1 + self.rows.get_mut().line_of(end.saturating_sub(1))
                }
                Err(e) => {
                    let end = self.rows.position().byte();
                    let line_no =
                        self.header_line + 1 + self.rows.get_mut().line_of(end.saturating_sub(1));
                    let e = match e.into_kind() {
                        csv::ErrorKind::Io(e) => {
                            return Err(RecordingError::io(&self.plan.path, "cannot read", e));
                        }
                        other => RecordingError::Csv {
                            path: self.plan.path.clone(),
                            location: Location::Line(line_no),
                            message: format!("the row cannot be split into cells: {other:?}"),
                        },
                    };
                    if self.skip_bad_rows {
                        self.report.skip(e);
                        continue;
                    }
                    return Err(e);
                }
            };
            // A line of spaces is a blank line.
            if self.record.len() == 1 && self.record[0].trim_ascii().is_empty() {
                continue;
            }
            match self.parse_row(line_no) {
                Ok(()) => {
                    for (dst, &v) in self.builder.values.iter_mut().zip(&self.row) {
                        dst.push(v);
                    }
                }
                Err(e) if self.skip_bad_rows => self.report.skip(e),
                Err(e) => return Err(e),
            }
        }
        if self.done && self.builder.rows() == 0 {
            return Ok(None);
        }
        Ok(Some(self.builder.take(&self.plan)))
    }
}

/// Reads a whole CSV recording.
pub fn read_csv<R: Read>(
    input: R,
    path: &Path,
    opts: &ReadOptions,
) -> Result<Recording, RecordingError> {
    read_csv_counting(input, path, opts).map(|(r, _)| r)
}

/// Reads a whole CSV recording and says what was skipped.
pub fn read_csv_counting<R: Read>(
    input: R,
    path: &Path,
    opts: &ReadOptions,
) -> Result<(Recording, ReadReport), RecordingError> {
    let mut reader = CsvReader::new(input, path, opts)?;
    let rec = match reader.next_chunk(usize::MAX)? {
        Some(r) => r,
        // A header without rows is a valid, empty recording.
        None => reader.builder.take(&reader.plan),
    };
    Ok((rec, reader.report))
}

/// Writes a CSV recording row by row (for loggers and for converting long captures).
pub struct CsvWriter<W: Write> {
    out: BufWriter<W>,
    path: PathBuf,
    plan: Plan,
    checker: Checker,
    rows: u64,
    line: Vec<u8>,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the metadata and the header. `path` labels errors.
    pub fn new(
        output: W,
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
        let mut out = BufWriter::with_capacity(1 << 16, output);
        let mut head = String::new();
        for (k, v) in metadata {
            if k.is_empty() {
                head.push_str(&format!("# {v}\n"));
            } else {
                head.push_str(&format!("# {k}={v}\n"));
            }
        }
        head.push_str(&columns.join(","));
        head.push('\n');
        out.write_all(head.as_bytes())
            .map_err(|e| RecordingError::io(path, "cannot write", e))?;
        Ok(CsvWriter {
            out,
            path: path.to_path_buf(),
            plan,
            checker: Checker::default(),
            rows: 0,
            line: Vec::with_capacity(256),
        })
    }

    /// Writes one row, values in the order of the columns given to [`CsvWriter::new`].
    pub fn write_row(&mut self, values: &[f64]) -> Result<(), RecordingError> {
        if values.len() != self.plan.columns.len() {
            return Err(RecordingError::InvalidRecording {
                path: self.path.clone(),
                message: format!(
                    "row {} has {} values for {} columns",
                    self.rows,
                    values.len(),
                    self.plan.columns.len()
                ),
            });
        }
        let row = self.rows;
        self.line.clear();
        for (i, &v) in values.iter().enumerate() {
            self.checker
                .check(&self.plan, i, v, || Location::Row(row))?;
            if i > 0 {
                self.line.push(b',');
            }
            format_f64(&mut self.line, v);
        }
        self.line.push(b'\n');
        self.out
            .write_all(&self.line)
            .map_err(|e| RecordingError::io(&self.path, "cannot write", e))?;
        self.rows += 1;
        Ok(())
    }

    /// Writes every row of `rec`, whose channels must be the writer's columns.
    pub fn write_recording(&mut self, rec: &Recording) -> Result<(), RecordingError> {
        let channels = channels_matching(&self.path, &self.plan, rec)?;
        let mut row = vec![0.0; channels.len()];
        for r in 0..rec.len() {
            for (dst, ch) in row.iter_mut().zip(&channels) {
                *dst = ch[r];
            }
            self.write_row(&row)?;
        }
        Ok(())
    }

    /// Flushes and returns the output.
    pub fn finish(self) -> Result<W, RecordingError> {
        let path = self.path;
        self.out
            .into_inner()
            .map_err(|e| RecordingError::io(&path, "cannot write", e.into_error()))
    }
}

/// The channels of `rec` in writer column order, after checking they are the ones the
/// writer was created with.
pub(crate) fn channels_matching<'a>(
    path: &Path,
    plan: &Plan,
    rec: &'a Recording,
) -> Result<Vec<&'a [f64]>, RecordingError> {
    rec.check_lengths()
        .map_err(|e| RecordingError::InvalidRecording {
            path: path.to_path_buf(),
            message: format!("{e}; fix the recording before writing it"),
        })?;
    let channels = rec.channels();
    let names: Vec<&str> = channels.iter().map(|(n, _)| *n).collect();
    let expected: Vec<&str> = plan.columns.iter().map(|c| c.name.as_str()).collect();
    if names != expected {
        return Err(RecordingError::InvalidRecording {
            path: path.to_path_buf(),
            message: format!(
                "the recording has channels [{}] but the file was created with columns [{}]",
                names.join(", "),
                expected.join(", ")
            ),
        });
    }
    Ok(channels.into_iter().map(|(_, v)| v).collect())
}

/// Shortest text that parses back to the same `f64`; exponent form only for very large
/// or small magnitudes, where plain decimals get long.
pub(crate) fn format_f64(out: &mut Vec<u8>, v: f64) {
    use std::io::Write as _;
    let a = v.abs();
    // Writing into a Vec cannot fail.
    let _ = if v.is_nan() {
        out.write_all(b"NaN")
    } else if a == 0.0 || !a.is_finite() || (1e-5..1e16).contains(&a) {
        write!(out, "{v}")
    } else {
        write!(out, "{v:e}")
    };
}

/// Writes a whole recording as CSV.
pub fn write_csv<W: Write>(output: W, path: &Path, rec: &Recording) -> Result<W, RecordingError> {
    let columns: Vec<String> = rec
        .channels()
        .into_iter()
        .map(|(n, _)| n.to_string())
        .collect();
    let mut w = CsvWriter::new(output, path, &rec.metadata, &columns)?;
    w.write_recording(rec)?;
    w.finish()
}
