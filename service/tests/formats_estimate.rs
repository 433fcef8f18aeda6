//! One simulator recording as CSV, as Parquet written by pyarrow and as MDF4 written by
//! asammdf (`recording/tests/fixtures/`, see `make_fixtures.py` there) gives
//! byte-identical `pmtemp estimate` output, and `pmtemp convert` goes to Parquet and
//! back without changing a byte of the CSV.

use std::path::{Path, PathBuf};
use std::process::Command;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../recording/tests/fixtures")
        .join(name)
}

fn pmtemp(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_pmtemp"))
        .args(args)
        .output()
        .expect("run pmtemp");
    assert!(
        out.status.success(),
        "pmtemp {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn estimate(data: &Path, out: &Path) -> Vec<u8> {
    pmtemp(&[
        "estimate",
        "--tables",
        "builtin",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    std::fs::read(out).unwrap()
}

#[test]
fn csv_parquet_and_mdf4_of_one_recording_give_byte_identical_estimates() {
    let dir = tempfile::tempdir().unwrap();
    let csv = estimate(&fixture("sim.csv"), &dir.path().join("csv.csv"));
    let parquet = estimate(&fixture("sim.parquet"), &dir.path().join("pq.csv"));
    let mf4 = estimate(&fixture("sim.mf4"), &dir.path().join("mf4.csv"));
    assert_eq!(csv.iter().filter(|&&b| b == b'\n').count(), 2001);
    assert!(csv == parquet, "Parquet estimate differs from CSV");
    assert!(csv == mf4, "MDF4 estimate differs from CSV");
}

#[test]
fn convert_to_parquet_and_back_keeps_the_csv() {
    let dir = tempfile::tempdir().unwrap();
    let (pq, back, direct) = (
        dir.path().join("r.parquet"),
        dir.path().join("back.csv"),
        dir.path().join("direct.csv"),
    );
    let src = fixture("sim.csv");
    pmtemp(&["convert", src.to_str().unwrap(), pq.to_str().unwrap()]);
    pmtemp(&["convert", pq.to_str().unwrap(), back.to_str().unwrap()]);
    pmtemp(&["convert", src.to_str().unwrap(), direct.to_str().unwrap()]);
    assert_eq!(
        std::fs::read(&back).unwrap(),
        std::fs::read(&direct).unwrap()
    );
    // And MDF4 converts to Parquet like any other input.
    let m = dir.path().join("m.parquet");
    pmtemp(&[
        "convert",
        fixture("sim.mf4").to_str().unwrap(),
        m.to_str().unwrap(),
    ]);
}
