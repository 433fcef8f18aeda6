//! The CSV reader as it was before the `csv` crate (commit e677d28), kept only here as
//! the baseline of the `csv_read` bench: its line splitter and `str::parse`, with the
//! same per-value checks (required columns finite, `t_s` increasing) and columnar
//! collection. Header resolution (once per file) is reduced to what the rows need.

use std::io::{BufRead, BufReader, Read};

const REQUIRED: [&str; 7] = [
    "t_s",
    "id_a",
    "iq_a",
    "vd_ref_v",
    "vq_ref_v",
    "omega_e_rad_s",
    "speed_rpm",
];

/// Columns of `input` by header name, or the first error as text.
pub fn read(input: impl Read) -> Result<Vec<(String, Vec<f64>)>, String> {
    let mut input = BufReader::with_capacity(1 << 16, input);
    let mut raw = Vec::new();
    let mut line_no = 0u64;
    let header = loop {
        raw.clear();
        if input
            .read_until(b'\n', &mut raw)
            .map_err(|e| e.to_string())?
            == 0
        {
            return Err("no header".into());
        }
        line_no += 1;
        let text = std::str::from_utf8(&raw).map_err(|e| e.to_string())?;
        let t = text.trim_start_matches('\u{feff}').trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        break t.to_string();
    };
    let (mut cells, mut scratch) = (Vec::new(), Vec::new());
    split_cells(header.as_bytes(), &mut cells, &mut scratch)?;
    let names: Vec<String> = cells
        .iter()
        .map(|c| String::from_utf8_lossy(cell(header.as_bytes(), &scratch, c)).into_owned())
        .collect();
    let required: Vec<bool> = names
        .iter()
        .map(|n| REQUIRED.contains(&n.as_str()))
        .collect();
    let time = names.iter().position(|n| n == "t_s");
    let mut values: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let mut last_t = f64::NEG_INFINITY;
    loop {
        raw.clear();
        if input
            .read_until(b'\n', &mut raw)
            .map_err(|e| e.to_string())?
            == 0
        {
            break;
        }
        line_no += 1;
        let mut line = &raw[..];
        while let [rest @ .., b'\n' | b'\r'] = line {
            line = rest;
        }
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        split_cells(line, &mut cells, &mut scratch).map_err(|m| format!("line {line_no}: {m}"))?;
        if cells.len() != names.len() {
            return Err(format!("line {line_no}: field count"));
        }
        for (i, r) in cells.iter().enumerate() {
            let text = cell(line, &scratch, r);
            let v = if text.is_empty() {
                if required[i] {
                    return Err(format!("line {line_no}: empty"));
                }
                f64::NAN
            } else {
                std::str::from_utf8(text)
                    .ok()
                    .and_then(|t| t.parse::<f64>().ok())
                    .ok_or_else(|| format!("line {line_no}: not a number"))?
            };
            if required[i] && !v.is_finite() {
                return Err(format!("line {line_no}: not finite"));
            }
            if time == Some(i) {
                if v <= last_t {
                    return Err(format!("line {line_no}: time"));
                }
                last_t = v;
            }
            values[i].push(v);
        }
    }
    Ok(names.into_iter().zip(values).collect())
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
