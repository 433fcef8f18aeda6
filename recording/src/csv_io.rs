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
//! Rows are split by `simd-csv` (SIMD search for the structural bytes, the splitter of
//! the `xan` tool) and numbers parsed by `fast-float2`; the `csv` crate splits the header
//! and the rare record that runs over a line break (see [`CsvReader`]). A row of plain
//! numbers is parsed in one pass over its bytes, any other row cell by cell. The bench
//! (`cargo bench --workspace --bench recording`, group `csv_read`) keeps the hand-written
//! reader this replaced as its baseline.

use std::io::{BufRead, BufReader, BufWriter, Cursor, Read, Write};
use std::path::{Path, PathBuf};

use pmtemp_tables::recording::Recording;

use crate::error::{Location, RecordingError};
use crate::schema::{Builder, Checker, Mode, Plan, ReadOptions, validate_for_writing};

/// Rows read before the columns are sized from the length of a row.
const SIZE_SAMPLE_ROWS: u64 = 1024;

/// What the header reader leaves in its buffer, followed by the rest of the input.
type Rest<R> = std::io::Chain<Cursor<Vec<u8>>, R>;

/// Offsets of the line ends read so far, shared between the input wrapper and the
/// reader (the `simd-csv` reader does not hand its input back while it runs).
#[derive(Debug, Default)]
struct LineState {
    /// Bytes read so far.
    offset: u64,
    /// Offsets of the `\n`s read but not yet passed by a record.
    ends: std::collections::VecDeque<u64>,
    /// `\n`s before the last record looked up.
    passed: u64,
}

impl LineState {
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

type SharedLines = std::sync::Arc<std::sync::Mutex<LineState>>;

fn lines(shared: &SharedLines) -> std::sync::MutexGuard<'_, LineState> {
    // Nothing panics while holding the lock; a poisoned one still holds valid offsets.
    shared.lock().unwrap_or_else(|p| p.into_inner())
}

/// The input of the row splitter, noting where each line ends: the splitter skips blank
/// lines without counting them, and errors must name the line an editor shows.
struct LineEnds<R> {
    inner: R,
    state: SharedLines,
}

impl<R: Read> Read for LineEnds<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        let mut st = lines(&self.state);
        let base = st.offset;
        st.ends
            .extend(memchr::memchr_iter(b'\n', &buf[..n]).map(|i| base + i as u64));
        st.offset += n as u64;
        Ok(n)
    }
}

/// A record that holds a quote or a line break, split again by the `csv` crate.
struct Overflow {
    rows: csv::Reader<Cursor<Vec<u8>>>,
    /// File line of the record's first byte.
    first_line: u64,
    /// Its bytes, to count the line breaks before each row.
    bytes_lines: Vec<u64>,
}

/// Reads a CSV recording chunk by chunk.
///
/// The metadata lines and the header are read line by line (they are not CSV); the
/// rows by a `csv` reader positioned after the header, whose record positions give the
/// file line every error names (blank lines included). Cells may be quoted (`"1.5"`,
/// with `""` for a quote), also after leading spaces.
///
/// A record with a quote, or a carriage return or line break inside it, is split again
/// by the `csv` crate, so that such rows read exactly as they always did: `simd-csv`
/// opens a quoted field at a quote anywhere in a cell and ends records only at `\n`,
/// the `csv` crate opens quotes only at the start of a cell and also ends records at a
/// lone `\r`. A `simd-csv` record is therefore one or more whole `csv` records (its
/// quoted stretches cover the `csv` crate's), and a stray quote mid-cell (`1.5"`) spoils
/// that row only, not the rest of the file. Numeric recordings rarely quote anything, so
/// nearly every row takes the fast path.
pub struct CsvReader<R: Read> {
    plan: Plan,
    rows: simd_csv::ZeroCopyReader<LineEnds<Rest<R>>>,
    lines: SharedLines,
    /// Records read since the line ends were last looked up.
    since_lookup: u32,
    overflow: Option<Overflow>,
    /// File line of the header: line offsets count from the one after it.
    header_line: u64,
    record: csv::ByteRecord,
    row: Vec<f64>,
    /// Scale factor of every column, in plan order (`--columns ...*FACTOR`).
    factors: Vec<f64>,
    /// Columns that [`Checker::check_row`] would look at (required, or time), so that
    /// the others are not visited per row.
    checked: Vec<usize>,
    /// Size of the whole input, when known ([`CsvReader::input_size`]), to size the
    /// columns once instead of growing them by doubling.
    input_size: Option<u64>,
    /// Bytes of the metadata and header lines, and bytes per row measured on the first
    /// [`SIZE_SAMPLE_ROWS`] rows.
    header_bytes: u64,
    bytes_per_row: Option<f64>,
    rows_read: u64,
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
        let mut header_bytes = 0u64;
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
            header_bytes += n as u64;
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
            // Lines ended by a lone `\r` (old Mac text) would make the whole file one
            // line and read as an empty recording.
            if trimmed.contains('\r') {
                return Err(RecordingError::Csv {
                    path: path.to_path_buf(),
                    location: Location::Line(line_no),
                    message: "the lines end with a lone carriage return (`\\r`, old Mac text); re-save the file with LF or CRLF line ends".into(),
                });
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
        let lines = SharedLines::default();
        let checked = (0..plan.columns.len())
            .filter(|&i| plan.columns[i].required || plan.time_column == Some(i))
            .collect();
        Ok(CsvReader {
            row: vec![0.0; plan.columns.len()],
            factors: plan.columns.iter().map(|c| c.factor).collect(),
            checked,
            input_size: None,
            header_bytes,
            bytes_per_row: None,
            rows_read: 0,
            plan,
            rows: simd_csv::ZeroCopyReaderBuilder::new()
                .has_headers(false)
                .flexible(true)
                .buffer_capacity(1 << 16)
                .from_reader(LineEnds {
                    inner: rest,
                    state: lines.clone(),
                }),
            lines,
            since_lookup: 0,
            overflow: None,
            header_line: line_no,
            record: csv::ByteRecord::new(),
            builder,
            checker: Checker::default(),
            skip_bad_rows: opts.skip_bad_rows,
            report: ReadReport::default(),
            done: false,
        })
    }

    /// Tells the reader how many bytes the whole input holds (a file's length), so that
    /// it can size its columns from the length of the first rows: growing 13 columns by
    /// doubling cost about a tenth of the read (copies and page faults, perf on the
    /// bench). A wrong size costs only memory or growth, never rows; the room reserved
    /// is at most about 4 × the bytes left (a row of `n` cells has at least `2n` bytes,
    /// and holds `8n` bytes of values), and what is left unused is given back at the end.
    pub fn input_size(&mut self, bytes: u64) {
        self.input_size = Some(bytes);
    }

    /// Reserves room for the rows the input is expected to still hold, once the first
    /// rows have shown how long a row is; never beyond `max_rows` in the chunk.
    fn reserve_rows(&mut self, max_rows: usize) {
        let (Some(total), Some(per_row)) = (self.input_size, self.bytes_per_row) else {
            return;
        };
        let left = total.saturating_sub(self.header_bytes + self.rows.position()) as f64;
        // A little over the estimate, so that rows slightly longer than the first ones
        // do not trigger one doubling at the very end.
        let expected = (left / per_row * 1.05) as usize + 64;
        let room = max_rows.saturating_sub(self.builder.rows()).min(expected);
        self.builder.reserve(room);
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

    /// Reads up to `max_rows` rows; `None` at the end of the file.
    pub fn next_chunk(&mut self, max_rows: usize) -> Result<Option<Recording>, RecordingError> {
        if self.done {
            return Ok(None);
        }
        self.reserve_rows(max_rows);
        while self.builder.rows() < max_rows {
            if self.overflow.is_some() {
                self.next_overflow_row()?;
                continue;
            }
            // The row's error, if any; the row itself goes straight into the columns,
            // so that the common case moves no `Result` of the large error type.
            let (failed, resplit) = match self.rows.read_byte_record() {
                Ok(None) => {
                    self.done = true;
                    break;
                }
                Ok(Some(record)) => {
                    let slice = record.as_slice();
                    if memchr::memchr3(b'"', b'\r', b'\n', slice).is_some() {
                        let mut bytes = slice.to_vec();
                        bytes.push(b'\n');
                        (None, Some(bytes))
                    } else if record.len() == 1 && slice.trim_ascii().is_empty() {
                        // A line of spaces is a blank line.
                        continue;
                    } else if parse_plain_row(&self.factors, &mut self.row, slice) {
                        match self.checker.check_row_columns(
                            &self.plan,
                            &self.checked,
                            &self.row,
                            || Location::Line(0),
                        ) {
                            Ok(()) => {
                                self.builder.push_row(&self.row);
                                (None, None)
                            }
                            Err(e) => (Some(e), None),
                        }
                    } else {
                        let first = record.get(0).unwrap_or_default();
                        match parse_row(
                            &self.plan,
                            &self.checked,
                            &mut self.row,
                            &mut self.checker,
                            record.len(),
                            first,
                            record.iter(),
                        ) {
                            Ok(()) => {
                                self.builder.push_row(&self.row);
                                (None, None)
                            }
                            Err(e) => (Some(e), None),
                        }
                    }
                }
                Err(e) => {
                    return Err(match e.into_kind() {
                        simd_csv::ErrorKind::Io(e) => {
                            RecordingError::io(&self.plan.path, "cannot read", e)
                        }
                        other => RecordingError::Csv {
                            path: self.plan.path.clone(),
                            location: Location::Line(self.line_of_last_record()),
                            message: format!("the row cannot be split into cells: {other:?}"),
                        },
                    });
                }
            };
            // Errors name the line of the record's last byte (its line break), known
            // once the splitter has let go of the record; it is looked up only for
            // errors, and every 4096 rows to let go of the line ends passed.
            self.since_lookup += 1;
            if self.since_lookup >= 4096 {
                self.line_of_last_record();
            }
            self.rows_read += 1;
            if self.rows_read == SIZE_SAMPLE_ROWS {
                let bytes = self.rows.position();
                // A row of n cells has at least 2n bytes (rows skipped as bad may be
                // shorter): the bound that keeps the reservation within 4 × the input.
                let shortest = 2.0 * self.plan.columns.len() as f64;
                self.bytes_per_row = Some((bytes as f64 / SIZE_SAMPLE_ROWS as f64).max(shortest));
                self.reserve_rows(max_rows);
            }
            if let Some(bytes) = resplit {
                // A record split again: its rows' lines count on from its first line.
                let line_no = self.line_of_last_record();
                let breaks = memchr::memchr_iter(b'\n', &bytes).count() as u64;
                let bytes_lines = memchr::memchr_iter(b'\n', &bytes)
                    .map(|i| i as u64)
                    .collect();
                self.overflow = Some(Overflow {
                    rows: csv_builder().from_reader(Cursor::new(bytes)),
                    first_line: line_no + 1 - breaks,
                    bytes_lines,
                });
                continue;
            }
            if let Some(e) = failed {
                self.accept(Err(e), None)?;
            }
        }
        if self.done && self.builder.rows() == 0 {
            return Ok(None);
        }
        if self.done {
            // The estimate can overshoot when the first rows were shorter than the rest.
            self.builder.shrink_oversized();
        }
        Ok(Some(self.builder.take(&self.plan)))
    }

    /// File line of the last byte of the record just read.
    fn line_of_last_record(&mut self) -> u64 {
        self.since_lookup = 0;
        let end = self.rows.position();
        self.header_line + 1 + lines(&self.lines).line_of(end.saturating_sub(1))
    }

    /// Keeps the row just parsed (`Ok(true)`), or skips or returns its error, which is
    /// given `line_no` (by default the line of the record just read).
    fn accept(
        &mut self,
        result: Result<bool, RecordingError>,
        line_no: Option<u64>,
    ) -> Result<(), RecordingError> {
        match result {
            Ok(false) => Ok(()),
            Ok(true) => {
                self.builder.push_row(&self.row);
                Ok(())
            }
            Err(mut e) => {
                let line_no = match line_no {
                    Some(l) => l,
                    None => self.line_of_last_record(),
                };
                if let Some(l) = e.location_mut() {
                    *l = Location::Line(line_no);
                }
                if self.skip_bad_rows {
                    self.report.skip(e);
                    Ok(())
                } else {
                    Err(e)
                }
            }
        }
    }

    /// Reads the next row of the record being split again.
    fn next_overflow_row(&mut self) -> Result<(), RecordingError> {
        let Some(o) = self.overflow.as_mut() else {
            return Ok(());
        };
        let result = match o.rows.read_byte_record(&mut self.record) {
            Ok(false) => {
                self.overflow = None;
                return Ok(());
            }
            Ok(true) => {
                if self.record.len() == 1 && self.record[0].trim_ascii().is_empty() {
                    Ok(false)
                } else {
                    let first = self.record.get(0).unwrap_or_default();
                    parse_row(
                        &self.plan,
                        &self.checked,
                        &mut self.row,
                        &mut self.checker,
                        self.record.len(),
                        first,
                        self.record.iter(),
                    )
                    .map(|()| true)
                }
            }
            Err(e) => Err(RecordingError::Csv {
                path: self.plan.path.clone(),
                location: Location::Line(0),
                message: format!("the row cannot be split into cells: {:?}", e.kind()),
            }),
        };
        // The line of the row's last byte, as for the other rows.
        let end = o.rows.position().byte().saturating_sub(1);
        let before = o.bytes_lines.partition_point(|&b| b < end) as u64;
        let line_no = o.first_line + before;
        self.accept(result, Some(line_no))
    }
}

/// The common row in one pass: every cell a number with nothing around it, as many
/// cells as columns. Parsing straight through the record's bytes, with the separator
/// checked after each number, skips the per-cell trimming and the cell boundaries the
/// splitter found (about a tenth of a full-precision read). Anything else (spaces,
/// quotes, empty cells, text, a wrong cell count) returns false, and [`parse_row`]
/// reads the row with every rule and message; both parse numbers with the same
/// `fast-float2` grammar, so a row reads the same either way.
#[inline]
fn parse_plain_row(factors: &[f64], row: &mut [f64], record: &[u8]) -> bool {
    let mut rest = record;
    let last = factors.len().wrapping_sub(1);
    for (i, (dst, &factor)) in row.iter_mut().zip(factors).enumerate() {
        let Ok((value, used)) = fast_float2::parse_partial::<f64, _>(rest) else {
            return false;
        };
        *dst = value * factor;
        let Some(after) = rest.get(used..) else {
            return false;
        };
        rest = after;
        match rest.split_first() {
            Some((&b',', tail)) if i != last => rest = tail,
            None if i == last => return true,
            _ => return false,
        }
    }
    false
}

/// Parses one record into `row` and checks it. Errors carry line 0: the caller knows
/// the line only once the splitter lets go of the record.
fn parse_row<'c>(
    plan: &Plan,
    checked: &[usize],
    row: &mut [f64],
    checker: &mut Checker,
    n_fields: usize,
    first: &[u8],
    fields: impl Iterator<Item = &'c [u8]>,
) -> Result<(), RecordingError> {
    let path = &plan.path;
    let location = || Location::Line(0);
    let n_cols = plan.columns.len();
    if n_fields != n_cols {
        if first.trim_ascii_start().starts_with(b"#") {
            return Err(RecordingError::Csv {
                path: path.clone(),
                location: location(),
                message: "`#` lines are allowed only before the header; move it up or delete it"
                    .into(),
            });
        }
        return Err(RecordingError::FieldCount {
            path: path.clone(),
            location: location(),
            line_fields: n_fields,
            header_fields: n_cols,
        });
    }
    for (i, (field, dst)) in fields.zip(row.iter_mut()).enumerate() {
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
            // Loggers leave cells empty when a channel drops out; kept as NaN so that
            // the later stages see (and report) the gap.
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
    checker.check_row_columns(plan, checked, row, location)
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
    read_csv_sized(input, None, path, opts)
}

/// Reads a whole CSV recording of `input_size` bytes (a file's length, if known; see
/// [`CsvReader::input_size`]) and says what was skipped.
pub fn read_csv_sized<R: Read>(
    input: R,
    input_size: Option<u64>,
    path: &Path,
    opts: &ReadOptions,
) -> Result<(Recording, ReadReport), RecordingError> {
    let mut reader = CsvReader::new(input, path, opts)?;
    if let Some(n) = input_size {
        reader.input_size(n);
    }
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
