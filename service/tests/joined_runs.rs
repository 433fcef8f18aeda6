//! Two bench runs joined into one recording across a logger gap, the magnet 40 K
//! colder (or warmer) in the second: the estimator must notice that its state no
//! longer fits, say so (`INCONSISTENT`), never call a wrong estimate `VALID`, and be
//! `VALID` again soon after. The runs are simulated with the default motor and
//! estimated with the built-in tables, by the same commands a user runs.

use std::path::{Path, PathBuf};
use std::process::Command;

use pmtemp_shared::flags;

fn pmtemp(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_pmtemp"))
        .args(args)
        .output()
        .expect("run pmtemp");
    assert!(
        out.status.success(),
        "pmtemp {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A steady run at 2400 min⁻¹ with the magnet held at `magnet_c`.
fn simulate_run(dir: &Path, name: &str, magnet_c: f64, seed: u64) -> PathBuf {
    let scenario = dir.join(format!("{name}.toml"));
    std::fs::write(
        &scenario,
        format!(
            "name = \"{name}\"\nseed = {seed}\nsample_rate_hz = 10000\n\
             [thermal]\ntime_scale = 1\ncoolant_c = 40\nmagnet_c = {magnet_c}\n\
             initial_winding_c = {magnet_c}\nheatsink_c = 40\n\
             [[steps]]\nlabel = \"steady\"\nspeed_rpm = 2400\nid_a = [-40, -20]\n\
             iq_a = [60, 90]\nhold_s = 1.0\nspeed_ramp_s = 0.3\n"
        ),
    )
    .unwrap();
    let out = dir.join(format!("{name}.csv"));
    pmtemp(&[
        "simulate",
        "--scenario",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    out
}

/// Rows of a recording CSV: comment lines, the header and the data lines.
struct Csv {
    comments: Vec<String>,
    header: String,
    rows: Vec<Vec<String>>,
}

fn read_csv(path: &Path) -> Csv {
    let text = std::fs::read_to_string(path).unwrap();
    let mut comments = Vec::new();
    let mut lines = text.lines();
    let header = loop {
        let line = lines.next().expect("a header");
        if line.starts_with('#') {
            comments.push(line.to_string());
        } else {
            break line.to_string();
        }
    };
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    Csv {
        comments,
        header,
        rows,
    }
}

fn column(csv: &Csv, name: &str) -> usize {
    csv.header
        .split(',')
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("no column {name} in {}", csv.header))
}

/// `first` then `second` shifted to start `gap_s` after the end of `first`.
fn join(first: &Path, second: &Path, gap_s: f64, out: &Path) -> f64 {
    let a = read_csv(first);
    let b = read_csv(second);
    let t = column(&a, "t_s");
    let end_s: f64 = a.rows.last().unwrap()[t].parse().unwrap();
    let jump_s = end_s + gap_s;
    let mut text = a.comments.join("\n") + "\n" + &a.header + "\n";
    for row in &a.rows {
        text += &row.join(",");
        text.push('\n');
    }
    for row in &b.rows {
        let mut row = row.clone();
        let t_s: f64 = row[t].parse().unwrap();
        row[t] = format!("{}", t_s + jump_s);
        text += &row.join(",");
        text.push('\n');
    }
    std::fs::write(out, text).unwrap();
    jump_s
}

/// What the estimates after the jump show.
#[derive(Debug)]
struct AfterJump {
    /// VALID estimates off by more than max(3σ, 2 °C), in the whole recording.
    wrong_valid: usize,
    /// Time from the jump to the first `INCONSISTENT`, s (NaN: never).
    flagged_after_s: f64,
    /// Time from the jump until the estimate is `VALID` and right again, s.
    valid_again_after_s: f64,
}

fn score(recording: &Path, estimates: &Path, jump_s: f64) -> AfterJump {
    let rec = read_csv(recording);
    let est = read_csv(estimates);
    assert_eq!(rec.rows.len(), est.rows.len());
    let (truth, t) = (column(&rec, "t_magnet_c"), column(&rec, "t_s"));
    let (value, sigma, bits) = (
        column(&est, "t_magnet_est_c"),
        column(&est, "uncertainty_c"),
        column(&est, "flags"),
    );
    let mut wrong_valid = 0;
    let mut flagged_after_s = f64::NAN;
    let mut valid_again_after_s = f64::NAN;
    for (r, e) in rec.rows.iter().zip(&est.rows) {
        let t_s: f64 = r[t].parse().unwrap();
        let f: u32 = e[bits].parse().unwrap();
        let (Ok(v), Ok(s)) = (e[value].parse::<f64>(), e[sigma].parse::<f64>()) else {
            continue;
        };
        let error = v - r[truth].parse::<f64>().unwrap();
        let valid = f & flags::VALID != 0;
        if valid && error.abs() > (3.0 * s).max(2.0) {
            wrong_valid += 1;
        }
        if t_s >= jump_s {
            if f & flags::INCONSISTENT != 0 && flagged_after_s.is_nan() {
                flagged_after_s = t_s - jump_s;
            }
            if valid && error.abs() <= 2.0 * s && valid_again_after_s.is_nan() {
                valid_again_after_s = t_s - jump_s;
            }
        }
    }
    AfterJump {
        wrong_valid,
        flagged_after_s,
        valid_again_after_s,
    }
}

#[test]
fn a_jump_across_a_gap_is_flagged_never_valid_and_recovered_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let warm = simulate_run(dir.path(), "warm", 80.0, 11);
    let cold = simulate_run(dir.path(), "cold", 40.0, 12);
    for (first, second, gap_s) in [
        (&warm, &cold, 0.1),
        (&cold, &warm, 2.0),
        (&warm, &cold, 10.0),
    ] {
        let joined = dir.path().join(format!("joined-{gap_s}.csv"));
        let jump_s = join(first, second, gap_s, &joined);
        let est = dir.path().join(format!("est-{gap_s}.csv"));
        pmtemp(&[
            "estimate",
            "--tables",
            "builtin",
            "--data",
            joined.to_str().unwrap(),
            "--out",
            est.to_str().unwrap(),
        ]);
        let after = score(&joined, &est, jump_s);
        println!("gap {gap_s} s: {after:?}");
        assert_eq!(after.wrong_valid, 0, "gap {gap_s} s: {after:?}");
        assert!(after.flagged_after_s <= 0.2, "gap {gap_s} s: {after:?}");
        assert!(after.valid_again_after_s <= 1.0, "gap {gap_s} s: {after:?}");
    }
}
