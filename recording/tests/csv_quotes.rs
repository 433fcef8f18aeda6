//! Rows with quotes or carriage returns inside take the `csv` crate's path (see
//! `CsvReader`): they read as they did before `simd-csv` split the other rows, and the
//! lines named in errors stay the lines an editor shows, also after such a row.

use std::path::Path;

use pmtemp_recording::csv_io::{read_csv, read_csv_counting};
use pmtemp_recording::{ReadOptions, RecordingError};

const HEADER: &str = "t_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s\n";

fn read(body: &str, skip: bool) -> Result<(Vec<f64>, u64, Option<String>), RecordingError> {
    let opts = ReadOptions {
        skip_bad_rows: skip,
        ..ReadOptions::default()
    };
    let text = format!("{HEADER}{body}");
    read_csv_counting(text.as_bytes(), Path::new("q.csv"), &opts).map(|(r, report)| {
        (
            r.t_s,
            report.skipped_rows,
            report.first_skipped.map(|e| e.to_string()),
        )
    })
}

#[test]
fn a_stray_quote_mid_cell_spoils_its_row_only() {
    let body = "0,1,2,3,4,5\n0.1,1\"x,2,3,4,5\n0.2,1,2,3,4,5\n0.3,1,2,3,4,5\n";
    let e = read(body, false).unwrap_err().to_string();
    assert!(
        e.contains("q.csv: line 3, column `id_a`: `1\"x` is not a number"),
        "{e}"
    );
    let (t, skipped, first) = read(body, true).unwrap();
    assert_eq!(t, vec![0.0, 0.2, 0.3]);
    assert_eq!(skipped, 1);
    assert!(first.unwrap().contains("line 3"));
}

#[test]
fn a_quoted_cell_over_two_lines_is_one_bad_cell_and_later_lines_count_on() {
    let body = "0,1,2,3,4,5\n0.1,\"1\n2\",2,3,4,5\n0.2,1,2,3,4,5\n\n0.3,x,2,3,4,5\n";
    let (t, skipped, first) = read(body, true).unwrap();
    assert_eq!(t, vec![0.0, 0.2]);
    assert_eq!(skipped, 2);
    assert!(
        first.as_deref().unwrap().contains("line 4, column `id_a`"),
        "{first:?}"
    );
    let e = read("0,1,2,3,4,5\n0.1,\"1\n2\",2,3,4,5\n", false).unwrap_err();
    assert!(e.to_string().contains("line 4"), "{e}");
    // After a quoted row and a blank line, the line is still the one an editor shows.
    let e = read("0,1,2,3,4,5\n\"0.1\",1,2,3,4,5\n\n0.3,x,2,3,4,5\n", false).unwrap_err();
    assert!(e.to_string().contains("line 5, column `id_a`"), "{e}");
}

#[test]
fn quoted_cells_and_a_lone_carriage_return() {
    let (t, skipped, _) = read(
        "\"0\",\"1\",2,3,4,5\r0.1,1,2,3,4,5\r\n0.2,1,2,3,4,\"5\"",
        false,
    )
    .unwrap();
    assert_eq!((t, skipped), (vec![0.0, 0.1, 0.2], 0));
}

#[test]
fn an_unclosed_quote_runs_to_the_end_of_the_file() {
    let body = "0,1,2,3,4,5\n0.1,\"1,2,3,4,5\n0.2,1,2,3,4,5\n";
    let e = read(body, false).unwrap_err();
    assert!(
        matches!(e, RecordingError::FieldCount { .. }) && e.to_string().contains("line 4"),
        "{e}"
    );
}

#[test]
fn long_files_keep_their_line_numbers() {
    let mut body = String::new();
    for k in 0..20_000 {
        body.push_str(&format!("{k},1,2,3,4,5\n"));
        if k % 7 == 0 {
            body.push('\n');
        }
    }
    body.push_str("20000,1,2,3,4,x\n");
    let lines = 1 + body.lines().count();
    let e = read_csv(
        format!("{HEADER}{body}").as_bytes(),
        Path::new("q.csv"),
        &ReadOptions::default(),
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .contains(&format!("line {lines}, column `omega_e_rad_s`")),
        "{e}"
    );
}

#[test]
fn lines_ended_by_a_lone_carriage_return_are_refused_not_read_as_empty() {
    let text = "# pole_pairs=4\rt_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s\r0,1,2,3,4,5\r";
    let e = read_csv(
        text.as_bytes(),
        Path::new("mac.csv"),
        &ReadOptions::default(),
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .starts_with("mac.csv: line 1: the lines end with a lone carriage return"),
        "{e}"
    );
}

/// The size hint only sizes the columns: any hint, right or wrong, reads the same rows
/// and skips the same ones, also past the rows the row length is measured on.
#[test]
fn the_input_size_changes_nothing_read() {
    use pmtemp_recording::csv_io::read_csv_sized;
    let mut text = String::from(HEADER);
    for k in 0..5000 {
        if k % 997 == 3 {
            text.push_str("bad,row\n");
        } else if k < 1500 {
            text.push_str(&format!("{k},1,2,3,4,5\n"));
        } else {
            // Longer rows after the measured ones: the estimate falls short.
            text.push_str(&format!(
                "{k},1.234567,2.345678,3.456789,4.567891,5.678912\n"
            ));
        }
    }
    let opts = ReadOptions {
        skip_bad_rows: true,
        ..ReadOptions::default()
    };
    let path = Path::new("h.csv");
    let (want, want_report) = read_csv_counting(text.as_bytes(), path, &opts).unwrap();
    let n = text.len() as u64;
    for hint in [0, 10, n / 3, n, 50 * n] {
        let (got, report) = read_csv_sized(text.as_bytes(), Some(hint), path, &opts).unwrap();
        assert_eq!(got, want, "hint {hint}");
        assert_eq!(report.skipped_rows, want_report.skipped_rows, "hint {hint}");
        for ch in [&got.t_s, &got.vq_ref_v] {
            assert!(ch.capacity() <= ch.len() + ch.len() / 8, "hint {hint}");
        }
    }
    assert_eq!(want.t_s.len(), 4994);
}

/// Cell texts of one value: as the writer writes it, and the spellings that take the
/// general path (spaces, quotes) or stay on the one-pass path (other exponent forms).
fn spellings(v: f64) -> [String; 4] {
    let plain = if v.is_nan() {
        "NaN".to_string()
    } else {
        format!("{v:?}")
    };
    [
        plain.clone(),
        format!("  {plain} "),
        format!("\"{plain}\""),
        format!("{v:e}"),
    ]
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

    /// Plain rows are parsed in one pass over the record, the others cell by cell
    /// (`parse_plain_row` and `parse_row`): every spelling of the same values reads
    /// back bit for bit the same, and a row that fails reads as the same error.
    #[test]
    fn every_spelling_of_a_row_reads_the_same(
        values in proptest::collection::vec(proptest::num::f64::ANY, 5),
        spelling in proptest::collection::vec(0usize..4, 6),
        bad_cell in proptest::option::of((0usize..6, proptest::sample::select(vec!["", "x", "1.5x", "0x10", "--1", "1e", "+"]))),
    ) {
        let mut plain = vec!["0.5".to_string()];
        let mut mixed = vec!["0.5".to_string()];
        for (k, &v) in values.iter().enumerate() {
            let s = spellings(v);
            plain.push(s[0].clone());
            mixed.push(s[spelling[k + 1]].clone());
        }
        if let Some((cell, text)) = bad_cell {
            plain[cell] = text.to_string();
            mixed[cell] = format!(" {text}");
        }
        let read_row = |cells: &[String]| {
            let text = format!("{HEADER}{}\n", cells.join(","));
            read_csv(text.as_bytes(), Path::new("p.csv"), &ReadOptions::default())
                .map(|r| [r.id_a[0], r.iq_a[0], r.vd_ref_v[0], r.vq_ref_v[0], r.omega_e_rad_s[0]].map(f64::to_bits))
                .map_err(|e| e.to_string())
        };
        let (a, b) = (read_row(&plain), read_row(&mixed));
        match (&a, &b) {
            (Ok(x), Ok(y)) => proptest::prop_assert_eq!(x, y),
            // The general path quotes the trimmed cell text, so the messages match
            // except where the bad text itself was spelled differently.
            (Err(x), Err(y)) => proptest::prop_assert_eq!(x.split('`').nth(1), y.split('`').nth(1)),
            _ => proptest::prop_assert!(false, "{a:?} vs {b:?}"),
        }
    }
}
