//! `pmtemp family`: the glue of `scripts/family.sh`, which calibrates a family of
//! machines nobody tuned the estimator for ([`pmtemp_sim::family`]) with the commands a
//! user runs and scores the estimator's error bar on them.
//!
//! - `prepare --machine K --dir D` writes machine K's motor file (`motor.toml`), its
//!   calibration and thermal-identification scenarios (`<run>.toml`, for `pmtemp
//!   simulate`), its scored recordings (`steady`, `cycle`, `joined` `.pmrec`, with the
//!   true magnet temperature as channel `t_magnet_true_c`) and `machine.json`;
//! - `score --dir D` reads the estimates `pmtemp estimate` wrote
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

mod report;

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
    /// Score the estimates in DIR (of the machine its machine.json names); writes
    /// DIR/scores.json.
    Score {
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

/// The estimates scored: the evaluation's name (its estimates are `<name>-est.csv`)
/// and the recording. `scripts/family.sh` estimates `steady` with the tables without
/// a thermal model, `cycle` and `joined` with the thermal model, and `joined_plain` (the
/// joined run without it; reported, held to no target).
pub const EVALUATIONS: [(&str, ScoredRun); 4] = [
    ("steady", ScoredRun::Steady),
    ("cycle", ScoredRun::Cycle),
    ("joined", ScoredRun::Joined),
    ("joined_plain", ScoredRun::Joined),
];

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Action::Prepare { machine, dir } => prepare(machine, &dir),
        Action::Score { dir } => score_machine(&dir),
        Action::Report { dir } => report::report(&dir),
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
pub(crate) fn machine_summary(m: &FamilyMachine) -> Value {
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

/// The machine `prepare` wrote into `dir`, checked against the family's draw: a
/// directory of another version of the family would be scored against the wrong truth.
fn machine_of(dir: &Path) -> anyhow::Result<FamilyMachine> {
    let path = dir.join("machine.json");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "cannot read {} (written by `pmtemp family prepare`)",
            path.display()
        )
    })?;
    let written: FamilyMachine = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a family machine", path.display()))?;
    let m = FamilyMachine::draw(written.index);
    if m != written {
        bail!(
            "{}: not the family's machine {} of this pmtemp (written by another version?); run `pmtemp family prepare` again",
            path.display(),
            written.index
        );
    }
    Ok(m)
}

fn score_machine(dir: &Path) -> anyhow::Result<()> {
    let m = machine_of(dir)?;
    let mut runs = BTreeMap::new();
    for (name, run) in EVALUATIONS {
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
