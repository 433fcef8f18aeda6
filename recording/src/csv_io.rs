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

use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use pmtemp_tables::recording::Recording;

use crate::error::{Location, RecordingError};
use crate::schema::{Builder, Checker, Mode, Plan, ReadOptions, validate_for_writing};

/// Reads a CSV recording chunk by chunk.
///
/// Its own line reader rather than a general CSV parser, so that every error can name
/// the exact file line (blank lines included). Cells may be quoted (`"1.5"`, with `""`
/// for a quote); a quoted cell cannot span lines.
pub struct CsvReader<R: Read> {
    plan: Plan,
    input: BufReader<R>,
    /// Lines read so far (the 1-based number of the last line read).
    line_no: u64,
    builder: Builder,
    checker: Checker,
    raw: Vec<u8>,
    cells: Vec<Cell>,
    unquoted: Vec<u8>,
    done: bool,
}

fn parse_metadata_line(text: &str) -> (String, String) {
    match text.split_once('=') {
        Some((k, v)) => (k.trim().to_string(), v.trim().to_string()),
        None => (String::new(), text.trim().to_string()),
    }
}

/// A cell of a line: a range of the line itself, or (for a quoted cell, after
/// unquoting) of the scratch buffer.
#[derive(Debug, Clone)]
struct Cell {
    unquoted: bool,
    range: std::ops::Range<usize>,
}

const UNCLOSED_QUOTE: &str = "a quoted cell is not closed on its line (cells cannot span lines)";

fn trim_range(bytes: &[u8], mut a: usize, mut b: usize) -> std::ops::Range<usize> {
    while a < b && bytes[a].is_ascii_whitespace() {
        a += 1;
    }
    while b > a && bytes[b - 1].is_ascii_whitespace() {
        b -= 1;
    }
    a..b
}

/// Splits `line` (without its line break) into trimmed cells at commas outside quotes;
/// quoted cells are unquoted into `scratch`.
fn split_cells(
    line: &[u8],
    cells: &mut Vec<Cell>,
    scratch: &mut Vec<u8>,
) -> Result<(), &'static str> {
    cells.clear();
    scratch.clear();
    let mut i = 0;
    loop {
        let start = i;
        while i < line.len() && line[i].is_ascii_whitespace() {
            i += 1;
        }
        if line.get(i) == Some(&b'"') {
            i += 1;
            let from = scratch.len();
            loop {
                match line.get(i) {
                    None => return Err(UNCLOSED_QUOTE),
                    Some(b'"') if line.get(i + 1) == Some(&b'"') => {
                        scratch.push(b'"');
                        i += 2;
                    }
                    Some(b'"') => {
                        i += 1;
                        break;
                    }
                    Some(&c) => {
                        scratch.push(c);
                        i += 1;
                    }
                }
            }
            while i < line.len() && line[i].is_ascii_whitespace() {
                i += 1;
            }
            if i < line.len() && line[i] != b',' {
                return Err("text follows a quoted cell before the next comma");
            }
            let to = scratch.len();
            cells.push(Cell {
                unquoted: true,
                range: trim_range(scratch, from, to),
            });
        } else {
            while i < line.len() && line[i] != b',' {
                i += 1;
            }
            cells.push(Cell {
                unquoted: false,
                range: trim_range(line, start, i),
            });
        }
        if i >= line.len() {
            return Ok(());
        }
        i += 1; // the comma
    }
}

fn cell<'a>(line: &'a [u8], scratch: &'a [u8], c: &Cell) -> &'a [u8] {
    if c.unquoted {
        &scratch[c.range.clone()]
    } else {
        &line[c.range.clone()]
    }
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
        let (mut cells, mut scratch) = (Vec::new(), Vec::new());
        let line = header_text.as_bytes();
        split_cells(line, &mut cells, &mut scratch).map_err(|m| RecordingError::Csv {
            path: path.to_path_buf(),
            location: Location::Line(line_no),
            message: m.to_string(),
        })?;
        let header: Vec<String> = cells
            .iter()
            .map(|r| String::from_utf8_lossy(cell(line, &scratch, r)).into_owned())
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
        Ok(CsvReader {
            plan,
            input,
            line_no,
            builder,
            checker: Checker::default(),
            raw,
            cells,
            unquoted: scratch,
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

    /// Reads up to `max_rows` rows; `None` at the end of the file.
    pub fn next_chunk(&mut self, max_rows: usize) -> Result<Option<Recording>, RecordingError> {
        if self.done {
            return Ok(None);
        }
        let plan = &self.plan;
        let path = &plan.path;
        let n_cols = plan.columns.len();
        while self.builder.rows() < max_rows {
            self.raw.clear();
            let n = self
                .input
                .read_until(b'\n', &mut self.raw)
                .map_err(|e| RecordingError::io(path, "cannot read", e))?;
            if n == 0 {
                self.done = true;
                break;
            }
            self.line_no += 1;
            let line_no = self.line_no;
            let location = || Location::Line(line_no);
            let mut line = &self.raw[..];
            while let [rest @ .., b'\n' | b'\r'] = line {
                line = rest;
            }
            if line.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            split_cells(line, &mut self.cells, &mut self.unquoted).map_err(|m| {
                RecordingError::Csv {
                    path: path.clone(),
                    location: location(),
                    message: m.to_string(),
                }
            })?;
            if self.cells.len() != n_cols {
                if line.trim_ascii_start().starts_with(b"#") {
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
                    line_fields: self.cells.len(),
                    header_fields: n_cols,
                });
            }
            for (i, r) in self.cells.iter().enumerate() {
                let text = cell(line, &self.unquoted, r);
                let col = &plan.columns[i];
                let v = if text.is_empty() {
                    if col.required {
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
                    parse_f64(text).ok_or_else(|| RecordingError::BadNumber {
                        path: path.clone(),
                        location: location(),
                        column: col.label(),
                        text: String::from_utf8_lossy(text).into_owned(),
                    })? * col.factor
                };
                self.checker.check(plan, i, v, location)?;
                self.builder.values[i].push(v);
            }
        }
        if self.done && self.builder.rows() == 0 {
            return Ok(None);
        }
        Ok(Some(self.builder.take(&self.plan)))
    }
}

fn parse_f64(cell: &[u8]) -> Option<f64> {
    std::str::from_utf8(cell).ok()?.parse().ok()
}

/// Reads a whole CSV recording.
pub fn read_csv<R: Read>(
    input: R,
    path: &Path,
    opts: &ReadOptions,
) -> Result<Recording, RecordingError> {
    let mut reader = CsvReader::new(input, path, opts)?;
    Ok(match reader.next_chunk(usize::MAX)? {
        Some(r) => r,
        // A header without rows is a valid, empty recording.
        None => reader.builder.take(&reader.plan),
    })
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
