//! Bad rows are samples, not files: a row with NaN, an empty cell or an
//! out-of-range value is one `BAD_INPUT` output row of `pmtemp estimate` and is dropped
//! from its segment (and counted) by `calibrate` and `diagnose`; a row that cannot be
//! read stops the command with file, line and column, unless `--skip-bad-rows`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pmtemp_service::workflow::input::InputCounts;
use pmtemp_shared::flags;

fn pmtemp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pmtemp"))
        .args(args)
        .output()
        .expect("run pmtemp")
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "pmtemp failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A short simulator recording as CSV lines (metadata and header first).
fn simulated(dir: &Path, scenario: &str, duration_s: &str) -> Vec<String> {
    let path = dir.join(format!("{scenario}.csv"));
    ok(&pmtemp(&[
        "simulate",
        "--scenario",
        scenario,
        "--duration",
        duration_s,
        "--out",
        path.to_str().unwrap(),
    ]));
    std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}

/// Index of the header line and of column `name` in it.
fn column(lines: &[String], name: &str) -> (usize, usize) {
    let h = lines.iter().position(|l| !l.starts_with('#')).unwrap();
    let c = lines[h].split(',').position(|c| c == name).unwrap();
    (h, c)
}

fn set_cell(line: &str, col: usize, text: &str) -> String {
    let mut cells: Vec<&str> = line.split(',').collect();
    cells[col] = text;
    cells.join(",")
}

fn write(dir: &Path, name: &str, lines: &[String]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    p
}

/// `pmtemp estimate --json` over `data`: the summary and the output rows' flags.
fn estimate(data: &Path, extra: &[&str]) -> (serde_json::Value, Vec<u32>) {
    let out = data.with_extension("est.csv");
    let mut args = vec![
        "estimate",
        "--tables",
        "builtin",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let summary: serde_json::Value = serde_json::from_str(&ok(&pmtemp(&args))).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let f = header.iter().position(|h| *h == "flags").unwrap();
    let flags = lines
        .map(|l| l.split(',').nth(f).unwrap().parse().unwrap())
        .collect();
    (summary, flags)
}

#[test]
fn nan_empty_and_out_of_range_rows_are_bad_input_samples_one_output_row_each() {
    let dir = tempfile::tempdir().unwrap();
    let mut lines = simulated(dir.path(), "steps-2k", "4");
    let (h, vq) = column(&lines, "vq_ref_v");
    let (_, id) = column(&lines, "id_a");
    let (_, w) = column(&lines, "omega_e_rad_s");
    let rows = lines.len() - h - 1;
    // Data rows 3000, 3001 and 3002 (0-based): NaN, an empty cell, a value no inverter
    // gives; and an infinite speed.
    let bad = [3000, 3001, 3002, 3003];
    lines[h + 1 + bad[0]] = set_cell(&lines[h + 1 + bad[0]], vq, "NaN");
    lines[h + 1 + bad[1]] = set_cell(&lines[h + 1 + bad[1]], id, "");
    lines[h + 1 + bad[2]] = set_cell(&lines[h + 1 + bad[2]], vq, "1e9");
    lines[h + 1 + bad[3]] = set_cell(&lines[h + 1 + bad[3]], w, "inf");
    let data = write(dir.path(), "bad.csv", &lines);
    let (summary, flags) = estimate(&data, &[]);
    assert_eq!(flags.len(), rows, "one output row per input row");
    assert_eq!(summary["rows"], rows);
    for r in bad {
        assert!(
            flags[r] & flags::BAD_INPUT != 0,
            "row {r}: flags {:#x}",
            flags[r]
        );
    }
    assert!(flags[2999] & flags::BAD_INPUT == 0);
    // NaN, the empty cell and inf are bad values; 1e9 is finite but out of range.
    assert_eq!(summary["input_rows"]["bad_value_rows"], 3);
    assert_eq!(summary["input_rows"]["bad_input_samples"], 4);
    assert_eq!(summary["input_rows"]["skipped_rows"], 0);
}

#[test]
fn unreadable_rows_stop_with_line_and_column_or_are_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let mut lines = simulated(dir.path(), "steps-2k", "2");
    let (h, vq) = column(&lines, "vq_ref_v");
    let rows = lines.len() - h - 1;
    lines[h + 1 + 100] = set_cell(&lines[h + 1 + 100], vq, "12.5V");
    let text_in_number = write(dir.path(), "text.csv", &lines);
    let out = pmtemp(&[
        "estimate",
        "--tables",
        "builtin",
        "--data",
        text_in_number.to_str().unwrap(),
        "--out",
        dir.path().join("e.csv").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let line = h + 1 + 100 + 1; // 1-based file line
    assert!(
        err.contains(&format!(
            "text.csv: line {line}, column `vq_ref_v`: `12.5V` is not a number"
        )),
        "{err}"
    );
    let (summary, flags) = estimate(&text_in_number, &["--skip-bad-rows"]);
    assert_eq!(flags.len(), rows - 1);
    assert_eq!(summary["input_rows"]["skipped_rows"], 1);
    assert!(
        summary["input_rows"]["first_skipped"]
            .as_str()
            .unwrap()
            .contains(&format!("line {line}")),
        "{summary}"
    );

    // A row with a cell too many.
    let mut lines2 = lines.clone();
    lines2[h + 1 + 100] = lines[h + 2 + 100].clone() + ",7";
    lines2.remove(h + 2 + 100);
    let wrong_count = write(dir.path(), "count.csv", &lines2);
    let out = pmtemp(&[
        "estimate",
        "--tables",
        "builtin",
        "--data",
        wrong_count.to_str().unwrap(),
        "--out",
        dir.path().join("e.csv").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("count.csv: line {line}: ")), "{err}");
    assert!(err.contains("cells, but the header has"), "{err}");
    let (summary, flags) = estimate(&wrong_count, &["--skip-bad-rows"]);
    assert_eq!(flags.len(), rows - 2);
    assert_eq!(summary["input_rows"]["skipped_rows"], 1);
}

#[test]
fn calibration_drops_bad_rows_from_their_segment_and_counts_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut lines = simulated(dir.path(), "staircase-30", "12");
    let clean = write(dir.path(), "clean.csv", &lines);
    let (h, vq) = column(&lines, "vq_ref_v");
    // One NaN in the middle of a hold, one empty speed cell.
    let (_, w) = column(&lines, "omega_e_rad_s");
    lines[h + 1 + 20_000] = set_cell(&lines[h + 1 + 20_000], vq, "NaN");
    lines[h + 1 + 30_000] = set_cell(&lines[h + 1 + 30_000], w, "");
    let bad = write(dir.path(), "bad.csv", &lines);
    let motor = pmtemp_service::workflow::calibrate::load_motor(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/default-motor.toml"),
    )
    .unwrap();
    let args = pmtemp_service::workflow::input::InputArgs::default();
    let opts = args.read_options(motor.pole_pairs).unwrap();
    let detect = |p: &Path| {
        let mut counts = InputCounts::default();
        let s =
            pmtemp_service::workflow::calibrate::detect_file(p, &opts, &motor, true, &mut counts)
                .unwrap();
        (s, counts)
    };
    let (before, c0) = detect(&clean);
    let (after, c1) = detect(&bad);
    assert_eq!(c0.bad_value_rows, 0);
    assert_eq!(c1.bad_value_rows, 2);
    // The same segments, two of them one row shorter: nothing else is lost.
    assert_eq!(
        before.report.segments.len(),
        after.report.segments.len(),
        "segments"
    );
    let samples = |r: &pmtemp_tables::calibration::RecordingSegments| -> usize {
        r.report
            .segments
            .iter()
            .map(|s| s.end_row - s.first_row)
            .sum()
    };
    assert!(samples(&before) - samples(&after) <= 2);
    assert!(
        after
            .report
            .segments
            .iter()
            .all(|s| s.means.iter().all(|v| v.is_finite()))
    );
}

#[test]
fn diagnose_counts_the_bad_rows_it_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let mut lines = simulated(dir.path(), "validate-vdc", "20");
    let (h, vq) = column(&lines, "vq_ref_v");
    lines[h + 1 + 40_000] = set_cell(&lines[h + 1 + 40_000], vq, "NaN");
    let bad = write(dir.path(), "bad.csv", &lines);
    let out = ok(&pmtemp(&[
        "diagnose",
        "--tables",
        "builtin",
        "--data",
        bad.to_str().unwrap(),
        "--out",
        dir.path().join("t.pmtt").to_str().unwrap(),
        "--json",
        "--quiet",
    ]));
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["input_rows"]["bad_value_rows"], 1, "{summary}");
}
