//! Reader/writer round trips of both recording formats, the column mapping, and every
//! error path of the readers and writers.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use pmtemp_recording::{
    self as recording, BinaryReader, BinaryWriter, ColumnMap, Location, ReadOptions,
    RecordingError, RecordingReader, RecordingWriter,
    binary::{MAGIC, read_binary, write_binary},
    csv_io::{read_csv, write_csv},
};
use pmtemp_tables::recording::{AuxChannel, Recording};
use proptest::prelude::*;

fn p(name: &str) -> PathBuf {
    PathBuf::from(name)
}

/// A recording with every optional channel, aux channels with NaNs, and metadata.
fn full_recording(rows: usize) -> Recording {
    let t: Vec<f64> = (0..rows)
        .map(|k| k as f64 * 1e-4 + if k >= rows / 2 { 10.0 } else { 0.0 })
        .collect();
    let f = |a: f64, b: f64| -> Vec<f64> { (0..rows).map(|k| a + b * (k as f64).sin()).collect() };
    let mut ambient = f(25.0, 0.3);
    if rows > 3 {
        ambient[1] = f64::NAN;
        ambient[3] = f64::INFINITY;
    }
    Recording {
        metadata: vec![
            ("pole_pairs".into(), "4".into()),
            ("scenario".into(), "fig3 = heating".into()),
            (String::new(), "a free comment".into()),
        ],
        t_s: t,
        id_a: f(-10.0, 3.0),
        iq_a: f(100.0, 1e-9),
        vd_ref_v: f(-12.5, 0.1),
        vq_ref_v: f(40.0, 1e7),
        omega_e_rad_s: f(1256.6, 1.0),
        id_ref_a: Some(f(-10.0, 0.0)),
        iq_ref_a: Some(f(100.0, 0.0)),
        theta_e_rad: Some(f(0.0, PI)),
        vdc_v: Some(f(600.0, 2.0)),
        t_magnet_c: Some(f(30.0, 0.01)),
        t_winding_c: Some(f(40.0, 0.01)),
        t_coolant_c: Some(f(20.0, 1e-300)),
        aux: vec![
            AuxChannel {
                name: "ambient".into(),
                values: ambient,
            },
            AuxChannel {
                name: "torque_nm".into(),
                values: f(-0.0, 50.0),
            },
        ],
    }
}

/// Bitwise equality, so that NaNs compare equal and -0.0 differs from 0.0.
fn assert_same(a: &Recording, b: &Recording) {
    assert_eq!(a.metadata, b.metadata);
    let (ca, cb) = (a.channels(), b.channels());
    let names = |c: &[(&str, &[f64])]| c.iter().map(|(n, _)| n.to_string()).collect::<Vec<_>>();
    assert_eq!(names(&ca), names(&cb));
    for ((name, x), (_, y)) in ca.iter().zip(&cb) {
        assert_eq!(x.len(), y.len(), "length of {name}");
        for (k, (u, v)) in x.iter().zip(y.iter()).enumerate() {
            let same = u.to_bits() == v.to_bits() || (u.is_nan() && v.is_nan());
            assert!(same, "{name}[{k}]: {u:?} != {v:?}");
        }
    }
}

fn csv_text(rec: &Recording) -> String {
    String::from_utf8(write_csv(Vec::new(), &p("mem.csv"), rec).unwrap()).unwrap()
}

fn read_csv_str(text: &str, opts: &ReadOptions) -> Result<Recording, RecordingError> {
    read_csv(text.as_bytes(), &p("bench.csv"), opts)
}

fn bin_bytes(rec: &Recording, block_rows: u32) -> Vec<u8> {
    write_binary(Vec::new(), &p("mem.pmrec"), rec, block_rows).unwrap()
}

fn read_bin(bytes: &[u8], opts: &ReadOptions) -> Result<Recording, RecordingError> {
    read_binary(bytes, &p("cap.pmrec"), opts)
}

const MINIMAL_HEADER: &str = "t_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s";

// ---------------------------------------------------------------- round trips

#[test]
fn csv_round_trip_keeps_metadata_every_channel_and_nan() {
    let rec = full_recording(50);
    let text = csv_text(&rec);
    assert!(text.starts_with("# pole_pairs=4\n# scenario=fig3 = heating\n# a free comment\n"));
    assert!(text.contains("NaN") && text.contains("inf"));
    let back = read_csv_str(&text, &ReadOptions::default()).unwrap();
    assert_same(&rec, &back);
}

#[test]
fn binary_round_trip_over_several_blocks_and_a_short_last_one() {
    let rec = full_recording(1000);
    for block_rows in [1, 7, 64, 1000, 65_536] {
        let back = read_bin(&bin_bytes(&rec, block_rows), &ReadOptions::default()).unwrap();
        assert_same(&rec, &back);
    }
}

#[test]
fn empty_recordings_round_trip() {
    let mut rec = full_recording(0);
    rec.aux.truncate(1);
    assert_same(
        &rec,
        &read_csv_str(&csv_text(&rec), &ReadOptions::default()).unwrap(),
    );
    assert_same(
        &rec,
        &read_bin(&bin_bytes(&rec, 16), &ReadOptions::default()).unwrap(),
    );
}

#[test]
fn csv_to_binary_to_csv_gives_the_same_text() {
    let text = csv_text(&full_recording(300));
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a.csv"),
        dir.path().join("b.pmrec"),
        dir.path().join("c.csv"),
    );
    std::fs::write(&a, &text).unwrap();
    for (input, output) in [(&a, &b), (&b, &c)] {
        pmtemp_service::cmd::convert::run(convert_args(input, output, &[])).unwrap();
    }
    assert_eq!(std::fs::read_to_string(&c).unwrap(), text);
    assert!(!dir.path().join("c.csv.partial").exists());
}

fn convert_args(
    input: &Path,
    output: &Path,
    columns: &[&str],
) -> pmtemp_service::cmd::convert::Args {
    pmtemp_service::cmd::convert::Args {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        columns: columns.iter().map(|s| s.to_string()).collect(),
        pole_pairs: None,
        sample_period_s: None,
        salvage: false,
    }
}

#[test]
fn read_and_write_by_extension() {
    let dir = tempfile::tempdir().unwrap();
    let rec = full_recording(100);
    for name in ["r.csv", "r.pmrec", "R.CSV"] {
        let path = dir.path().join(name);
        recording::write(&path, &rec).unwrap();
        assert_same(
            &rec,
            &recording::read(&path, &ReadOptions::default()).unwrap(),
        );
    }
    let e = recording::write(&dir.path().join("r.txt"), &rec).unwrap_err();
    assert!(matches!(e, RecordingError::UnknownFormat { .. }), "{e}");
    assert!(e.to_string().contains(".pmrec"), "{e}");
}

#[test]
fn chunked_reading_matches_whole_reading_in_both_formats() {
    let dir = tempfile::tempdir().unwrap();
    let rec = full_recording(777);
    for name in ["r.csv", "r.pmrec"] {
        let path = dir.path().join(name);
        recording::write(&path, &rec).unwrap();
        let mut reader = RecordingReader::open(&path, &ReadOptions::default()).unwrap();
        let names: Vec<String> = rec.channels().iter().map(|(n, _)| n.to_string()).collect();
        assert_eq!(reader.channel_names(), names);
        let mut joined: Option<Recording> = None;
        let mut chunks = 0;
        while let Some(chunk) = reader.next_chunk(100).unwrap() {
            chunks += 1;
            assert_eq!(chunk.metadata, rec.metadata);
            match &mut joined {
                None => joined = Some(chunk),
                Some(j) => append(j, &chunk),
            }
        }
        assert!(chunks >= 1);
        assert_same(&rec, &joined.unwrap());
    }
}

fn append(dst: &mut Recording, src: &Recording) {
    let cat = |a: &mut Vec<f64>, b: &[f64]| a.extend_from_slice(b);
    cat(&mut dst.t_s, &src.t_s);
    cat(&mut dst.id_a, &src.id_a);
    cat(&mut dst.iq_a, &src.iq_a);
    cat(&mut dst.vd_ref_v, &src.vd_ref_v);
    cat(&mut dst.vq_ref_v, &src.vq_ref_v);
    cat(&mut dst.omega_e_rad_s, &src.omega_e_rad_s);
    for (a, b) in [
        (&mut dst.id_ref_a, &src.id_ref_a),
        (&mut dst.iq_ref_a, &src.iq_ref_a),
        (&mut dst.theta_e_rad, &src.theta_e_rad),
        (&mut dst.vdc_v, &src.vdc_v),
        (&mut dst.t_magnet_c, &src.t_magnet_c),
        (&mut dst.t_winding_c, &src.t_winding_c),
        (&mut dst.t_coolant_c, &src.t_coolant_c),
    ] {
        if let (Some(a), Some(b)) = (a, b) {
            cat(a, b);
        }
    }
    for (a, b) in dst.aux.iter_mut().zip(&src.aux) {
        cat(&mut a.values, &b.values);
    }
}

#[test]
fn streaming_binary_reader_hands_out_whole_blocks() {
    let rec = full_recording(1000);
    let bytes = bin_bytes(&rec, 128);
    let mut r = BinaryReader::new(&bytes[..], &p("cap.pmrec"), &ReadOptions::default()).unwrap();
    assert_eq!(r.block_rows(), 128);
    let mut sizes = Vec::new();
    while let Some(chunk) = r.next_chunk(1).unwrap() {
        sizes.push(chunk.len());
    }
    assert_eq!(sizes, [vec![128; 7], vec![104]].concat());
}

#[test]
fn streaming_writers_row_by_row_equal_whole_writes() {
    let rec = full_recording(300);
    let columns: Vec<String> = rec.channels().iter().map(|(n, _)| n.to_string()).collect();
    let channels = rec.channels();
    let row = |k: usize| channels.iter().map(|(_, v)| v[k]).collect::<Vec<f64>>();

    let mut w =
        BinaryWriter::new(Vec::new(), &p("log.pmrec"), &rec.metadata, &columns, 64).unwrap();
    for k in 0..rec.len() {
        w.write_row(&row(k)).unwrap();
    }
    assert_eq!(w.finish().unwrap(), bin_bytes(&rec, 64));

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.csv");
    let mut w = RecordingWriter::create(&path, &rec.metadata, &columns).unwrap();
    for k in 0..rec.len() {
        w.write_row(&row(k)).unwrap();
    }
    w.finish().unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), csv_text(&rec));
}

// ---------------------------------------------------------------- CSV reading rules

#[test]
fn columns_in_any_order_blank_lines_spaces_and_a_byte_order_mark() {
    let text = "\u{feff}# pole_pairs = 4 \n\n  vq_ref_v , t_s,iq_a,id_a,omega_e_rad_s,vd_ref_v\n\n 4, 0.5 ,3,2,5,1\n";
    let r = read_csv_str(text, &ReadOptions::default()).unwrap();
    assert_eq!(
        r.metadata,
        vec![("pole_pairs".to_string(), "4".to_string())]
    );
    assert_eq!(
        (
            r.t_s[0],
            r.id_a[0],
            r.iq_a[0],
            r.vd_ref_v[0],
            r.vq_ref_v[0],
            r.omega_e_rad_s[0]
        ),
        (0.5, 2.0, 3.0, 1.0, 4.0, 5.0)
    );
    assert!(r.aux.is_empty() && r.t_magnet_c.is_none());
}

#[test]
fn empty_and_nan_cells_in_optional_and_aux_columns_are_kept_as_nan() {
    let text =
        format!("{MINIMAL_HEADER},t_magnet_c,ambient\n0,1,2,3,4,5,,nan\n1,1,2,3,4,5,30,NaN\n");
    let r = read_csv_str(&text, &ReadOptions::default()).unwrap();
    let m = r.t_magnet_c.unwrap();
    assert!(m[0].is_nan() && m[1] == 30.0);
    assert!(r.aux[0].values.iter().all(|v| v.is_nan()));
}

#[test]
fn speed_rpm_is_converted_with_pole_pairs_from_metadata_or_option() {
    let body = "t_s,id_a,iq_a,vd_ref_v,vq_ref_v,speed_rpm\n0,1,2,3,4,3000\n";
    let from_meta =
        read_csv_str(&format!("# pole_pairs=4\n{body}"), &ReadOptions::default()).unwrap();
    let expected = 3000.0 * 2.0 * PI / 60.0 * 4.0;
    assert!((from_meta.omega_e_rad_s[0] - expected).abs() < 1e-9);
    assert_eq!(from_meta.metadata, vec![("pole_pairs".into(), "4".into())]);

    let opts = ReadOptions {
        pole_pairs: Some(3),
        ..Default::default()
    };
    let from_opt = read_csv_str(body, &opts).unwrap();
    assert!((from_opt.omega_e_rad_s[0] - 3000.0 * 2.0 * PI / 60.0 * 3.0).abs() < 1e-9);
    // The converted recording records the pole pairs it was converted with.
    assert_eq!(from_opt.metadata(recording::POLE_PAIRS_KEY), Some("3"));
    assert!(from_opt.aux.is_empty());

    let e = read_csv_str(body, &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, RecordingError::NoPolePairs { .. }));
    assert!(e.to_string().contains("--pole-pairs"), "{e}");

    let e = read_csv_str(&format!("# pole_pairs=4\n{body}"), &opts).unwrap_err();
    assert!(
        matches!(
            e,
            RecordingError::PolePairsConflict {
                in_file: 4,
                given: 3,
                ..
            }
        ),
        "{e}"
    );

    let e = read_csv_str(
        &format!("# pole_pairs=four\n{body}"),
        &ReadOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("pole_pairs=four"), "{e}");
}

#[test]
fn with_both_speed_columns_the_electrical_one_is_used_and_rpm_kept() {
    let text = "t_s,id_a,iq_a,vd_ref_v,vq_ref_v,speed_rpm,omega_e_rad_s\n0,1,2,3,4,3000,1256\n";
    let r = read_csv_str(text, &ReadOptions::default()).unwrap();
    assert_eq!(r.omega_e_rad_s, vec![1256.0]);
    assert_eq!(r.aux[0].name, "speed_rpm");
    assert_eq!(r.aux[0].values, vec![3000.0]);
}

#[test]
fn paderborn_style_file_reads_with_a_column_mapping() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/paderborn_style.csv");
    let opts = ReadOptions {
        column_map: ColumnMap::parse(&[
            "vd_ref_v=u_d,vq_ref_v=u_q,id_a=i_d,iq_a=i_q*1.2247,speed_rpm=motor_speed",
            "t_magnet_c=pm,t_winding_c=stator_winding,t_coolant_c=coolant",
        ])
        .unwrap(),
        pole_pairs: Some(4),
        sample_period_s: Some(0.5),
        salvage: false,
        ..ReadOptions::default()
    };
    let r = recording::read(&path, &opts).unwrap();
    assert_eq!(r.len(), 6);
    assert_eq!(r.t_s, vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5]);
    assert_eq!(r.vq_ref_v[2], 10.212349);
    assert_eq!(r.vd_ref_v[3], -15.092391);
    assert_eq!(r.id_a[5], -58.190144);
    assert_eq!(r.iq_a[5], 121.664703 * 1.2247);
    assert!((r.omega_e_rad_s[5] - 1512.366943 * 2.0 * PI / 60.0 * 4.0).abs() < 1e-9);
    assert_eq!(r.t_magnet_c.as_ref().unwrap()[0], 24.554214);
    assert_eq!(r.t_winding_c.as_ref().unwrap()[1], 19.092390);
    assert_eq!(r.t_coolant_c.as_ref().unwrap()[4], 18.857002);
    let aux: Vec<&str> = r.aux.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(
        aux,
        [
            "stator_tooth",
            "stator_yoke",
            "ambient",
            "torque",
            "profile_id"
        ]
    );
    assert_eq!(r.aux[4].values, vec![17.0; 6]);

    // Without the mapping, the error says which column is missing and how to map it.
    let e = recording::read(&path, &ReadOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("paderborn_style.csv") && msg.contains("`t_s`"),
        "{msg}"
    );
    assert!(msg.contains("u_q, coolant"), "{msg}");
}

#[test]
fn sample_period_conflicts_with_a_time_column() {
    let text = format!("{MINIMAL_HEADER}\n0,1,2,3,4,5\n");
    let opts = ReadOptions {
        sample_period_s: Some(0.5),
        ..Default::default()
    };
    let e = read_csv_str(&text, &opts).unwrap_err();
    assert!(e.to_string().contains("drop the sample period"), "{e}");
}

// ---------------------------------------------------------------- CSV errors

#[test]
fn each_missing_required_column_is_named() {
    let all = [
        "t_s",
        "id_a",
        "iq_a",
        "vd_ref_v",
        "vq_ref_v",
        "omega_e_rad_s",
    ];
    for missing in all {
        let header: Vec<&str> = all.iter().copied().filter(|c| *c != missing).collect();
        let text = format!(
            "{}\n{}\n",
            header.join(","),
            vec!["1"; header.len()].join(",")
        );
        let e = read_csv_str(&text, &ReadOptions::default()).unwrap_err();
        let RecordingError::MissingColumn { column, .. } = &e else {
            panic!("{e}");
        };
        assert!(column.contains(missing), "{e}");
        assert!(
            e.to_string().starts_with("bench.csv: required column"),
            "{e}"
        );
        assert!(e.to_string().contains("--columns"), "{e}");
    }
}

#[test]
fn bad_number_names_file_line_and_column() {
    let text = format!("# a=b\n\n{MINIMAL_HEADER},ambient\n0,1,2,3,4,5,6\n1,1,2,3,4,5,hot\n");
    let e = read_csv_str(&text, &ReadOptions::default()).unwrap_err();
    match &e {
        RecordingError::BadNumber {
            location,
            column,
            text,
            ..
        } => {
            assert_eq!(*location, Location::Line(5));
            assert_eq!(column, "ambient");
            assert_eq!(text, "hot");
        }
        _ => panic!("{e}"),
    }
    assert_eq!(
        e.to_string(),
        "bench.csv: line 5, column `ambient`: `hot` is not a number; fix the cell (numbers like 12.5, -3e-4, NaN)"
    );
}

#[test]
fn bad_number_in_a_mapped_column_names_both_names() {
    let text = "t_s,i_d,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s\n0,x,2,3,4,5\n";
    let opts = ReadOptions {
        column_map: ColumnMap::parse(&["id_a=i_d"]).unwrap(),
        ..Default::default()
    };
    let e = read_csv_str(text, &opts).unwrap_err();
    assert!(
        e.to_string()
            .contains("line 2, column `i_d (read as id_a)`"),
        "{e}"
    );
}

#[test]
fn empty_nan_or_infinite_required_cells_are_errors() {
    for (cell, what) in [
        ("", "empty cell"),
        ("NaN", "NaN"),
        ("-inf", "infinite value"),
    ] {
        let text = format!("{MINIMAL_HEADER}\n0,1,2,3,4,5\n1,1,{cell},3,4,5\n");
        let e = read_csv_str(&text, &ReadOptions::default()).unwrap_err();
        match &e {
            RecordingError::MissingValue {
                location,
                column,
                what: w,
                ..
            } => {
                assert_eq!(
                    (location, column.as_str(), *w),
                    (&Location::Line(3), "iq_a", what)
                );
            }
            _ => panic!("{e}"),
        }
    }
}

#[test]
fn non_increasing_time_names_the_line() {
    for t in ["0.1", "0.05"] {
        let text =
            format!("# k=v\n{MINIMAL_HEADER}\n0.0,1,2,3,4,5\n0.1,1,2,3,4,5\n\n{t},1,2,3,4,5\n");
        let e = read_csv_str(&text, &ReadOptions::default()).unwrap_err();
        let RecordingError::NonIncreasingTime {
            location,
            t_s,
            previous_t_s,
            ..
        } = &e
        else {
            panic!("{e}");
        };
        assert_eq!((location, *previous_t_s), (&Location::Line(6), 0.1));
        assert_eq!(t_s.to_string(), t);
        assert!(
            e.to_string()
                .contains(&format!("bench.csv: line 6: t_s = {t} does not increase")),
            "{e}"
        );
    }
}

#[test]
fn increasing_time_with_a_gap_is_accepted() {
    let text = format!("{MINIMAL_HEADER}\n0.0,1,2,3,4,5\n0.1,1,2,3,4,5\n100,1,2,3,4,5\n");
    assert_eq!(
        read_csv_str(&text, &ReadOptions::default()).unwrap().len(),
        3
    );
}

#[test]
fn wrong_cell_count_names_the_line() {
    let text = format!("{MINIMAL_HEADER}\n0,1,2,3,4,5\n1,1,2,3,4\n");
    let e = read_csv_str(&text, &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            RecordingError::FieldCount {
                location: Location::Line(3),
                line_fields: 5,
                header_fields: 6,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn comment_after_the_header_is_an_error_not_a_skipped_line() {
    let text = format!("{MINIMAL_HEADER}\n0,1,2,3,4,5\n# late\n");
    let e = read_csv_str(&text, &ReadOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("line 3") && e.to_string().contains("before the header"),
        "{e}"
    );
}

#[test]
fn header_problems() {
    let opts = ReadOptions::default();
    let e = read_csv_str("# only metadata\n\n", &opts).unwrap_err();
    assert!(matches!(e, RecordingError::NoHeader { .. }), "{e}");
    let e = read_csv_str("t_s;id_a;iq_a\n", &opts).unwrap_err();
    assert!(e.to_string().contains("separated by `;`"), "{e}");
    let e = read_csv_str(&format!("{MINIMAL_HEADER},t_s\n"), &opts).unwrap_err();
    assert!(e.to_string().contains("`t_s` appears twice"), "{e}");
    let e = read_csv_str(&format!("{MINIMAL_HEADER},\n"), &opts).unwrap_err();
    assert!(
        e.to_string().contains("column 7 of the header has no name"),
        "{e}"
    );
    let e = read_csv_str(&format!("{MINIMAL_HEADER}\n\"0,1,2,3,4,5\n"), &opts).unwrap_err();
    assert!(e.to_string().starts_with("bench.csv: line 2"), "{e}");
}

#[test]
fn non_utf8_cell_is_a_bad_number() {
    let mut bytes = format!("{MINIMAL_HEADER}\n0,1,2,3,4,").into_bytes();
    bytes.extend_from_slice(&[0xff, b'\n']);
    let e = read_csv(&bytes[..], &p("x.csv"), &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            RecordingError::BadNumber {
                location: Location::Line(2),
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn column_mapping_errors() {
    for (entry, needle) in [
        ("vq_ref_v", "no `=`"),
        ("=u_q", "target column name is empty"),
        ("vq_ref_v=", "source column name is empty"),
        ("vq_ref_v=u_q*x", "`x` is not a number"),
        ("vq_ref_v=u_q*0", "non-zero"),
    ] {
        let e = ColumnMap::parse(&[entry]).unwrap_err();
        assert!(e.to_string().contains(needle), "{entry}: {e}");
        assert!(e.to_string().contains("TARGET=SOURCE"), "{e}");
    }
    let text = format!("{MINIMAL_HEADER},u_q\n0,1,2,3,4,5,6\n");
    let read = |entries: &[&str]| {
        let opts = ReadOptions {
            column_map: ColumnMap::parse(entries).unwrap(),
            ..Default::default()
        };
        read_csv_str(&text, &opts)
    };
    let e = read(&["vq_ref_v=nope"]).unwrap_err();
    assert!(
        matches!(e, RecordingError::MappedColumnNotFound { .. }),
        "{e}"
    );
    assert!(e.to_string().contains("`vq_ref_v=nope`"), "{e}");
    let e = read(&["vq_ref_v=u_q"]).unwrap_err();
    assert!(
        e.to_string()
            .contains("`vq_ref_v` and `u_q` would both be read as `vq_ref_v`"),
        "{e}"
    );
    let e = read(&["a=u_q", "b=u_q"]).unwrap_err();
    assert!(e.to_string().contains("source column `u_q` twice"), "{e}");
    let e = read(&["a=u_q", "a=t_s"]).unwrap_err();
    assert!(e.to_string().contains("target `a` twice"), "{e}");
    // A rename of an aux channel, and a swap, both work.
    let r = read(&["vq_ref_v=u_q", "u_q=vq_ref_v"]).unwrap();
    assert_eq!(
        (r.vq_ref_v[0], r.aux[0].name.as_str(), r.aux[0].values[0]),
        (6.0, "u_q", 4.0)
    );
}

// ---------------------------------------------------------------- binary errors

#[test]
fn truncation_at_any_length_is_an_error_and_salvage_keeps_whole_blocks() {
    let rec = full_recording(100);
    let bytes = bin_bytes(&rec, 16);
    let salvage = ReadOptions {
        salvage: true,
        ..Default::default()
    };
    let header_len = 16 + u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize + 4;
    // Where each block ends, and the rows before each block.
    let n_ch = rec.channels().len();
    let (mut ends, mut rows_before) = (vec![header_len], vec![0usize]);
    for rows in [16, 16, 16, 16, 16, 16, 4] {
        ends.push(ends.last().unwrap() + 12 + rows * n_ch * 8 + 4);
        rows_before.push(rows_before.last().unwrap() + rows);
    }
    assert_eq!(ends[7] + 16, bytes.len());
    for len in 0..bytes.len() {
        let cut = &bytes[..len];
        let e = read_bin(cut, &ReadOptions::default()).unwrap_err();
        let RecordingError::Truncated {
            first_bad_row,
            part,
            ..
        } = &e
        else {
            panic!("cut at {len}: {e}");
        };
        assert!(e.to_string().starts_with("cap.pmrec: truncated"), "{e}");
        if len < header_len {
            assert_eq!(part, "the header");
            continue;
        }
        let whole_blocks = ends[1..].iter().filter(|&&end| end <= len).count();
        let rows = rows_before[whole_blocks];
        assert_eq!(*first_bad_row as usize, rows, "cut at {len}: {e}");
        if len == ends[whole_blocks] || whole_blocks == 7 {
            assert!(part.contains("end marker"), "cut at {len}: {e}");
        } else {
            assert!(
                part.contains(&format!("block {whole_blocks}")),
                "cut at {len}: {e}"
            );
        }
        let kept = read_bin(cut, &salvage).unwrap();
        assert_eq!(kept.len(), rows);
        assert_eq!(kept.t_s[..], rec.t_s[..rows]);
    }
}

#[test]
fn a_flipped_byte_anywhere_is_detected() {
    let rec = full_recording(40);
    let bytes = bin_bytes(&rec, 16);
    for i in 0..bytes.len() {
        let mut damaged = bytes.clone();
        damaged[i] ^= 0x10;
        assert!(
            read_bin(&damaged, &ReadOptions::default()).is_err(),
            "flip at byte {i} went unnoticed"
        );
    }
}

#[test]
fn corrupted_block_names_block_and_rows() {
    let rec = full_recording(100);
    let mut bytes = bin_bytes(&rec, 16);
    let header_len = 16 + u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize + 4;
    let block_len = 12 + 16 * rec.channels().len() * 8 + 4;
    bytes[header_len + 2 * block_len + 100] ^= 1;
    let e = read_bin(&bytes, &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(&e, RecordingError::CorruptBlock { block: 2, rows, .. } if *rows == (32..48)),
        "{e}"
    );
    assert!(
        e.to_string().contains("block 2 (rows 32..48)") && e.to_string().contains("CRC"),
        "{e}"
    );
    assert!(
        e.to_string().contains("the 32 rows before it are intact"),
        "{e}"
    );
    let salvage = ReadOptions {
        salvage: true,
        ..Default::default()
    };
    assert_eq!(read_bin(&bytes, &salvage).unwrap().len(), 32);
}

#[test]
fn wrong_magic_and_wrong_version() {
    let rec = full_recording(10);
    let mut bytes = bin_bytes(&rec, 16);
    assert_eq!(bytes[..8], MAGIC);
    let csv = csv_text(&rec);
    let e = read_bin(csv.as_bytes(), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, RecordingError::BadMagic { .. }), "{e}");
    assert!(
        e.to_string().contains("CSV file with the wrong extension"),
        "{e}"
    );

    bytes[8..12].copy_from_slice(&2u32.to_le_bytes());
    let e = read_bin(&bytes, &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            RecordingError::UnsupportedVersion {
                found: 2,
                supported: 1,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn trailing_bytes_after_the_end_marker_are_an_error() {
    let mut bytes = bin_bytes(&full_recording(10), 16);
    bytes.push(0);
    let e = read_bin(&bytes, &ReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("bytes follow the end marker"), "{e}");
}

#[test]
fn unfinished_logger_file_is_rejected_and_salvaged() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("log.pmrec");
    let rec = full_recording(200_000);
    let columns: Vec<String> = rec.channels().iter().map(|(n, _)| n.to_string()).collect();
    {
        let mut w = RecordingWriter::create(&path, &rec.metadata, &columns).unwrap();
        w.write_recording(&rec).unwrap();
        // Dropped without finish(): the logger "crashed".
    }
    let e = recording::read(&path, &ReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("the writer did not finish"), "{e}");
    let salvage = ReadOptions {
        salvage: true,
        ..Default::default()
    };
    let kept = recording::read(&path, &salvage).unwrap();
    assert_eq!(kept.len(), 3 * 65_536);
    let mut reader = RecordingReader::open(&path, &salvage).unwrap();
    let mut rows = 0;
    while let Some(chunk) = reader.next_chunk(1 << 16).unwrap() {
        rows += chunk.len();
    }
    assert_eq!(rows, kept.len());
    let why = reader.salvaged().expect("salvage is reported").to_string();
    assert!(why.contains("end marker after block 2"), "{why}");
    assert_eq!(kept.vq_ref_v[..], rec.vq_ref_v[..kept.len()]);
}

#[test]
fn binary_values_are_checked_like_csv_values() {
    // A binary file written by another tool may hold what our writer refuses.
    let columns: Vec<String> = MINIMAL_HEADER.split(',').map(String::from).collect();
    let mut w = BinaryWriter::new(Vec::new(), &p("x.pmrec"), &[], &columns, 4).unwrap();
    for k in 0..6 {
        w.write_row(&[k as f64, 1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
    }
    let mut bytes = w.finish().unwrap();
    // Overwrite t_s of row 5 (block 1, its second row) with 0.5 and fix the CRC.
    let header_len = 16 + u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize + 4;
    let block_len = 12 + 4 * 6 * 8 + 4;
    let b1 = header_len + block_len;
    bytes[b1 + 12 + 8..b1 + 12 + 16].copy_from_slice(&0.5f64.to_le_bytes());
    let crc = crc32(&bytes[b1..b1 + 12 + 2 * 6 * 8]);
    let blk_end = b1 + 12 + 2 * 6 * 8;
    bytes[blk_end..blk_end + 4].copy_from_slice(&crc.to_le_bytes());
    let e = read_bin(&bytes, &ReadOptions::default()).unwrap_err();
    assert!(
        e.to_string()
            .contains("block 1 (rows 4..6), row 5: t_s = 0.5 does not increase"),
        "{e}"
    );
}

fn crc32(bytes: &[u8]) -> u32 {
    // The reflected CRC-32 (IEEE) that the format uses, written out so that this test
    // does not rely on the implementation it checks.
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

// ---------------------------------------------------------------- writer checks

#[test]
fn writers_refuse_what_readers_would_reject() {
    let mut rec = full_recording(10);
    rec.iq_a[4] = f64::NAN;
    for name in ["w.csv", "w.pmrec"] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        let e = recording::write(&path, &rec).unwrap_err();
        assert!(
            matches!(&e, RecordingError::MissingValue { location: Location::Row(4), column, .. } if column == "iq_a"),
            "{e}"
        );
        assert!(!path.exists(), "a rejected recording left a file");
        assert!(
            std::fs::read_dir(dir.path()).unwrap().next().is_none(),
            "a .partial was left"
        );
    }
    let mut rec = full_recording(10);
    rec.t_s[7] = rec.t_s[6];
    let e = write_binary(Vec::new(), &p("w.pmrec"), &rec, 4).unwrap_err();
    assert!(
        matches!(
            e,
            RecordingError::NonIncreasingTime {
                location: Location::Row(7),
                ..
            }
        ),
        "{e}"
    );

    let mut rec = full_recording(10);
    rec.aux[0].values.pop();
    let e = write_csv(Vec::new(), &p("w.csv"), &rec).unwrap_err();
    assert!(e.to_string().contains("ambient"), "{e}");

    let mut rec = full_recording(3);
    rec.aux[0].name = "a,b".into();
    assert!(write_csv(Vec::new(), &p("w.csv"), &rec).is_err());
    let mut rec = full_recording(3);
    rec.metadata.push(("k".into(), "two\nlines".into()));
    assert!(write_binary(Vec::new(), &p("w.pmrec"), &rec, 4).is_err());
    let mut rec = full_recording(3);
    rec.metadata.push((String::new(), "x=y".into()));
    assert!(write_csv(Vec::new(), &p("w.csv"), &rec).is_err());

    let columns: Vec<String> = ["t_s", "id_a"].map(String::from).to_vec();
    let e = BinaryWriter::new(Vec::new(), &p("w.pmrec"), &[], &columns, 4)
        .err()
        .unwrap();
    assert!(matches!(e, RecordingError::MissingColumn { .. }), "{e}");
}

// ---------------------------------------------------------------- properties

fn arb_recording() -> impl Strategy<Value = Recording> {
    let finite = prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO;
    let any_f64 = prop::num::f64::ANY;
    (
        0usize..200,
        0usize..4,
        prop::collection::vec(any::<bool>(), 7),
    )
        .prop_flat_map(move |(rows, n_aux, present)| {
            let col = move |s: BoxedStrategy<f64>| prop::collection::vec(s, rows);
            (
                prop::collection::vec(1e-9f64..10.0, rows),
                prop::collection::vec(col(finite.boxed()), 5),
                prop::collection::vec(col(any_f64.boxed()), 7),
                prop::collection::vec(col(any_f64.boxed()), n_aux),
                prop::collection::vec(("[a-z_]{1,8}", "[ -~]{0,12}"), 0..4),
                Just(present),
            )
        })
        .prop_map(|(dt, req, opt, aux, meta, present)| {
            let mut t = 0.0;
            let t_s = dt
                .iter()
                .map(|d| {
                    t += d;
                    t
                })
                .collect();
            let o = |k: usize| present[k].then(|| opt[k].clone());
            Recording {
                metadata: meta
                    .into_iter()
                    .map(|(k, v)| (k, v.trim().to_string()))
                    .collect(),
                t_s,
                id_a: req[0].clone(),
                iq_a: req[1].clone(),
                vd_ref_v: req[2].clone(),
                vq_ref_v: req[3].clone(),
                omega_e_rad_s: req[4].clone(),
                id_ref_a: o(0),
                iq_ref_a: o(1),
                theta_e_rad: o(2),
                vdc_v: o(3),
                t_magnet_c: o(4),
                t_winding_c: o(5),
                t_coolant_c: o(6),
                aux: aux
                    .into_iter()
                    .enumerate()
                    .map(|(k, values)| AuxChannel {
                        name: format!("aux{k}"),
                        values,
                    })
                    .collect(),
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn random_recordings_survive_the_binary_format(rec in arb_recording(), block_rows in 1u32..64) {
        let back = read_bin(&bin_bytes(&rec, block_rows), &ReadOptions::default()).unwrap();
        // NaN payloads too: the binary format keeps every bit.
        prop_assert_eq!(rec.channels().len(), back.channels().len());
        for ((_, a), (_, b)) in rec.channels().iter().zip(back.channels().iter()) {
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(a), bits(b));
        }
        prop_assert_eq!(&rec.metadata, &back.metadata);
    }

    #[test]
    fn random_recordings_survive_the_csv_format(rec in arb_recording()) {
        assert_same(&rec, &read_csv_str(&csv_text(&rec), &ReadOptions::default()).unwrap());
    }
}

#[test]
fn quoted_cells_are_unquoted_and_may_hold_commas() {
    let text = "\"t_s\",id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s,\"speed, \"\"filtered\"\"\"\r\n\"0.5\", 1 ,2,3,4,5, \"6\" \r\n";
    let r = read_csv_str(text, &ReadOptions::default()).unwrap();
    assert_eq!(r.t_s, vec![0.5]);
    assert_eq!(r.aux[0].name, "speed, \"filtered\"");
    assert_eq!(r.aux[0].values, vec![6.0]);
    let e = read_csv_str(
        &format!("{MINIMAL_HEADER}\n\"0\"x,1,2,3,4,5\n"),
        &ReadOptions::default(),
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .contains("line 2, column `t_s`: `0x` is not a number"),
        "{e}"
    );
}
