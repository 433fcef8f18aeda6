//! The recording readers never panic on bad bytes: arbitrary input, damaged real files
//! (with and without their CRCs repaired, so that damage reaches the decoders behind
//! them) and text that looks almost like CSV, read with every option set. Runs in CI;
//! the cargo-fuzz targets in `fuzz/` search the same space for longer, and what they
//! find is pinned below as a regression case.

use std::path::Path;

use pmtemp_recording::binary::{read_binary, write_binary};
use pmtemp_recording::csv_io::read_csv;
use pmtemp_recording::{ColumnMap, ReadOptions};
use proptest::prelude::*;

#[path = "common/largest_allocation.rs"]
mod largest_allocation;

/// The allocation tests take turns (the record is global); the proptests running beside
/// them allocate only small buffers.
static ALLOCATION_TESTS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The option sets of the fuzz targets (`fuzz/src/lib.rs`).
fn option_sets() -> Vec<ReadOptions> {
    let map = ColumnMap::parse(&["vq_ref_v=u_q*1.2247,omega_e_rad_s=w"]).unwrap();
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

/// Reads `bytes` both ways with every option set; what is accepted must be consistent.
fn read_everything(bytes: &[u8]) {
    for opts in option_sets() {
        if let Ok(rec) = read_csv(bytes, Path::new("fuzz.csv"), &opts) {
            assert!(rec.check_lengths().is_ok());
        }
        if let Ok(rec) = read_binary(bytes, Path::new("fuzz.pmrec"), &opts) {
            assert!(rec.check_lengths().is_ok());
        }
    }
}

const CSV: &str = "# pole_pairs=4\n# source=bench 3\n\
t_s,id_a,iq_a,vd_ref_v,vq_ref_v,speed_rpm,t_magnet_c,extra\n\
0,-100,160,-60,75,3000,60,1\n\
0.0001,-100,160,-60,75,3000,,2\n\
0.0002,-99,161,-61,74,3001,NaN,3\n\
0.0003,-98,162,-62,73,3002,60.2,4\n";

fn pmrec_bytes(block_rows: u32) -> Vec<u8> {
    let rec = read_csv(
        CSV.as_bytes(),
        Path::new("seed.csv"),
        &ReadOptions::default(),
    )
    .unwrap();
    write_binary(Vec::new(), Path::new("seed.pmrec"), &rec, block_rows).unwrap()
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn put_u32(b: &mut [u8], at: usize, v: u32) {
    if let Some(dst) = b.get_mut(at..at + 4) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
}

/// Rewrites every CRC of a `.pmrec` file to match its (damaged) content, as far as the
/// structure can be followed (the same repair as the `recording_pmrec_crc` fuzz target).
fn fix_pmrec_crcs(b: &mut [u8]) {
    let Some(h) = u32_at(b, 12) else { return };
    let body_end = 16usize.saturating_add(h as usize);
    let Some(body) = b.get(16..body_end) else {
        return;
    };
    let crc = crc32fast::hash(body);
    let cols = {
        let mut at = 4;
        let mut cols = None;
        if let Some(n_meta) = u32_at(body, at) {
            at += 4;
            let mut ok = true;
            for _ in 0..(n_meta as usize).min(1 << 16) * 2 {
                match u32_at(body, at) {
                    Some(len) => at = at.saturating_add(4 + len as usize),
                    None => {
                        ok = false;
                        break;
                    }
                }
            }
            if ok {
                cols = u32_at(body, at).map(|n| n as usize);
            }
        }
        cols
    };
    put_u32(b, body_end, crc);
    let Some(cols) = cols else { return };
    let mut at = body_end + 4;
    while let Some(rows) = u32_at(b, at) {
        if rows == 0 {
            if let Some(m) = b.get(at..at + 12) {
                let crc = crc32fast::hash(m);
                put_u32(b, at + 12, crc);
            }
            return;
        }
        let Some(len) = (rows as usize)
            .checked_mul(cols)
            .and_then(|n| n.checked_mul(8))
        else {
            return;
        };
        let end = at + 12 + len;
        let Some(block) = b.get(at..end) else { return };
        let crc = crc32fast::hash(block);
        put_u32(b, end, crc);
        at = end + 4;
    }
}

/// Byte-level damage: (position, new byte) overwrites, a cut, an insertion.
#[derive(Debug, Clone)]
struct Damage {
    overwrites: Vec<(usize, u8)>,
    cut: Option<usize>,
    insert: Option<(usize, Vec<u8>)>,
}

fn damage() -> impl Strategy<Value = Damage> {
    (
        prop::collection::vec((any::<usize>(), any::<u8>()), 0..8),
        prop::option::of(any::<usize>()),
        prop::option::of((any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))),
    )
        .prop_map(|(overwrites, cut, insert)| Damage {
            overwrites,
            cut,
            insert,
        })
}

fn apply(mut b: Vec<u8>, d: &Damage) -> Vec<u8> {
    if b.is_empty() {
        return b;
    }
    for &(at, v) in &d.overwrites {
        let n = b.len();
        b[at % n] = v;
    }
    if let Some((at, bytes)) = &d.insert {
        let at = at % (b.len() + 1);
        b.splice(at..at, bytes.iter().copied());
    }
    if let Some(cut) = d.cut {
        b.truncate(cut % (b.len() + 1));
    }
    b
}

/// Text made of the pieces CSV recordings are made of, in any order.
fn csv_like() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("t_s".to_string()),
        Just("id_a".to_string()),
        Just("iq_a".to_string()),
        Just("vd_ref_v".to_string()),
        Just("vq_ref_v".to_string()),
        Just("omega_e_rad_s".to_string()),
        Just("speed_rpm".to_string()),
        Just("u_q".to_string()),
        Just("w".to_string()),
        Just("t_magnet_c".to_string()),
        Just("NaN".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("1e308".to_string()),
        Just("-0".to_string()),
        Just("".to_string()),
        Just("\"".to_string()),
        Just("\"a,b\"".to_string()),
        Just("# pole_pairs=4".to_string()),
        Just("# pole_pairs=0".to_string()),
        Just("# pole_pairs=-1".to_string()),
        Just("#".to_string()),
        Just("=".to_string()),
        Just("\r".to_string()),
        (-1e6f64..1e6).prop_map(|v| v.to_string()),
        (0u64..10).prop_map(|v| v.to_string()),
        "[ -~]{0,6}",
    ];
    let line = prop::collection::vec(token, 0..9).prop_map(|t| t.join(","));
    prop::collection::vec(line, 0..12).prop_map(|l| l.join("\n"))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        read_everything(&bytes);
    }

    #[test]
    fn arbitrary_bytes_after_the_binary_magic_never_panic(
        tail in prop::collection::vec(any::<u8>(), 0..512),
        version in prop_oneof![Just(1u32), any::<u32>()],
    ) {
        let mut b = b"PMTEMPRC".to_vec();
        b.extend_from_slice(&version.to_le_bytes());
        b.extend_from_slice(&tail);
        read_everything(&b);
        fix_pmrec_crcs(&mut b);
        read_everything(&b);
    }

    #[test]
    fn damaged_recordings_never_panic(d in damage(), block_rows in 1u32..4, repair in any::<bool>()) {
        read_everything(&apply(CSV.as_bytes().to_vec(), &d));
        let mut b = apply(pmrec_bytes(block_rows), &d);
        if repair {
            fix_pmrec_crcs(&mut b);
        }
        read_everything(&b);
    }

    #[test]
    fn csv_like_text_never_panics(text in csv_like()) {
        read_everything(text.as_bytes());
    }
}

#[test]
fn the_crc_repair_makes_damage_reach_the_value_checks() {
    // Proof that the repaired inputs above are not just CRC failures: a damaged value
    // with its CRC repaired gets past the CRC to the checks behind it.
    let good = pmrec_bytes(2);
    assert!(
        read_binary(
            good.as_slice(),
            Path::new("x.pmrec"),
            &ReadOptions::default()
        )
        .is_ok()
    );
    let mut b = good.clone();
    // The last 8 bytes before the first block's CRC are a required value: make it NaN.
    let h = u32_at(&b, 12).unwrap() as usize;
    let first_block = 16 + h + 4;
    let rows = u32_at(&b, first_block).unwrap() as usize;
    let t_s_first = first_block + 12;
    assert!(rows > 0);
    b[t_s_first..t_s_first + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    let e = read_binary(b.as_slice(), Path::new("x.pmrec"), &ReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("CRC"), "{e}");
    fix_pmrec_crcs(&mut b);
    let e = read_binary(b.as_slice(), Path::new("x.pmrec"), &ReadOptions::default()).unwrap_err();
    assert!(!e.to_string().contains("CRC"), "{e}");
}

/// A `.pmrec` header of `n_cols` columns (the required ones, then auxiliary ones) with a
/// correct CRC; `header_len_claim` replaces the true header length when given.
fn pmrec_header(block_rows: u32, n_cols: usize, header_len_claim: Option<u32>) -> Vec<u8> {
    let required = [
        "t_s",
        "id_a",
        "iq_a",
        "vd_ref_v",
        "vq_ref_v",
        "omega_e_rad_s",
    ];
    let mut body = block_rows.to_le_bytes().to_vec();
    body.extend_from_slice(&0u32.to_le_bytes()); // no metadata
    body.extend_from_slice(&(n_cols as u32).to_le_bytes());
    for k in 0..n_cols {
        let name = required
            .get(k)
            .map_or_else(|| format!("aux{k}"), |s| s.to_string());
        body.extend_from_slice(&(name.len() as u32).to_le_bytes());
        body.extend_from_slice(name.as_bytes());
    }
    let mut out = b"PMTEMPRC".to_vec();
    out.extend_from_slice(&1u32.to_le_bytes());
    out.extend_from_slice(&header_len_claim.unwrap_or(body.len() as u32).to_le_bytes());
    let crc = crc32fast::hash(&body);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Found by the `recording_pmrec_crc` fuzz target (its RSS grew to 600 MB on inputs of a
/// few hundred bytes): a block header may claim up to 1 GiB of data, and the reader
/// allocated all of it before finding the file cut short. Memory must follow the input.
#[test]
fn a_huge_claimed_block_in_a_short_file_is_refused_without_allocating_it() {
    // 2^20 rows × 128 columns × 8 bytes = 1 GiB, the largest block the format allows.
    let mut b = pmrec_header(1 << 20, 128, None);
    b.extend_from_slice(&(1u32 << 20).to_le_bytes());
    b.extend_from_slice(&0u64.to_le_bytes());
    b.extend_from_slice(&[0u8; 64]);
    let _turn = ALLOCATION_TESTS.lock().unwrap_or_else(|e| e.into_inner());
    largest_allocation::reset();
    let e = read_binary(
        b.as_slice(),
        Path::new("huge.pmrec"),
        &ReadOptions::default(),
    )
    .unwrap_err();
    let largest = largest_allocation::largest();
    assert!(e.to_string().contains("truncated"), "{e}");
    assert!(
        largest < 64 << 20,
        "reading {} bytes allocated {largest} bytes at once",
        b.len()
    );
}

/// The same for the header: its length field may claim 16 MiB.
#[test]
fn a_huge_claimed_header_in_a_short_file_is_refused_without_allocating_it() {
    let b = pmrec_header(16, 6, Some(16 << 20));
    let _turn = ALLOCATION_TESTS.lock().unwrap_or_else(|e| e.into_inner());
    largest_allocation::reset();
    let e = read_binary(
        b.as_slice(),
        Path::new("huge.pmrec"),
        &ReadOptions::default(),
    )
    .unwrap_err();
    let largest = largest_allocation::largest();
    assert!(e.to_string().contains("truncated"), "{e}");
    assert!(
        largest < 1 << 20,
        "reading {} bytes allocated {largest} bytes at once",
        b.len()
    );
}
