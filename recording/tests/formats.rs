//! Parquet and MDF4 against files written by other tools (`tests/fixtures/`, made by
//! `make_fixtures.py` with pyarrow and asammdf), CSV details (CRLF, BOM, blank lines,
//! bad values, skipped rows), and "bytes never panic" for the new readers.

use std::path::{Path, PathBuf};

use pmtemp_recording::{self as recording, ColumnMap, ReadOptions, RecordingError};
use pmtemp_tables::recording::Recording;
use proptest::prelude::*;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn bits(rec: &Recording) -> Vec<(String, Vec<u64>)> {
    rec.channels()
        .into_iter()
        .map(|(n, v)| (n.to_string(), v.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

#[test]
fn pyarrow_and_asammdf_files_read_as_the_csv_they_were_made_from() {
    let opts = ReadOptions::default();
    let csv = recording::read(&fixture("sim.csv"), &opts).unwrap();
    assert_eq!(csv.len(), 2000);
    let pq = recording::read(&fixture("sim.parquet"), &opts).unwrap();
    let mf4 = recording::read(&fixture("sim.mf4"), &opts).unwrap();
    assert_eq!(bits(&csv), bits(&pq), "parquet");
    assert_eq!(bits(&csv), bits(&mf4), "mf4");
}

#[test]
fn parquet_round_trip_keeps_every_bit_and_the_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = recording::read(&fixture("sim.csv"), &ReadOptions::default()).unwrap();
    rec.t_magnet_c.as_mut().unwrap()[5] = f64::NAN;
    let p = dir.path().join("r.parquet");
    recording::write(&p, &rec).unwrap();
    let back = recording::read(&p, &ReadOptions::default()).unwrap();
    assert_eq!(bits(&rec), bits(&back));
    assert_eq!(rec.metadata, back.metadata);
    // And back to CSV: the same text as writing the recording as CSV directly.
    let (a, b) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
    recording::write(&a, &rec).unwrap();
    recording::write(&b, &back).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn parquet_columns_are_mapped_scaled_and_converted_like_csv() {
    let map = ColumnMap::parse(&[
        "t_s=time,vd_ref_v=u_d,vq_ref_v=u_q,iq_a=i_q*1.2247,speed_rpm=motor_speed,t_coolant_c=coolant",
    ])
    .unwrap();
    let opts = ReadOptions {
        column_map: map,
        ..ReadOptions::default()
    };
    // A null in a required column is an empty cell: an error naming row and column...
    let e = recording::read(&fixture("mapped.parquet"), &opts).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("mapped.parquet: row 20, column `id_a`: empty cell (null)"),
        "{text}"
    );
    // ...or, for the estimator, a NaN it flags.
    let opts = ReadOptions {
        allow_bad_values: true,
        ..opts
    };
    let r = recording::read(&fixture("mapped.parquet"), &opts).unwrap();
    assert_eq!(r.len(), 1000);
    assert!(r.id_a[20].is_nan());
    assert_eq!(recording::bad_value_rows(&r), 1);
    assert_eq!(r.iq_a[3], 3.0 * 1.2247);
    assert_eq!(r.vq_ref_v[0], 40.0);
    // 1500 rpm, 4 pole pairs from the file's metadata.
    assert!((r.omega_e_rad_s[0] - 1500.0 * 4.0 * std::f64::consts::PI / 30.0).abs() < 1e-9);
    assert!(r.t_coolant_c.as_ref().unwrap()[10].is_nan());
    assert_eq!(r.metadata("source"), Some("pyarrow fixture"));
}

#[test]
fn parquet_text_columns_and_cut_files_are_refused_clearly() {
    let e = recording::read(&fixture("text_column.parquet"), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("column `note` holds Utf8, not numbers"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let whole = std::fs::read(fixture("sim.parquet")).unwrap();
    let p = dir.path().join("cut.parquet");
    std::fs::write(&p, &whole[..whole.len() / 2]).unwrap();
    let e = recording::read(&p, &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cut.parquet: not a readable Parquet file"),
        "{e}"
    );
    assert!(e.contains("cannot be salvaged"), "{e}");
}

#[test]
fn mdf4_slow_groups_are_held_onto_the_current_and_voltage_rows() {
    let r = recording::read(&fixture("two_rates.mf4"), &ReadOptions::default()).unwrap();
    assert_eq!(r.len(), 1000);
    assert_eq!(r.t_s[999], 0.999);
    let m = r.t_magnet_c.as_ref().unwrap();
    // 10 Hz thermocouple: 30 °C from 0 s, 30.1 °C from 0.1 s, held in between.
    assert_eq!(m[0], 30.0);
    assert_eq!(m[99], 30.0);
    assert_eq!(m[100], 30.1);
    assert_eq!(m[999], 30.0 + 0.9);
    assert_eq!(r.vq_ref_v[500], 60.0);
}

#[test]
fn mdf4_currents_and_voltages_at_different_rates_are_refused_naming_the_groups() {
    let e = recording::read(&fixture("split_rates.mf4"), &ReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("different time bases"), "{e}");
    assert!(e.contains("1000 samples"), "{e}");
    assert!(e.contains("500 samples"), "{e}");
}

#[test]
fn mdf4_channels_are_mapped_like_csv_columns() {
    let opts = ReadOptions {
        column_map: ColumnMap::parse(&["vq_ref_v=iq_a*2,iq_a=vq_ref_v"]).unwrap(),
        ..ReadOptions::default()
    };
    let r = recording::read(&fixture("two_rates.mf4"), &opts).unwrap();
    assert_eq!(r.vq_ref_v[0], 100.0);
    assert_eq!(r.iq_a[0], 60.0);
    let e = recording::write(&std::env::temp_dir().join("x.mf4"), &r).unwrap_err();
    assert!(e.to_string().contains("does not write it"), "{e}");
}

fn read_csv_text(text: &str, opts: &ReadOptions) -> Result<Recording, RecordingError> {
    recording::csv_io::read_csv(text.as_bytes(), Path::new("t.csv"), opts)
}

const HEADER: &str = "t_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s";

#[test]
fn csv_lines_are_named_as_an_editor_shows_them_with_crlf_bom_and_blank_lines() {
    let text = format!(
        "\u{feff}# pole_pairs=4\r\n\r\n{HEADER}\r\n0,1,2,3,4,5\r\n\r\n  \r\n0.1,1,2,x,4,5\r\n"
    );
    let e = read_csv_text(&text, &ReadOptions::default()).unwrap_err();
    assert!(
        e.to_string()
            .contains("t.csv: line 7, column `vd_ref_v`: `x` is not a number"),
        "{e}"
    );
    let opts = ReadOptions {
        skip_bad_rows: true,
        ..ReadOptions::default()
    };
    let (r, report) =
        recording::csv_io::read_csv_counting(text.as_bytes(), Path::new("t.csv"), &opts).unwrap();
    assert_eq!(r.len(), 1);
    assert_eq!(report.skipped_rows, 1);
    assert!(report.first_skipped.unwrap().to_string().contains("line 7"));
}

#[test]
fn csv_bad_values_are_kept_for_the_estimator_but_time_stays_strict() {
    let text = format!("{HEADER}\n0,1,2,3,NaN,5\n0.1,,2,3,4,5\n0.2,1,2,3,inf,5\n");
    let e = read_csv_text(&text, &ReadOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("line 2, column `vq_ref_v`: NaN"),
        "{e}"
    );
    let opts = ReadOptions {
        allow_bad_values: true,
        ..ReadOptions::default()
    };
    let mut r = read_csv_text(&text, &opts).unwrap();
    assert_eq!(recording::bad_value_rows(&r), 3);
    assert_eq!(recording::drop_bad_value_rows(&mut r), 3);
    assert!(r.is_empty());
    let e = read_csv_text(&format!("{HEADER}\n,1,2,3,4,5\n"), &opts).unwrap_err();
    assert!(e.to_string().contains("column `t_s`: empty cell"), "{e}");
}

fn option_sets() -> Vec<ReadOptions> {
    vec![
        ReadOptions::default(),
        ReadOptions {
            column_map: ColumnMap::parse(&["t_s=time,vq_ref_v=u_q*1.2247"]).unwrap(),
            pole_pairs: Some(4),
            allow_bad_values: true,
            skip_bad_rows: true,
            ..ReadOptions::default()
        },
    ]
}

/// Reads `bytes` as a file of extension `ext` with every option set: a recording or an
/// error, never a panic.
fn never_panics(bytes: &[u8], ext: &str) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join(format!("f.{ext}"));
    std::fs::write(&p, bytes).unwrap();
    for opts in option_sets() {
        if let Ok(r) = recording::read(&p, &opts) {
            assert!(r.check_lengths().is_ok());
        }
    }
}

/// `base` with `edits` (offset, byte) applied and cut to `cut` of its length.
fn damaged(base: &[u8], edits: &[(usize, u8)], cut: f64) -> Vec<u8> {
    let mut b = base.to_vec();
    for &(at, v) in edits {
        let n = b.len();
        b[at % n] = v;
    }
    let keep = ((b.len() as f64) * cut) as usize;
    b.truncate(keep.max(1));
    b
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn arbitrary_bytes_never_panic_the_parquet_and_mdf4_readers(
        bytes in proptest::collection::vec(any::<u8>(), 0..2048),
    ) {
        never_panics(&bytes, "parquet");
        never_panics(&bytes, "mf4");
    }

    #[test]
    fn damaged_parquet_files_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8),
        cut in 0.5f64..=1.0,
    ) {
        let base = std::fs::read(fixture("mapped.parquet")).unwrap();
        never_panics(&damaged(&base, &edits, cut), "parquet");
    }

    #[test]
    fn damaged_mdf4_files_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8),
        cut in 0.5f64..=1.0,
    ) {
        let base = std::fs::read(fixture("two_rates.mf4")).unwrap();
        never_panics(&damaged(&base, &edits, cut), "mf4");
    }
}
