//! The binary capture format (`.pmrec`), for long high-rate recordings.
//!
//! All integers and values little-endian. Strings are a `u32` byte length and UTF-8.
//!
//! ```text
//! magic        8 bytes  "PMTEMPRC"
//! version      u32      1
//! header_len   u32      bytes of the header body
//! header body:
//!   block_rows u32      rows of a full block
//!   n_meta     u32,  n_meta × (key string, value string)
//!   n_cols     u32,  n_cols × column-name string
//! header_crc   u32      CRC32 of the header body
//! blocks, each:
//!   rows       u32      1..=block_rows
//!   first_row  u64      index of the block's first row in the file
//!   data       n_cols × rows f64, column after column
//!   crc        u32      CRC32 of rows, first_row and data
//! end marker:
//!   0 u32, total_rows u64, crc u32 of those 12 bytes
//! ```
//!
//! Column-chunked so that reading is a copy per column, and a block is the unit of
//! integrity: a truncated or damaged file names the block and the rows it held, and
//! everything before it can be salvaged. The end marker tells a finished file from one
//! whose writer died at a block boundary.

use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use pmtemp_tables::recording::Recording;

use crate::csv_io::channels_matching;
use crate::error::{Location, RecordingError};
use crate::schema::{Builder, Checker, Mode, Plan, ReadOptions, validate_for_writing};

pub const MAGIC: [u8; 8] = *b"PMTEMPRC";
pub const VERSION: u32 = 1;
/// Rows per block the writer uses unless told otherwise (one block of 12 channels is
/// about 6 MB).
pub const DEFAULT_BLOCK_ROWS: u32 = 65_536;

// Limits that keep a damaged header from asking for absurd allocations.
const MAX_HEADER_BYTES: u32 = 16 << 20;
const MAX_COLUMNS: u32 = 4096;
const MAX_BLOCK_BYTES: u64 = 1 << 30;

/// Largest buffer reserved ahead of a block's data (a default block of 12 channels is
/// 6 MB, so intact files still read a block with one allocation), and of a header.
const MAX_BLOCK_PREALLOC_BYTES: usize = 8 << 20;
const MAX_HEADER_PREALLOC_BYTES: usize = 64 << 10;

/// Reads up to `len` bytes into `buf` (replacing its content), reserving at most
/// `prealloc` bytes ahead; returns how many were read (short only at the end). The buffer
/// grows as data arrive, so a damaged length field costs memory in proportion to the
/// file, not to what it claims.
fn read_claimed<R: Read>(
    r: &mut R,
    buf: &mut Vec<u8>,
    len: usize,
    prealloc: usize,
) -> std::io::Result<usize> {
    buf.clear();
    buf.reserve(len.min(prealloc));
    r.take(len as u64).read_to_end(buf)
}

/// Reads up to `buf.len()` bytes; returns how many were read (short only at the end).
fn read_full<R: Read>(r: &mut R, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

struct HeaderCursor<'a> {
    bytes: &'a [u8],
    path: &'a Path,
}

impl HeaderCursor<'_> {
    fn corrupt(&self, message: impl Into<String>) -> RecordingError {
        RecordingError::CorruptHeader {
            path: self.path.to_path_buf(),
            message: message.into(),
        }
    }

    fn u32(&mut self, what: &str) -> Result<u32, RecordingError> {
        let Some((head, rest)) = self.bytes.split_first_chunk::<4>() else {
            return Err(self.corrupt(format!("it ends inside {what}")));
        };
        self.bytes = rest;
        Ok(u32::from_le_bytes(*head))
    }

    fn string(&mut self, what: &str) -> Result<String, RecordingError> {
        let len = self.u32(what)? as usize;
        if len > self.bytes.len() {
            return Err(self.corrupt(format!("{what} is longer than the header")));
        }
        let (s, rest) = self.bytes.split_at(len);
        self.bytes = rest;
        String::from_utf8(s.to_vec()).map_err(|_| self.corrupt(format!("{what} is not UTF-8")))
    }
}

/// Reads a binary recording block by block.
pub struct BinaryReader<R: Read> {
    input: R,
    plan: Plan,
    block_rows: u32,
    builder: Builder,
    checker: Checker,
    salvage: bool,
    /// Blocks and rows read so far.
    blocks: u64,
    rows: u64,
    buf: Vec<u8>,
    done: bool,
    /// With salvage: the problem reading stopped at.
    salvaged: Option<RecordingError>,
}

impl<R: Read> BinaryReader<R> {
    /// Reads and checks the header of `input`; `path` labels errors.
    pub fn new(mut input: R, path: &Path, opts: &ReadOptions) -> Result<Self, RecordingError> {
        let io = |e| RecordingError::io(path, "cannot read", e);
        let truncated_header = |expected: u64, found: u64| RecordingError::Truncated {
            path: path.to_path_buf(),
            part: "the header".into(),
            expected,
            found,
            first_bad_row: 0,
        };
        let mut fixed = [0u8; 16];
        let n = read_full(&mut input, &mut fixed).map_err(io)?;
        // A short file that starts like the magic is a truncated recording; anything
        // else is not a recording at all.
        let m = n.min(8);
        if fixed[..m] != MAGIC[..m] {
            return Err(RecordingError::BadMagic {
                path: path.to_path_buf(),
            });
        }
        if n < 16 {
            return Err(truncated_header(16, n as u64));
        }
        let version = u32::from_le_bytes([fixed[8], fixed[9], fixed[10], fixed[11]]);
        if version != VERSION {
            return Err(RecordingError::UnsupportedVersion {
                path: path.to_path_buf(),
                found: version,
                supported: VERSION,
            });
        }
        let header_len = u32::from_le_bytes([fixed[12], fixed[13], fixed[14], fixed[15]]);
        if header_len > MAX_HEADER_BYTES {
            return Err(RecordingError::CorruptHeader {
                path: path.to_path_buf(),
                message: format!("header length {header_len} bytes is implausible"),
            });
        }
        let want = header_len as usize + 4;
        let mut body = Vec::new();
        let n = read_claimed(&mut input, &mut body, want, MAX_HEADER_PREALLOC_BYTES).map_err(io)?;
        if n < want {
            return Err(truncated_header(want as u64, n as u64));
        }
        let (body, crc) = body.split_at(header_len as usize);
        let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
        if crc32fast::hash(body) != crc {
            return Err(RecordingError::CorruptHeader {
                path: path.to_path_buf(),
                message: "header CRC mismatch".into(),
            });
        }
        let mut cur = HeaderCursor { bytes: body, path };
        let block_rows = cur.u32("the block size")?;
        let n_meta = cur.u32("the metadata count")?;
        let mut metadata = Vec::new();
        for k in 0..n_meta {
            let key = cur.string(&format!("metadata key {k}"))?;
            let value = cur.string(&format!("metadata value {k}"))?;
            metadata.push((key, value));
        }
        let n_cols = cur.u32("the column count")?;
        if n_cols == 0 || n_cols > MAX_COLUMNS {
            return Err(cur.corrupt(format!("{n_cols} columns is implausible")));
        }
        let mut header = Vec::new();
        for k in 0..n_cols {
            header.push(cur.string(&format!("column name {k}"))?);
        }
        if !cur.bytes.is_empty() {
            return Err(cur.corrupt(format!("{} unexplained bytes at its end", cur.bytes.len())));
        }
        if block_rows == 0 || u64::from(block_rows) * u64::from(n_cols) * 8 > MAX_BLOCK_BYTES {
            return Err(cur.corrupt(format!(
                "block size {block_rows} rows × {n_cols} columns is implausible"
            )));
        }
        let plan = Plan::resolve(path, &header, &metadata, opts, Mode::Read)?;
        let builder = Builder::new(&plan);
        Ok(BinaryReader {
            input,
            plan,
            block_rows,
            builder,
            checker: Checker::default(),
            salvage: opts.salvage,
            blocks: 0,
            rows: 0,
            buf: Vec::new(),
            done: false,
            salvaged: None,
        })
    }

    pub fn metadata(&self) -> &[(String, String)] {
        &self.plan.metadata
    }

    /// Channel names of the recordings this reader hands out.
    pub fn channel_names(&self) -> Vec<String> {
        self.plan.output_names()
    }

    /// With [`ReadOptions::salvage`]: the truncation or damage that reading stopped at
    /// (everything handed out before it is intact). Tell the user.
    pub fn salvaged(&self) -> Option<&RecordingError> {
        self.salvaged.as_ref()
    }

    /// Rows read from the file so far.
    pub fn rows_read(&self) -> u64 {
        self.rows
    }

    /// Rows per full block of this file.
    pub fn block_rows(&self) -> u32 {
        self.block_rows
    }

    /// Reads the next block into the builder; `false` at the end marker.
    fn read_block(&mut self) -> Result<bool, RecordingError> {
        let path = &self.plan.path;
        let n_cols = self.plan.columns.len();
        let block = self.blocks;
        let io = |e| RecordingError::io(path, "cannot read", e);
        let mut head = [0u8; 12];
        let n = read_full(&mut self.input, &mut head).map_err(io)?;
        if n < 12 {
            return Err(RecordingError::Truncated {
                path: path.clone(),
                part: if n == 0 && block == 0 {
                    "the end marker (the file has no blocks and the writer did not finish)".into()
                } else if n == 0 {
                    format!(
                        "the end marker after block {} (the writer did not finish)",
                        block - 1
                    )
                } else if n >= 4 && head[..4] == [0; 4] {
                    "the end marker".into()
                } else if n >= 4 {
                    format!("the header of block {block}")
                } else {
                    format!("the header of block {block} or the end marker")
                },
                expected: 12,
                found: n as u64,
                first_bad_row: self.rows,
            });
        }
        let rows = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
        let mut first = [0u8; 8];
        first.copy_from_slice(&head[4..12]);
        let first_row = u64::from_le_bytes(first);
        if rows == 0 {
            let mut crc = [0u8; 4];
            let n = read_full(&mut self.input, &mut crc).map_err(io)?;
            if n < 4 {
                return Err(RecordingError::Truncated {
                    path: path.clone(),
                    part: "the end marker".into(),
                    expected: 4,
                    found: n as u64,
                    first_bad_row: self.rows,
                });
            }
            let corrupt = |message: String| RecordingError::CorruptBlock {
                path: path.clone(),
                block,
                rows: self.rows..self.rows,
                message,
            };
            if crc32fast::hash(&head) != u32::from_le_bytes(crc) {
                return Err(corrupt("the end marker fails its CRC".into()));
            }
            if first_row != self.rows {
                return Err(corrupt(format!(
                    "the end marker counts {first_row} rows but the blocks hold {}",
                    self.rows
                )));
            }
            let mut extra = [0u8; 1];
            if read_full(&mut self.input, &mut extra).map_err(io)? != 0 {
                return Err(corrupt("bytes follow the end marker".into()));
            }
            return Ok(false);
        }
        let expected_rows = self.rows..self.rows + u64::from(rows);
        if rows > self.block_rows {
            return Err(RecordingError::CorruptBlock {
                path: path.clone(),
                block,
                rows: self.rows..self.rows + u64::from(self.block_rows),
                message: format!(
                    "its header claims {rows} rows, more than the file's block size {}",
                    self.block_rows
                ),
            });
        }
        let data_len = rows as usize * n_cols * 8;
        let want = data_len + 4;
        let n = read_claimed(
            &mut self.input,
            &mut self.buf,
            want,
            MAX_BLOCK_PREALLOC_BYTES,
        )
        .map_err(io)?;
        if n < want {
            return Err(RecordingError::Truncated {
                path: path.clone(),
                part: format!(
                    "block {block} (rows {}..{})",
                    expected_rows.start, expected_rows.end
                ),
                expected: want as u64,
                found: n as u64,
                first_bad_row: self.rows,
            });
        }
        let (data, crc) = self.buf.split_at(data_len);
        let mut h = crc32fast::Hasher::new();
        h.update(&head);
        h.update(data);
        if h.finalize() != u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]) {
            return Err(RecordingError::CorruptBlock {
                path: path.clone(),
                block,
                rows: expected_rows,
                message: "CRC mismatch (the data were damaged on disk or in transfer)".into(),
            });
        }
        if first_row != self.rows {
            return Err(RecordingError::CorruptBlock {
                path: path.clone(),
                block,
                rows: expected_rows,
                message: format!(
                    "it says it starts at row {first_row} (blocks missing or out of order)"
                ),
            });
        }
        let rows_range = first_row..first_row + u64::from(rows);
        let before = self.builder.rows();
        for (c, col_bytes) in data.chunks_exact(rows as usize * 8).enumerate() {
            let (values, _) = col_bytes.as_chunks::<8>();
            let factor = self.plan.columns[c].factor;
            let dst = &mut self.builder.values[c];
            if factor == 1.0 {
                dst.extend(values.iter().map(|b| f64::from_le_bytes(*b)));
            } else {
                dst.extend(values.iter().map(|b| f64::from_le_bytes(*b) * factor));
            }
            let new = &dst[before..];
            let checked = self
                .checker
                .check_slice(&self.plan, c, new, |k| Location::Block {
                    block,
                    rows: rows_range.clone(),
                    row: first_row + k as u64,
                });
            if let Err(e) = checked {
                // Leave the builder as it was before this block, so salvage never hands
                // out part of a block.
                for v in &mut self.builder.values {
                    v.truncate(before);
                }
                return Err(e);
            }
        }
        self.blocks += 1;
        self.rows += u64::from(rows);
        Ok(true)
    }

    /// Reads whole blocks until at least `min_rows` rows are collected or the file ends;
    /// `None` at the end. Pass [`BinaryReader::block_rows`] to get one block at a time.
    pub fn next_chunk(&mut self, min_rows: usize) -> Result<Option<Recording>, RecordingError> {
        while !self.done && self.builder.rows() < min_rows.max(1) {
            match self.read_block() {
                Ok(true) => {}
                Ok(false) => self.done = true,
                Err(e) if self.salvage && salvageable(&e) => {
                    tracing::warn!(
                        "{e} — salvaging: keeping the {} intact rows before it",
                        self.rows
                    );
                    self.done = true;
                    self.salvaged = Some(e);
                }
                Err(e) => return Err(e),
            }
        }
        if self.done && self.builder.rows() == 0 {
            return Ok(None);
        }
        Ok(Some(self.builder.take(&self.plan)))
    }

    /// Reads everything left, reserving memory for `size_hint` rows first.
    fn read_rest(&mut self, size_hint: usize) -> Result<Recording, RecordingError> {
        self.builder.reserve(size_hint);
        Ok(match self.next_chunk(usize::MAX)? {
            Some(r) => r,
            None => self.builder.take(&self.plan),
        })
    }
}

fn salvageable(e: &RecordingError) -> bool {
    matches!(
        e,
        RecordingError::Truncated { .. } | RecordingError::CorruptBlock { .. }
    )
}

/// Reads a whole binary recording.
pub fn read_binary<R: Read>(
    input: R,
    path: &Path,
    opts: &ReadOptions,
) -> Result<Recording, RecordingError> {
    BinaryReader::new(input, path, opts)?.read_rest(0)
}

/// Reads a whole binary recording file, sizing memory from the file length.
pub fn read_binary_file(path: &Path, opts: &ReadOptions) -> Result<Recording, RecordingError> {
    let file = std::fs::File::open(path).map_err(|e| RecordingError::io(path, "cannot open", e))?;
    let len = file.metadata().map(|m| m.len()).unwrap_or(0);
    let mut r = BinaryReader::new(BufReader::with_capacity(1 << 20, file), path, opts)?;
    let hint = len / (8 * r.plan.columns.len() as u64).max(1);
    r.read_rest(usize::try_from(hint).unwrap_or(0))
}

/// Writes a binary recording; rows are buffered and written a block at a time.
///
/// Call [`BinaryWriter::finish`]: a writer dropped without it leaves a file without end
/// marker, which readers reject (or salvage).
pub struct BinaryWriter<W: Write> {
    out: BufWriter<W>,
    path: PathBuf,
    plan: Plan,
    checker: Checker,
    block_rows: usize,
    /// Column-major block being filled.
    block: Vec<Vec<f64>>,
    rows_written: u64,
    bytes: Vec<u8>,
}

impl<W: Write> BinaryWriter<W> {
    /// Writes the file header. `path` labels errors.
    pub fn new(
        output: W,
        path: &Path,
        metadata: &[(String, String)],
        columns: &[String],
        block_rows: u32,
    ) -> Result<Self, RecordingError> {
        validate_for_writing(path, metadata, columns)?;
        let plan = Plan::resolve(
            path,
            columns,
            metadata,
            &ReadOptions::default(),
            Mode::Write,
        )?;
        let invalid = |message: String| RecordingError::InvalidRecording {
            path: path.to_path_buf(),
            message,
        };
        if block_rows == 0
            || u64::from(block_rows) * columns.len() as u64 * 8 > MAX_BLOCK_BYTES
            || columns.len() > MAX_COLUMNS as usize
        {
            return Err(invalid(format!(
                "{block_rows} rows per block × {} columns is outside what readers accept",
                columns.len()
            )));
        }
        let mut body = Vec::new();
        let put_str = |body: &mut Vec<u8>, s: &str| {
            body.extend_from_slice(&(s.len() as u32).to_le_bytes());
            body.extend_from_slice(s.as_bytes());
        };
        body.extend_from_slice(&block_rows.to_le_bytes());
        body.extend_from_slice(&(metadata.len() as u32).to_le_bytes());
        for (k, v) in metadata {
            put_str(&mut body, k);
            put_str(&mut body, v);
        }
        body.extend_from_slice(&(columns.len() as u32).to_le_bytes());
        for c in columns {
            put_str(&mut body, c);
        }
        if body.len() > MAX_HEADER_BYTES as usize {
            return Err(invalid("metadata and column names exceed 16 MiB".into()));
        }
        let mut head = Vec::with_capacity(body.len() + 20);
        head.extend_from_slice(&MAGIC);
        head.extend_from_slice(&VERSION.to_le_bytes());
        head.extend_from_slice(&(body.len() as u32).to_le_bytes());
        head.extend_from_slice(&body);
        head.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
        let mut out = BufWriter::with_capacity(1 << 20, output);
        out.write_all(&head)
            .map_err(|e| RecordingError::io(path, "cannot write", e))?;
        Ok(BinaryWriter {
            out,
            path: path.to_path_buf(),
            block: vec![Vec::with_capacity(block_rows as usize); columns.len()],
            plan,
            checker: Checker::default(),
            block_rows: block_rows as usize,
            rows_written: 0,
            bytes: Vec::new(),
        })
    }

    fn rows_total(&self) -> u64 {
        self.rows_written + self.block[0].len() as u64
    }

    /// Buffers one row, values in the order of the columns given to [`BinaryWriter::new`].
    pub fn write_row(&mut self, values: &[f64]) -> Result<(), RecordingError> {
        let row = self.rows_total();
        if values.len() != self.block.len() {
            return Err(RecordingError::InvalidRecording {
                path: self.path.clone(),
                message: format!(
                    "row {row} has {} values for {} columns",
                    values.len(),
                    self.block.len()
                ),
            });
        }
        for (i, &v) in values.iter().enumerate() {
            self.checker
                .check(&self.plan, i, v, || Location::Row(row))?;
        }
        for (col, &v) in self.block.iter_mut().zip(values) {
            col.push(v);
        }
        if self.block[0].len() == self.block_rows {
            self.flush_block()?;
        }
        Ok(())
    }

    /// Buffers every row of `rec`, whose channels must be the writer's columns.
    pub fn write_recording(&mut self, rec: &Recording) -> Result<(), RecordingError> {
        let channels = channels_matching(&self.path, &self.plan, rec)?;
        let mut start = 0;
        while start < rec.len() {
            let room = self.block_rows - self.block[0].len();
            let end = rec.len().min(start + room);
            let first = self.rows_total();
            for (c, ch) in channels.iter().enumerate() {
                self.checker
                    .check_slice(&self.plan, c, &ch[start..end], |k| {
                        Location::Row(first + k as u64)
                    })?;
            }
            for (col, ch) in self.block.iter_mut().zip(&channels) {
                col.extend_from_slice(&ch[start..end]);
            }
            if self.block[0].len() == self.block_rows {
                self.flush_block()?;
            }
            start = end;
        }
        Ok(())
    }

    /// Writes the rows buffered so far as a (possibly short) block and flushes it to the
    /// output, so that a logger that dies later loses nothing written before.
    pub fn flush_block(&mut self) -> Result<(), RecordingError> {
        let rows = self.block[0].len();
        if rows == 0 {
            return Ok(());
        }
        self.bytes.clear();
        self.bytes.extend_from_slice(&(rows as u32).to_le_bytes());
        self.bytes
            .extend_from_slice(&self.rows_written.to_le_bytes());
        for col in &mut self.block {
            for v in col.iter() {
                self.bytes.extend_from_slice(&v.to_le_bytes());
            }
            col.clear();
        }
        let crc = crc32fast::hash(&self.bytes);
        self.bytes.extend_from_slice(&crc.to_le_bytes());
        let io = |e| RecordingError::io(&self.path, "cannot write", e);
        self.out.write_all(&self.bytes).map_err(io)?;
        self.out.flush().map_err(io)?;
        self.rows_written += rows as u64;
        Ok(())
    }

    /// Writes the last block and the end marker; returns the output.
    pub fn finish(mut self) -> Result<W, RecordingError> {
        self.flush_block()?;
        let mut end = [0u8; 16];
        end[4..12].copy_from_slice(&self.rows_written.to_le_bytes());
        let crc = crc32fast::hash(&end[..12]);
        end[12..].copy_from_slice(&crc.to_le_bytes());
        let path = self.path;
        self.out
            .write_all(&end)
            .map_err(|e| RecordingError::io(&path, "cannot write", e))?;
        self.out
            .into_inner()
            .map_err(|e| RecordingError::io(&path, "cannot write", e.into_error()))
    }
}

/// Writes a whole recording in the binary format.
pub fn write_binary<W: Write>(
    output: W,
    path: &Path,
    rec: &Recording,
    block_rows: u32,
) -> Result<W, RecordingError> {
    let columns: Vec<String> = rec
        .channels()
        .into_iter()
        .map(|(n, _)| n.to_string())
        .collect();
    let mut w = BinaryWriter::new(output, path, &rec.metadata, &columns, block_rows)?;
    w.write_recording(rec)?;
    w.finish()
}
