//! Shared pieces of the fuzz targets: input shapes that get past checksums, so that the
//! fuzzer spends its time in the decoders and validators behind them rather than on
//! CRC mismatches, and the reader option sets every input is tried with.

use pmtemp_recording::{ColumnMap, ReadOptions};

/// Table file magic and version (`pmtemp_tables::file`), repeated so that an input can be
/// wrapped into a well-formed envelope.
const TABLE_MAGIC: [u8; 8] = *b"PMTEMPT\0";
const TABLE_VERSION: u32 = 1;

/// Builds a table file whose envelope (magic, version, lengths, CRC) is correct around
/// content taken from `data`: the first two bytes (little-endian) give the header length,
/// the rest is split into header and payload there. `table_payload_input` is the inverse.
pub fn table_envelope(data: &[u8]) -> Vec<u8> {
    let (h, rest) = match data {
        [a, b, rest @ ..] => (usize::from(u16::from_le_bytes([*a, *b])), rest),
        _ => (0, data),
    };
    let h = h.min(rest.len());
    let (header, payload) = rest.split_at(h);
    let mut out = Vec::with_capacity(24 + rest.len());
    out.extend_from_slice(&TABLE_MAGIC);
    out.extend_from_slice(&TABLE_VERSION.to_le_bytes());
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(payload);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// The `table_payload` input for a real table file (for seeding the corpus).
pub fn table_payload_input(file: &[u8]) -> Option<Vec<u8>> {
    let u32_at = |at: usize| -> Option<usize> {
        Some(u32::from_le_bytes(file.get(at..at + 4)?.try_into().ok()?) as usize)
    };
    let h = u32_at(12)?;
    let p = u32_at(16)?;
    let body = file.get(20..20 + h + p)?;
    let mut out = Vec::with_capacity(2 + body.len());
    out.extend_from_slice(&u16::try_from(h).ok()?.to_le_bytes());
    out.extend_from_slice(body);
    Some(out)
}

fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
}

fn put_u32(bytes: &mut [u8], at: usize, v: u32) {
    if let Some(dst) = bytes.get_mut(at..at + 4) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
}

/// Number of columns a `.pmrec` header body declares, following the layout of
/// `pmtemp_recording::binary` (block_rows, metadata pairs, column names).
fn pmrec_columns(body: &[u8]) -> Option<usize> {
    let mut at = 4; // block_rows
    let n_meta = u32_at(body, at)? as usize;
    at += 4;
    for _ in 0..n_meta.min(1 << 16) * 2 {
        let len = u32_at(body, at)? as usize;
        at = at.checked_add(4 + len)?;
    }
    let n_cols = u32_at(body, at)? as usize;
    Some(n_cols)
}

/// Rewrites every CRC of a `.pmrec` file (header, each block, end marker) to match its
/// content, as far as the structure can be followed. Lengths and counts are left as the
/// fuzzer made them: the reader must still cope with them.
pub fn fix_pmrec_crcs(data: &mut [u8]) {
    let Some(header_len) = u32_at(data, 12) else {
        return;
    };
    let header_len = header_len as usize;
    let body_end = 16usize.saturating_add(header_len);
    let Some(body) = data.get(16..body_end) else {
        return;
    };
    let crc = crc32fast::hash(body);
    let n_cols = pmrec_columns(body);
    put_u32(data, body_end, crc);
    let Some(n_cols) = n_cols else {
        return;
    };
    let mut at = body_end + 4;
    while let Some(rows) = u32_at(data, at) {
        if rows == 0 {
            if let Some(marker) = data.get(at..at + 12) {
                let crc = crc32fast::hash(marker);
                put_u32(data, at + 12, crc);
            }
            return;
        }
        let Some(data_len) = (rows as usize)
            .checked_mul(n_cols)
            .and_then(|n| n.checked_mul(8))
        else {
            return;
        };
        let end = at + 12 + data_len;
        let Some(block) = data.get(at..end) else {
            return;
        };
        let crc = crc32fast::hash(block);
        put_u32(data, end, crc);
        at = end + 4;
    }
}

/// Option sets every recording input is read with: the defaults, and the ones that
/// switch on the other code paths (pole pairs for `speed_rpm`, a sample period for files
/// without `t_s`, a scaling column map, salvage of damaged binary files).
pub fn read_option_sets() -> Vec<ReadOptions> {
    let map = ColumnMap::parse(&["vq_ref_v=u_q*1.2247,omega_e_rad_s=w"]).unwrap_or_default();
    vec![
        ReadOptions::default(),
        ReadOptions {
            pole_pairs: Some(4),
            salvage: true,
            ..ReadOptions::default()
        },
        ReadOptions {
            column_map: map,
            sample_period_s: Some(0.5),
            pole_pairs: Some(3),
            salvage: true,
            // Bad values kept and bad rows skipped: the paths `estimate` and
            // `--skip-bad-rows` take.
            allow_bad_values: true,
            skip_bad_rows: true,
        },
    ]
}
