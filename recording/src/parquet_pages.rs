//! A walk over a Parquet file's page headers before any page is decoded, so that a
//! damaged header cannot make the reader allocate what the file cannot hold.
//!
//! The parquet crate allocates a page's declared `uncompressed_page_size` (up to 2 GiB)
//! before it decompresses, and checks only that the size is not negative. The mutation
//! proptests found a file (8 bytes inserted into a 39 KB fixture) that made it allocate
//! 2 147 483 642 bytes. Snappy, the one codec this build reads, cannot expand a page
//! more than 64 / 3 ≈ 21.3 times (its longest copy: 64 bytes from a 3-byte element), so
//! a Snappy page that claims more than [`SNAPPY_MAX_EXPANSION`] times its stored size
//! is damaged; uncompressed pages are used as stored and never allocate by that size.
//!
//! The headers are Thrift compact-protocol structs. The parquet crate keeps its decoder
//! private, and the `thrift` crate allocates every string it skips at its declared
//! length (the same flaw again), so this module reads the few fields it needs straight
//! from the bytes and skips the rest without allocating.

use parquet::basic::Compression;
use parquet::file::metadata::ParquetMetaData;
use parquet::file::reader::ChunkReader;

/// Snappy's largest expansion, rounded up: a copy element of 3 bytes yields 64.
pub const SNAPPY_MAX_EXPANSION: u64 = 22;

/// Header bytes fetched per try; a header with long statistics is fetched again whole.
const HEADER_WINDOW: usize = 256;

/// Nesting deeper than any Parquet page header (which nests three structs) is damage.
const MAX_DEPTH: u32 = 16;

/// Checks every page header of every column chunk: each must parse, fit its chunk, and
/// claim no more than its codec can expand to. The error names the row group, the
/// column and the byte offset.
pub fn check_page_sizes<R: ChunkReader>(
    input: &R,
    metadata: &ParquetMetaData,
) -> Result<(), String> {
    for (g, group) in metadata.row_groups().iter().enumerate() {
        for column in group.columns() {
            let name = column.column_path().string();
            let at = |offset: u64, what: String| {
                format!("row group {g}, column `{name}`, page at byte {offset}: {what}")
            };
            let start = column
                .dictionary_page_offset()
                .unwrap_or(column.data_page_offset());
            let (Ok(mut offset), Ok(mut remaining)) = (
                u64::try_from(start),
                u64::try_from(column.compressed_size()),
            ) else {
                return Err(format!(
                    "row group {g}, column `{name}`: negative offset or size in the footer"
                ));
            };
            let expands = match column.compression() {
                Compression::UNCOMPRESSED => false,
                Compression::SNAPPY => true,
                // Codecs this build lacks: the decoder refuses them before any page.
                _ => continue,
            };
            while remaining > 0 {
                let header = read_header(input, offset, remaining).map_err(|e| at(offset, e))?;
                let stored = header.compressed_bytes;
                if header.len + stored > remaining {
                    return Err(at(
                        offset,
                        format!(
                            "{stored} bytes claimed, {} left in the column chunk",
                            remaining.saturating_sub(header.len)
                        ),
                    ));
                }
                if expands && header.uncompressed_bytes > SNAPPY_MAX_EXPANSION * stored {
                    return Err(at(
                        offset,
                        format!(
                            "{} bytes claimed after Snappy decompression of {stored}, more \
                             than Snappy can expand to",
                            header.uncompressed_bytes
                        ),
                    ));
                }
                offset += header.len + stored;
                remaining -= header.len + stored;
            }
        }
    }
    Ok(())
}

/// What the walk needs of one page header.
#[derive(Debug, PartialEq)]
struct PageHeader {
    /// Bytes of the header itself.
    len: u64,
    uncompressed_bytes: u64,
    compressed_bytes: u64,
}

fn read_header<R: ChunkReader>(
    input: &R,
    offset: u64,
    remaining: u64,
) -> Result<PageHeader, String> {
    let whole = usize::try_from(remaining).unwrap_or(usize::MAX);
    let mut window = HEADER_WINDOW.min(whole);
    loop {
        let bytes = input
            .get_bytes(offset, window)
            .map_err(|e| format!("cannot read the page header ({e})"))?;
        match parse_header(&bytes) {
            Err(Parse::Short) if window < whole => window = whole.min(window * 16),
            Err(Parse::Short) => return Err("page header runs past its column chunk".into()),
            Err(Parse::Bad(e)) => return Err(format!("damaged page header ({e})")),
            Ok(h) => return Ok(h),
        }
    }
}

#[derive(Debug, PartialEq)]
enum Parse {
    /// The bytes ended inside the header.
    Short,
    Bad(&'static str),
}

/// The page header at the start of `bytes` (fields 2 and 3 of Parquet's `PageHeader`).
fn parse_header(bytes: &[u8]) -> Result<PageHeader, Parse> {
    let mut r = Compact { bytes, at: 0 };
    let (mut uncompressed, mut compressed) = (None, None);
    r.read_struct(0, &mut |r, id, kind| match (id, kind) {
        (2, I32) => {
            uncompressed = Some(r.i32()?);
            Ok(())
        }
        (3, I32) => {
            compressed = Some(r.i32()?);
            Ok(())
        }
        _ => r.skip(kind, 1),
    })?;
    let size = |v: Option<i32>, missing| {
        v.ok_or(Parse::Bad(missing))
            .and_then(|v| u64::try_from(v).map_err(|_| Parse::Bad("negative page size")))
    };
    Ok(PageHeader {
        len: r.at as u64,
        uncompressed_bytes: size(uncompressed, "no uncompressed_page_size")?,
        compressed_bytes: size(compressed, "no compressed_page_size")?,
    })
}

// Thrift compact-protocol type codes.
const BOOL_TRUE: u8 = 1;
const BOOL_FALSE: u8 = 2;
const BYTE: u8 = 3;
const I16: u8 = 4;
const I32: u8 = 5;
const I64: u8 = 6;
const DOUBLE: u8 = 7;
const BINARY: u8 = 8;
const LIST: u8 = 9;
const SET: u8 = 10;
const MAP: u8 = 11;
const STRUCT: u8 = 12;
const UUID: u8 = 13;

/// A cursor over Thrift compact-protocol bytes that never allocates.
struct Compact<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Compact<'_> {
    fn byte(&mut self) -> Result<u8, Parse> {
        let b = *self.bytes.get(self.at).ok_or(Parse::Short)?;
        self.at += 1;
        Ok(b)
    }

    fn advance(&mut self, n: u64) -> Result<(), Parse> {
        let left = (self.bytes.len() - self.at) as u64;
        if n > left {
            return Err(Parse::Short);
        }
        self.at += n as usize;
        Ok(())
    }

    fn varint(&mut self) -> Result<u64, Parse> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.byte()?;
            value |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(Parse::Bad("varint longer than 10 bytes"))
    }

    fn i32(&mut self) -> Result<i32, Parse> {
        let v = self.varint()?;
        let v = ((v >> 1) as i64) ^ -((v & 1) as i64);
        i32::try_from(v).map_err(|_| Parse::Bad("i32 out of range"))
    }

    /// Calls `field(self, id, kind)` for each field until the stop byte; `field` must
    /// consume the value (booleans carry theirs in `kind`).
    fn read_struct(
        &mut self,
        depth: u32,
        field: &mut dyn FnMut(&mut Self, i16, u8) -> Result<(), Parse>,
    ) -> Result<(), Parse> {
        if depth > MAX_DEPTH {
            return Err(Parse::Bad("structs nested too deep"));
        }
        let mut id = 0i16;
        loop {
            let head = self.byte()?;
            if head == 0 {
                return Ok(());
            }
            let delta = head >> 4;
            id = if delta == 0 {
                i16::try_from(self.i32()?).map_err(|_| Parse::Bad("field id out of range"))?
            } else {
                id.checked_add(i16::from(delta))
                    .ok_or(Parse::Bad("field id out of range"))?
            };
            field(self, id, head & 0x0f)?;
        }
    }

    fn skip(&mut self, kind: u8, depth: u32) -> Result<(), Parse> {
        if depth > MAX_DEPTH {
            return Err(Parse::Bad("values nested too deep"));
        }
        match kind {
            BOOL_TRUE | BOOL_FALSE => Ok(()),
            BYTE => self.advance(1),
            I16 | I32 | I64 => self.varint().map(drop),
            DOUBLE => self.advance(8),
            UUID => self.advance(16),
            BINARY => {
                let n = self.varint()?;
                self.advance(n)
            }
            LIST | SET => {
                let head = self.byte()?;
                let n = match head >> 4 {
                    15 => self.varint()?,
                    n => u64::from(n),
                };
                self.skip_elements(n, head & 0x0f, depth)
            }
            MAP => {
                let n = self.varint()?;
                if n == 0 {
                    return Ok(());
                }
                let kinds = self.byte()?;
                for _ in 0..n {
                    self.skip_element(kinds >> 4, depth)?;
                    self.skip_element(kinds & 0x0f, depth)?;
                }
                Ok(())
            }
            STRUCT => self.read_struct(depth + 1, &mut |r, _, kind| r.skip(kind, depth + 1)),
            _ => Err(Parse::Bad("unknown Thrift type")),
        }
    }

    fn skip_elements(&mut self, n: u64, kind: u8, depth: u32) -> Result<(), Parse> {
        for _ in 0..n {
            self.skip_element(kind, depth)?;
        }
        Ok(())
    }

    /// In lists, sets and maps a boolean takes a byte of its own.
    fn skip_element(&mut self, kind: u8, depth: u32) -> Result<(), Parse> {
        match kind {
            BOOL_TRUE | BOOL_FALSE => self.advance(1),
            _ => self.skip(kind, depth + 1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zigzag(v: i32) -> Vec<u8> {
        let mut u = ((v << 1) ^ (v >> 31)) as u32 as u64;
        let mut out = Vec::new();
        loop {
            let b = (u & 0x7f) as u8;
            u >>= 7;
            if u == 0 {
                out.push(b);
                return out;
            }
            out.push(b | 0x80);
        }
    }

    /// A data page header as writers lay it out: type, sizes, then a nested
    /// DataPageHeader with statistics (two binaries) and a trailing boolean field.
    fn header(uncompressed: i32, compressed: i32) -> Vec<u8> {
        let mut h = vec![0x15];
        h.extend(zigzag(0));
        h.push(0x15);
        h.extend(zigzag(uncompressed));
        h.push(0x15);
        h.extend(zigzag(compressed));
        h.push(0x2c); // field 5, struct
        h.push(0x15);
        h.extend(zigzag(100));
        h.push(0x5c); // field 6 of DataPageHeader: statistics
        h.extend([0x18, 8]);
        h.extend([0u8; 8]);
        h.extend([0x18, 8]);
        h.extend([1u8; 8]);
        h.push(0x11); // a boolean true, no payload
        h.push(0);
        h.push(0);
        h.push(0);
        h
    }

    #[test]
    fn a_header_gives_its_sizes_and_length() {
        let h = header(65_536, 1_000);
        let parsed = parse_header(&h).unwrap();
        assert_eq!(
            parsed,
            PageHeader {
                len: h.len() as u64,
                uncompressed_bytes: 65_536,
                compressed_bytes: 1_000
            }
        );
    }

    #[test]
    fn a_cut_header_is_short_and_a_negative_size_is_bad() {
        let h = header(65_536, 1_000);
        for end in 0..h.len() {
            assert_eq!(parse_header(&h[..end]), Err(Parse::Short), "cut at {end}");
        }
        assert_eq!(
            parse_header(&header(-5, 10)),
            Err(Parse::Bad("negative page size"))
        );
    }

    #[test]
    fn a_huge_string_length_is_short_input_not_an_allocation() {
        let mut h = vec![0x18];
        h.extend([0xff, 0xff, 0xff, 0xff, 0x07]);
        assert_eq!(parse_header(&h), Err(Parse::Short));
    }

    #[test]
    fn deep_nesting_is_refused() {
        let h = vec![0x1c; 64];
        assert_eq!(parse_header(&h), Err(Parse::Bad("structs nested too deep")));
    }
}
