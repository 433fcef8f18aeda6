//! `pmtemp family`: the glue of `scripts/family.sh`, which calibrates a family of
//! machines nobody tuned the estimator for ([`pmtemp_sim::family`]) with the commands a
//! user runs and scores the estimator's error bar on them.
//!
//! - `prepare --machine K --dir D` writes machine K's motor file (`motor.toml`), its
//!   calibration and thermal-identification scenarios (`<run>.toml`, for `pmtemp
//!   simulate`), its scored recordings (`steady`, `cycle`, `joined` `.pmrec`, with the
//!   true magnet temperature as channel `t_magnet_true_c`) and `machine.json`;
//! - `score --machine K --dir D` reads the estimates `pmtemp estimate` wrote
//!   (`<evaluation>-est.csv`, see [`EVALUATIONS`]) and writes `scores.json`;
//! - `report --dir OUT` prints one row per machine and the worst machine per score,
//!   and writes `OUT/family.json`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use pmtemp_sim::family::FamilyMachine;
use pmtemp_sim::family::bench::{BenchRun, ScoredRun, TRUTH_CHANNEL};
use pmtemp_sim::family::score::{self, EstimateRow, RunScore, TARGETS, Truth, Verdict};
use serde_json::{Value, json};

#[derive(Debug, clap::Args)]
#[command(arg_required_else_help = true)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(Debug, clap::Subcommand)]
pub enum Action {
    /// Write machine K's motor file, bench scenarios and scored recordings into DIR.
    Prepare {
        /// Machine index in the family (0, 1, ...).
        #[arg(long)]
        machine: u32,
        /// Directory to write into (created if missing).
        #[arg(long)]
        dir: PathBuf,
    },
    /// Score the estimates of machine K in DIR; writes DIR/scores.json.
    Score {
        /// Machine index in the family.
        #[arg(long)]
        machine: u32,
        /// Directory `prepare` wrote and the estimates are in.
        #[arg(long)]
        dir: PathBuf,
    },
    /// Print the family's table from DIR/machine-*/scores.json; writes DIR/family.json.
    Report {
        /// Directory holding one `machine-K` directory per machine.
        #[arg(long)]
        dir: PathBuf,
    },
}

/// Which tables score which recording: the evaluation's name (its estimates are
/// `<name>-est.csv`), the recording, and whether the tables carry the thermal model.
/// `joined_plain` is reported but held to no target.
pub const EVALUATIONS: [(&str, ScoredRun, bool); 4] = [
    ("steady", ScoredRun::Steady, false),
    ("cycle", ScoredRun::Cycle, true),
    ("joined", ScoredRun::Joined, true),
    ("joined_plain", ScoredRun::Joined, false),
];

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Action::Prepare { machine, dir } => prepare(machine, &dir),
        Action::Score { machine, dir } => score_machine(machine, &dir),
        Action::Report { dir } => report(&dir),
    }
}

fn write_text(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn prepare(index: u32, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let m = FamilyMachine::draw(index);
    write_text(&dir.join("motor.toml"), &m.motor_file_toml())?;
    write_text(
        &dir.join("machine.json"),
        &serde_json::to_string_pretty(&m)?,
    )?;
    let mut runs = BenchRun::CALIBRATION.to_vec();
    runs.extend([
        BenchRun::ThermalId,
        BenchRun::Steady,
        BenchRun::Cycle,
        BenchRun::JoinFirst,
        BenchRun::JoinSecond,
    ]);
    for run in runs {
        let text = toml::to_string(&m.scenario(run))
            .with_context(|| format!("machine {index}: scenario {}", run.name()))?;
        write_text(&dir.join(format!("{}.toml", run.name())), &text)?;
    }
    for run in ScoredRun::ALL {
        let rec = m
            .scored_recording(run)
            .with_context(|| format!("machine {index}: simulating {}", run.name()))?;
        pmtemp_recording::write(&dir.join(format!("{}.pmrec", run.name())), &rec)?;
    }
    Ok(())
}

/// Reads `pmtemp estimate --out` CSV: columns by name, an empty cell as NaN.
fn read_estimates(path: &Path) -> anyhow::Result<Vec<EstimateRow>> {
    let text = std::fs::read_to_string(path).with_context(|| {
        format!(
            "cannot read estimates {} (did `pmtemp estimate` run?)",
            path.display()
        )
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column `{name}` in the header", path.display()))
    };
    let (t, est, sigma, flags) = (
        col("t_s")?,
        col("t_magnet_est_c")?,
        col("uncertainty_c")?,
        col("flags")?,
    );
    let mut rows = Vec::new();
    for (k, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let at = |i: usize| -> anyhow::Result<f64> {
            match cells.get(i).copied() {
                Some("") => Ok(f64::NAN),
                Some(c) => c.parse().with_context(|| {
                    format!("{} line {}: `{c}` is not a number", path.display(), k + 2)
                }),
                None => bail!(
                    "{} line {}: {} cells, the header has {}",
                    path.display(),
                    k + 2,
                    cells.len(),
                    header.len()
                ),
            }
        };
        let flag_cell = cells.get(flags).copied().unwrap_or("");
        rows.push(EstimateRow {
            t_s: at(t)?,
            t_magnet_c: at(est)?,
            uncertainty_c: at(sigma)?,
            flags: flag_cell.parse().with_context(|| {
                format!(
                    "{} line {}: flags `{flag_cell}` are not an integer",
                    path.display(),
                    k + 2
                )
            })?,
        });
    }
    Ok(rows)
}

fn score_evaluation(
    m: &FamilyMachine,
    dir: &Path,
    name: &str,
    run: ScoredRun,
) -> anyhow::Result<RunScore> {
    let rec_path = dir.join(format!("{}.pmrec", run.name()));
    let rec = pmtemp_recording::read(&rec_path, &pmtemp_recording::ReadOptions::default())?;
    let truth_c = rec.channel(TRUTH_CHANNEL).with_context(|| {
        format!(
            "{}: no `{TRUTH_CHANNEL}` channel; was it written by `pmtemp family prepare`?",
            rec_path.display()
        )
    })?;
    let estimates = read_estimates(&dir.join(format!("{name}-est.csv")))?;
    let truth = Truth {
        t_s: &rec.t_s,
        omega_e_rad_s: &rec.omega_e_rad_s,
        t_magnet_c: truth_c,
    };
    let c = m.conditions;
    let join = (run == ScoredRun::Joined).then(|| (m.join_time_s(), c.join_gap_s, c.join_jump_k));
    let min_speed_rad_s = pmtemp_tables::EstimatorConfig::default().min_speed_rad_s;
    score::score_run(&estimates, &truth, min_speed_rad_s, join)
        .with_context(|| format!("scoring {name}-est.csv against {}", rec_path.display()))
}

/// The key parameters of a machine, for the table and the JSON.
fn machine_summary(m: &FamilyMachine) -> Value {
    let mo = &m.motor;
    json!({
        "index": m.index,
        "magnet": m.magnet.name(),
        "pole_pairs": mo.pole_pairs,
        "flux_wb": mo.flux_wb,
        "beta_per_k": mo.beta_per_k,
        "ld_h": mo.ld_h,
        "lq_h": mo.lq_h,
        "saliency": mo.lq_h / mo.ld_h,
        "ra_ohm": mo.ra_ohm,
        "rated_speed_rpm": m.rated_speed_rpm,
        "rated_current_a": m.rated_current_a,
        "omega_e_rated_rad_s": m.omega_e_rated_rad_s(),
        "vdc_v": m.vdc_v(),
        "f_sw_hz": m.f_sw_hz(),
        "dead_time_s": m.inverter.dead_time_s,
        "sample_rate_hz": m.sample_rate_hz,
        "magnet_time_constant_s": m.magnet_time_constant_s,
        "time_scale": m.thermal.time_scale,
        "join_gap_s": m.conditions.join_gap_s,
        "join_jump_k": m.conditions.join_jump_k,
    })
}

fn score_machine(index: u32, dir: &Path) -> anyhow::Result<()> {
    let m = FamilyMachine::draw(index);
    let mut runs = BTreeMap::new();
    for (name, run, _) in EVALUATIONS {
        runs.insert(name, score_evaluation(&m, dir, name, run)?);
    }
    let verdicts: BTreeMap<&str, Verdict> = TARGETS
        .iter()
        .map(|t| (t.name, score::verdict(t, &m, &runs[t.run.name()])))
        .collect();
    let out = json!({
        "machine": machine_summary(&m),
        "runs": runs,
        "verdicts": verdicts,
    });
    write_text(
        &dir.join("scores.json"),
        &serde_json::to_string_pretty(&out)?,
    )
}

/// One machine's entry of the report: its scores, or why it has none.
struct Entry {
    index: u32,
    scores: Option<Value>,
    error: Option<String>,
    elapsed_s: Option<f64>,
}

fn read_entries(dir: &Path) -> anyhow::Result<Vec<Entry>> {
    let listing =
        std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    let mut entries = Vec::new();
    for item in listing {
        let path = item?.path();
        let Some(index) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("machine-"))
            .and_then(|k| k.parse::<u32>().ok())
        else {
            continue;
        };
        let read = |f: &str| std::fs::read_to_string(path.join(f)).ok();
        let scores = match read("scores.json") {
            Some(t) => Some(
                serde_json::from_str(&t)
                    .with_context(|| format!("{}/scores.json", path.display()))?,
            ),
            None => None,
        };
        let error = read("error.txt").map(|e| e.trim().to_string()).or_else(|| {
            scores
                .is_none()
                .then(|| "no scores.json: the machine did not finish".to_string())
        });
        let elapsed_s = read("elapsed_s").and_then(|t| t.trim().parse().ok());
        entries.push(Entry {
            index,
            scores,
            error,
            elapsed_s,
        });
    }
    entries.sort_by_key(|e| e.index);
    if entries.is_empty() {
        bail!(
            "{}: no machine-K directories; run scripts/family.sh first",
            dir.display()
        );
    }
    Ok(entries)
}

fn report(dir: &Path) -> anyhow::Result<()> {
    let entries = read_entries(dir)?;
    print!("{}", table_text(&entries));
    let worst = worst_per_target(&entries);
    print!("{}", worst_text(&worst));
    let summary = target_summary(&entries);
    print!("{}", summary_text(&summary));
    let machines: Vec<Value> = entries
        .iter()
        .map(|e| {
            json!({
                "index": e.index,
                "scores": e.scores,
                "error": e.error,
                "elapsed_s": e.elapsed_s,
            })
        })
        .collect();
    let out = json!({
        "targets": summary,
        "worst": worst,
        "machines": machines,
    });
    let path = dir.join("family.json");
    write_text(&path, &serde_json::to_string_pretty(&out)?)?;
    println!("all figures: {}", path.display());
    Ok(())
}

fn f(v: &Value) -> Option<f64> {
    v.as_f64()
}

/// A figure with its verdict: `✗` after a missed target.
fn cell(text: String, verdict: Option<&Value>) -> String {
    match verdict.and_then(Value::as_str) {
        Some("fail") => format!("{text}✗"),
        _ => text,
    }
}

fn pct(v: &Value) -> String {
    f(v).map_or("-".into(), |x| format!("{:.1}", 100.0 * x))
}

fn num(v: &Value, digits: usize) -> String {
    f(v).map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn seconds_or_never(v: &Value, known: bool) -> String {
    if !known {
        return "n/a".into();
    }
    f(v).map_or("never".into(), |x| format!("{x:.2}"))
}

const TABLE_HEADER: &str = "  id mag    p  Φ mWb  Ld mH Lq/Ld Ra mΩ  n_rpm   I_A  Vdc  fs kHz |\
 steady 1σ%  2σ%  max°C cov% | cycle 1σ%  2σ%  max°C cov% |\
 join gap_s jump_K bad valid_s incons_s | pass  time_s\n";

fn machine_columns(m: &Value) -> String {
    format!(
        "{:>4} {:<6} {:>2} {:>6.1} {:>6.3} {:>5.2} {:>5.1} {:>6} {:>5} {:>4} {:>6} |",
        m["index"],
        m["magnet"].as_str().unwrap_or("?"),
        m["pole_pairs"],
        1e3 * f(&m["flux_wb"]).unwrap_or(f64::NAN),
        1e3 * f(&m["ld_h"]).unwrap_or(f64::NAN),
        f(&m["saliency"]).unwrap_or(f64::NAN),
        1e3 * f(&m["ra_ohm"]).unwrap_or(f64::NAN),
        m["rated_speed_rpm"],
        m["rated_current_a"],
        m["vdc_v"],
        f(&m["sample_rate_hz"]).map_or("-".into(), |x| format!("{}", x / 1e3)),
    )
}

fn run_columns(s: &Value, run: &str) -> String {
    let r = &s["runs"][run];
    let v = |k: &str| s["verdicts"].get(format!("{run}.{k}"));
    format!(
        " {:>10} {:>6} {:>6} {:>5} |",
        cell(pct(&r["within_1_sigma"]), v("within_1_sigma")),
        cell(pct(&r["within_2_sigma"]), v("within_2_sigma")),
        cell(num(&r["max_abs_valid_error_c"], 2), v("max_error")),
        cell(pct(&r["coverage_at_speed"]), v("coverage")),
    )
}

fn join_columns(s: &Value) -> String {
    let j = &s["runs"]["joined"]["join"];
    let v = |k: &str| s["verdicts"].get(format!("joined.{k}"));
    let known = j["inconsistent_flag_known"].as_bool().unwrap_or(false);
    format!(
        " {:>10} {:>6} {:>3} {:>7} {:>8} |",
        num(&j["gap_s"], 2),
        num(&j["jump_k"], 0),
        cell(
            j["valid_beyond_3_sigma"].to_string(),
            v("no_valid_beyond_3_sigma")
        ),
        cell(
            seconds_or_never(&j["valid_again_s"], true),
            v("valid_again")
        ),
        cell(
            seconds_or_never(&j["inconsistent_after_s"], known),
            v("inconsistent")
        ),
    )
}

fn table_text(entries: &[Entry]) -> String {
    let mut out = String::from(TABLE_HEADER);
    for e in entries {
        let time = e.elapsed_s.map_or("-".into(), |t| format!("{t:.0}"));
        let Some(s) = &e.scores else {
            let m = FamilyMachine::draw(e.index);
            out.push_str(&format!(
                "{} FAILED: {}   time {time} s\n",
                machine_columns(&machine_summary(&m)),
                e.error
                    .as_deref()
                    .unwrap_or("?")
                    .lines()
                    .next()
                    .unwrap_or("?")
            ));
            continue;
        };
        let verdicts: Vec<&str> = s["verdicts"]
            .as_object()
            .map(|o| o.values().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        let passed = verdicts.iter().filter(|v| **v == "pass").count();
        let applicable = verdicts.iter().filter(|v| **v != "na").count();
        out.push_str(&machine_columns(&s["machine"]));
        out.push_str(&run_columns(s, "steady"));
        out.push_str(&run_columns(s, "cycle"));
        out.push_str(&join_columns(s));
        out.push_str(&format!(" {passed:>2}/{applicable:<2} {time:>6}\n"));
    }
    out
}

/// The score a target reads and how bad a value is (larger is worse).
fn badness(target: &str, s: &Value) -> Option<(f64, f64)> {
    let (run, key) = target.split_once('.')?;
    let r = &s["runs"][run];
    let band = |v: Option<f64>, lo: f64, hi: f64| {
        v.map(|x| {
            (
                x,
                (lo - x).max(x - hi).max(0.0) + (x - 0.5 * (lo + hi)).abs() * 1e-3,
            )
        })
    };
    match key {
        "within_1_sigma" => band(f(&r["within_1_sigma"]), 0.55, 0.85),
        "within_2_sigma" => band(f(&r["within_2_sigma"]), 0.90, 0.985),
        "max_error" => f(&r["max_abs_valid_error_c"]).map(|x| (x, x)),
        "coverage" => f(&r["coverage_at_speed"]).map(|x| (x, -x)),
        "no_valid_beyond_3_sigma" => f(&r["join"]["valid_beyond_3_sigma"]).map(|x| (x, x)),
        "valid_again" => {
            Some(f(&r["join"]["valid_again_s"]).map_or((f64::INFINITY, f64::INFINITY), |x| (x, x)))
        }
        "inconsistent" => {
            let known = r["join"]["inconsistent_flag_known"]
                .as_bool()
                .unwrap_or(false);
            known.then(|| {
                f(&r["join"]["inconsistent_after_s"])
                    .map_or((f64::INFINITY, f64::INFINITY), |x| (x, x))
            })
        }
        _ => None,
    }
}

fn worst_per_target(entries: &[Entry]) -> Value {
    let mut out = serde_json::Map::new();
    for t in &TARGETS {
        let worst = entries
            .iter()
            .filter_map(|e| {
                let s = e.scores.as_ref()?;
                if s["verdicts"][t.name] == "na" {
                    return None;
                }
                badness(t.name, s).map(|(value, bad)| (e.index, value, bad))
            })
            .max_by(|a, b| a.2.total_cmp(&b.2));
        let entry = match worst {
            Some((index, value, _)) => {
                json!({ "machine": index, "value": finite_or_null(value), "rule": t.rule })
            }
            None => json!({ "machine": null, "value": null, "rule": t.rule }),
        };
        out.insert(t.name.to_string(), entry);
    }
    Value::Object(out)
}

fn finite_or_null(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn worst_text(worst: &Value) -> String {
    let mut out = String::from("\nworst machine per score:\n");
    for t in &TARGETS {
        let w = &worst[t.name];
        let value = match (
            f(&w["value"]),
            t.name.ends_with("sigma") || t.name.ends_with("coverage"),
        ) {
            (None, _) if w["machine"].is_null() => "no machine".to_string(),
            (None, _) => "never".to_string(),
            (Some(x), true) if !t.name.contains("beyond") => format!("{:.1} %", 100.0 * x),
            (Some(x), _) => format!("{x:.2}"),
        };
        out.push_str(&format!(
            "  {:<32} machine {:>4}: {value:<10} ({})\n",
            t.name, w["machine"], t.rule
        ));
    }
    out
}

fn target_summary(entries: &[Entry]) -> Value {
    let targets: Vec<Value> = TARGETS
        .iter()
        .map(|t| {
            let count = |want: &str| {
                entries
                    .iter()
                    .filter(|e| {
                        e.scores
                            .as_ref()
                            .is_some_and(|s| s["verdicts"][t.name] == want)
                    })
                    .count()
            };
            json!({
                "name": t.name,
                "rule": t.rule,
                "pass": count("pass"),
                "fail": count("fail"),
                "na": count("na"),
            })
        })
        .collect();
    let failed = entries.iter().filter(|e| e.scores.is_none()).count();
    json!({ "per_target": targets, "machines": entries.len(), "machines_without_scores": failed })
}

fn summary_text(summary: &Value) -> String {
    let mut out = format!(
        "\ntargets over {} machines ({} without scores): pass / fail / n/a\n",
        summary["machines"], summary["machines_without_scores"]
    );
    for t in summary["per_target"].as_array().into_iter().flatten() {
        out.push_str(&format!(
            "  {:<32} {:>3} / {:>3} / {:>3}\n",
            t["name"].as_str().unwrap_or("?"),
            t["pass"],
            t["fail"],
            t["na"]
        ));
    }
    out
}
