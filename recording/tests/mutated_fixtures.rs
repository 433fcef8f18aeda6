//! Every reader, given a real small file damaged at random (bytes overwritten, bytes
//! inserted, the file cut short, a count or length inflated), returns a recording or an
//! error that names the file; it never panics, and no single allocation outgrows what
//! the input can hold. The inputs are the committed fixtures (CSV by the simulator,
//! Parquet by pyarrow, MDF4 by asammdf) and a `.pmrec` written from the CSV one. Runs in
//! CI (`cargo test --workspace --release`); the cargo-fuzz targets in `fuzz/` search the
//! same space for longer.

use std::path::{Path, PathBuf};
use std::sync::{LazyLock, Mutex};

use pmtemp_recording::binary::{read_binary, write_binary};
use pmtemp_recording::csv_io::read_csv;
use pmtemp_recording::mdf_io::read_mdf;
use pmtemp_recording::{ColumnMap, ParquetReader, ReadOptions, RecordingError};
use proptest::prelude::*;

#[path = "common/largest_allocation.rs"]
mod largest_allocation;

/// The tests take turns, so that the largest allocation is the reader's under test.
static TURN: Mutex<()> = Mutex::new(());

/// The largest single allocation a reader may make for an input of `len` bytes: what
/// 13 columns of `f64` decoded from it at 64 values per byte would take (Snappy and
/// run-length encodings pack constant channels that tightly), and never less than one
/// 64 Ki-row batch of a column (the Parquet reader's unit), with room for its buffers.
fn allocation_bound(len: usize) -> usize {
    (len * 64 * 8).max(8 << 20)
}

fn fixture(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

static CSV: LazyLock<Vec<u8>> = LazyLock::new(|| {
    // The first 200 rows of the simulator's fixture: enough to hold every kind of line.
    let text = fixture("sim.csv");
    let end = text
        .iter()
        .enumerate()
        .filter(|(_, b)| **b == b'\n')
        .nth(210)
        .map_or(text.len(), |(i, _)| i + 1);
    text[..end].to_vec()
});
static PMREC: LazyLock<Vec<u8>> = LazyLock::new(|| {
    let rec = read_csv(&CSV[..], Path::new("seed.csv"), &ReadOptions::default()).unwrap();
    write_binary(Vec::new(), Path::new("seed.pmrec"), &rec, 64).unwrap()
});
static PARQUET: LazyLock<Vec<u8>> = LazyLock::new(|| fixture("sim.parquet"));
static PARQUET_MAPPED: LazyLock<Vec<u8>> = LazyLock::new(|| fixture("mapped.parquet"));
static MF4: LazyLock<Vec<u8>> = LazyLock::new(|| fixture("two_rates.mf4"));
static MF4_SPLIT: LazyLock<Vec<u8>> = LazyLock::new(|| fixture("split_rates.mf4"));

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
            allow_bad_values: true,
            skip_bad_rows: true,
        },
    ]
}

#[derive(Debug, Clone, Copy)]
enum Format {
    Csv,
    Pmrec,
    Parquet,
    Mdf4,
}

/// Reads `bytes` as `format` with every option set: a consistent recording or an error
/// naming the file, and no allocation beyond the bound.
fn read_checked(format: Format, bytes: &[u8]) {
    let name = match format {
        Format::Csv => "damaged.csv",
        Format::Pmrec => "damaged.pmrec",
        Format::Parquet => "damaged.parquet",
        Format::Mdf4 => "damaged.mf4",
    };
    let path = Path::new(name);
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    for opts in option_sets() {
        largest_allocation::reset();
        let result: Result<usize, RecordingError> = match format {
            Format::Csv => read_csv(bytes, path, &opts).map(|r| {
                assert!(r.check_lengths().is_ok(), "{name}: ragged recording");
                r.len()
            }),
            Format::Pmrec => read_binary(bytes, path, &opts).map(|r| {
                assert!(r.check_lengths().is_ok(), "{name}: ragged recording");
                r.len()
            }),
            Format::Parquet => {
                ParquetReader::new(bytes::Bytes::copy_from_slice(bytes), path, &opts).and_then(
                    |mut r| {
                        let mut n = 0;
                        while let Some(rec) = r.next_chunk(1 << 16)? {
                            assert!(rec.check_lengths().is_ok(), "{name}: ragged recording");
                            n += rec.len();
                        }
                        Ok(n)
                    },
                )
            }
            Format::Mdf4 => read_mdf(bytes.to_vec(), path, &opts).map(|r| {
                assert!(r.check_lengths().is_ok(), "{name}: ragged recording");
                r.len()
            }),
        };
        let largest = largest_allocation::largest();
        if let Err(e) = result {
            let text = e.to_string();
            assert!(
                text.contains(name),
                "the error does not name the file: {text}"
            );
        }
        assert!(
            largest <= allocation_bound(bytes.len()),
            "{name}: {} bytes of input, one allocation of {largest} bytes",
            bytes.len()
        );
    }
}

/// One damage to a file.
#[derive(Debug, Clone)]
enum Damage {
    /// Byte `at` set to `value`.
    Overwrite { at: usize, value: u8 },
    /// Bit `bit` of byte `at` flipped.
    Flip { at: usize, bit: u8 },
    /// `bytes` inserted at `at`.
    Insert { at: usize, bytes: Vec<u8> },
    /// The file cut to `len` bytes.
    Cut { len: usize },
    /// A count or length at `at` made huge: a little-endian integer of `width` bytes,
    /// or (for Parquet's Thrift footer) a varint of that many bytes.
    Inflate { at: usize, width: u8, varint: bool },
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Damage::Overwrite { at, value }),
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Damage::Flip { at, bit }),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, bytes)| Damage::Insert { at, bytes }),
        any::<usize>().prop_map(|len| Damage::Cut { len }),
        (
            any::<usize>(),
            prop_oneof![Just(2u8), Just(4), Just(8)],
            any::<bool>()
        )
            .prop_map(|(at, width, varint)| Damage::Inflate { at, width, varint }),
    ]
}

fn apply(mut b: Vec<u8>, damages: &[Damage]) -> Vec<u8> {
    for d in damages {
        if b.is_empty() {
            break;
        }
        let n = b.len();
        match d {
            Damage::Overwrite { at, value } => b[at % n] = *value,
            Damage::Flip { at, bit } => b[at % n] ^= 1 << bit,
            Damage::Insert { at, bytes } => {
                let at = at % (n + 1);
                b.splice(at..at, bytes.iter().copied());
            }
            Damage::Cut { len } => b.truncate(len % (n + 1)),
            Damage::Inflate { at, width, varint } => {
                let w = usize::from(*width);
                let at = at % n;
                let end = (at + w).min(n);
                if *varint {
                    // 0xff … 0x7f: the largest value a varint of that length holds.
                    for (k, byte) in b[at..end].iter_mut().enumerate() {
                        *byte = if at + k + 1 == end { 0x7f } else { 0xff };
                    }
                } else {
                    let huge = (u64::MAX >> 1).to_le_bytes();
                    b[at..end].copy_from_slice(&huge[..end - at]);
                }
            }
        }
    }
    b
}

fn damages() -> impl Strategy<Value = Vec<Damage>> {
    prop::collection::vec(damage(), 1..4)
}

#[test]
fn the_undamaged_fixtures_read() {
    for (format, bytes) in [
        (Format::Csv, &*CSV),
        (Format::Pmrec, &*PMREC),
        (Format::Parquet, &*PARQUET),
        (Format::Mdf4, &*MF4),
    ] {
        let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
        let path = Path::new("x");
        let opts = ReadOptions::default();
        let rows = match format {
            Format::Csv => read_csv(&bytes[..], path, &opts).map(|r| r.len()),
            Format::Pmrec => read_binary(&bytes[..], path, &opts).map(|r| r.len()),
            Format::Parquet => ParquetReader::new(bytes::Bytes::from(bytes.clone()), path, &opts)
                .and_then(|mut r| Ok(r.next_chunk(usize::MAX)?.map_or(0, |r| r.len()))),
            Format::Mdf4 => read_mdf(bytes.clone(), path, &opts).map(|r| r.len()),
        };
        assert!(rows.unwrap() > 0, "{format:?}");
    }
    read_checked(Format::Csv, &CSV);
    read_checked(Format::Pmrec, &PMREC);
    read_checked(Format::Parquet, &PARQUET);
    read_checked(Format::Parquet, &PARQUET_MAPPED);
    read_checked(Format::Mdf4, &MF4);
    read_checked(Format::Mdf4, &MF4_SPLIT);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn damaged_csv_never_panics(d in damages()) {
        read_checked(Format::Csv, &apply(CSV.clone(), &d));
    }

    #[test]
    fn damaged_pmrec_never_panics(d in damages()) {
        read_checked(Format::Pmrec, &apply(PMREC.clone(), &d));
    }

    #[test]
    fn damaged_parquet_never_panics(d in damages(), mapped in any::<bool>()) {
        let seed = if mapped { &*PARQUET_MAPPED } else { &*PARQUET };
        read_checked(Format::Parquet, &apply(seed.clone(), &d));
    }

    #[test]
    fn damaged_mdf4_never_panics(d in damages(), split in any::<bool>()) {
        let seed = if split { &*MF4_SPLIT } else { &*MF4 };
        read_checked(Format::Mdf4, &apply(seed.clone(), &d));
    }

    #[test]
    fn arbitrary_bytes_never_panic_in_any_reader(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        for format in [Format::Csv, Format::Pmrec, Format::Parquet, Format::Mdf4] {
            read_checked(format, &bytes);
        }
    }

    /// Arbitrary bytes behind each format's magic, so that they reach the decoders.
    #[test]
    fn arbitrary_bytes_after_a_magic_never_panic(
        tail in prop::collection::vec(any::<u8>(), 0..2048),
        keep in 4usize..512,
    ) {
        for (format, seed) in [(Format::Parquet, &*PARQUET), (Format::Mdf4, &*MF4), (Format::Pmrec, &*PMREC)] {
            let mut b = seed[..keep.min(seed.len())].to_vec();
            b.extend_from_slice(&tail);
            if matches!(format, Format::Parquet) {
                // Parquet is read from its footer: keep the real one behind the noise.
                b.extend_from_slice(&seed[seed.len().saturating_sub(keep)..]);
            }
            read_checked(format, &b);
        }
    }
}

/// The MDF4 decoder's "buffer too small" message names its own source file; ours does
/// not pass that on.
#[test]
fn a_cut_mdf4_file_says_so_without_the_decoders_source_location() {
    let b = &MF4[..MF4.len() / 2];
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let e = read_mdf(b.to_vec(), Path::new("cut.mf4"), &ReadOptions::default()).unwrap_err();
    let text = e.to_string();
    assert!(text.starts_with("cut.mf4: "), "{text}");
    assert!(!text.contains(".rs:"), "{text}");
}
