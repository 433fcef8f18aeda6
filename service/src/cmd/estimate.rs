//! `pmtemp estimate`: the daemon's estimator ([`pmtemp_tables::Estimator`]) run offline
//! over a recording, sample by sample in recording order, one output row per input row.
//!
//! With the magnet thermocouple in the input, the error is scored over the valid
//! samples of steady segments (the same detection calibration and diagnosis use; rows
//! within the estimator's own hold-off after a step are not scored), per speed and per
//! current region, with coverage = valid steady samples / steady samples.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use pmtemp_shared::{AUX_CHANNELS, TemperatureEstimate};
use pmtemp_tables::calibration::evaluate::{self, ErrorStats};
use pmtemp_tables::calibration::segments::{self, SegmentReport, SteadyOptions};
use pmtemp_tables::recording::Recording;
use pmtemp_tables::{CalibratedModel, Estimator, EstimatorConfig};

use super::common_input::InputArgs;
use crate::daemon::builtin;
use crate::recording::{self as rec_io};

#[derive(Debug, clap::Args)]
#[command(arg_required_else_help = true)]
pub struct Args {
    /// Table file from `pmtemp calibrate`, or `builtin` for the compiled-in tables.
    #[arg(long)]
    pub tables: String,
    /// Recording to estimate over (.csv or .pmrec).
    #[arg(long)]
    pub data: PathBuf,
    /// Output CSV: `t_s,t_magnet_est_c,valid`, then the other fields of each estimate.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the error summary as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Pole pairs for recordings that give `speed_rpm` (default: the tables' pole pairs).
    #[arg(long)]
    pub pole_pairs: Option<u32>,
    #[command(flatten)]
    pub input: InputArgs,
}

/// Estimator settings and auxiliary channel names, as the daemon would use them.
#[derive(Debug, Clone)]
pub struct EstimatorSetup {
    pub config: EstimatorConfig,
    pub aux_channels: Vec<String>,
    /// Where the settings came from, for messages.
    pub source: String,
}

/// Settings from a daemon config file (or defaults), with `--set` overrides applied.
pub fn resolve_estimator(
    config: Option<&Path>,
    drive: u32,
    set: &[String],
) -> anyhow::Result<EstimatorSetup> {
    let (mut estimator, aux_channels, mut source) = match config {
        None => (
            EstimatorConfig::default(),
            Vec::new(),
            "estimator defaults".to_string(),
        ),
        Some(path) => {
            let c = crate::daemon::config::Config::load(path)?;
            let d = c.drives.iter().find(|d| d.id == drive).with_context(|| {
                format!(
                    "{}: no [[drives]] entry with id = {drive}; it has {}",
                    path.display(),
                    c.drives
                        .iter()
                        .map(|d| d.id.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
            (
                d.estimator.clone(),
                d.aux_channels.clone(),
                format!("{} drive {drive}", path.display()),
            )
        }
    };
    if !set.is_empty() {
        let mut table =
            toml::Table::try_from(&estimator).context("serialising the estimator settings")?;
        for kv in set {
            let over: toml::Table = kv.parse().with_context(|| {
                format!(
                    "--set {kv}: expected KEY=VALUE in TOML syntax, e.g. filter_time_constant_s=0.3"
                )
            })?;
            for (k, v) in over {
                if !table.contains_key(&k) {
                    bail!(
                        "--set {kv}: `{k}` is not an estimator setting; settings are {}",
                        table.keys().cloned().collect::<Vec<_>>().join(", ")
                    );
                }
                table.insert(k, v);
            }
        }
        estimator = table
            .try_into()
            .with_context(|| format!("--set {}: wrong type of value", set.join(" ")))?;
        source.push_str(&format!(" with --set {}", set.join(" ")));
    }
    estimator
        .validate()
        .with_context(|| format!("estimator settings from {source}"))?;
    Ok(EstimatorSetup {
        config: estimator,
        aux_channels,
        source,
    })
}

/// `builtin` or a table file.
pub fn load_tables(spec: &str) -> anyhow::Result<CalibratedModel> {
    if spec == "builtin" {
        return builtin::model().map_err(|e| anyhow::anyhow!("built-in tables: {e}"));
    }
    Ok(CalibratedModel::load(Path::new(spec))?)
}

/// Map the daemon's auxiliary slot names onto the recording's auxiliary channels.
pub fn aux_map(
    rec: &Recording,
    names: &[String],
    data: &Path,
) -> anyhow::Result<[Option<usize>; AUX_CHANNELS]> {
    let mut map = [None; AUX_CHANNELS];
    if names.len() > AUX_CHANNELS {
        bail!(
            "{} auxiliary channels configured; samples carry at most {AUX_CHANNELS}",
            names.len()
        );
    }
    for (k, name) in names.iter().enumerate() {
        map[k] = Some(rec.aux_index(name).with_context(|| {
            format!(
                "{}: no auxiliary channel `{name}` (the daemon config maps it to slot {k}); the recording has {}",
                data.display(),
                rec.aux.iter().map(|a| a.name.as_str()).collect::<Vec<_>>().join(", ")
            )
        })?);
    }
    Ok(map)
}

/// Steady-segment options for scoring: exactly calibration's detection (the
/// `[calibration.steady]` defaults), so that `calibrate`, `diagnose` and `estimate` find
/// the same segments; the estimator's own hold-off after a step is skipped by the
/// scoring ([`evaluate::scoring_holdoff_s`]), not by demanding longer holds.
pub fn scoring_steady_options(sample_interval_s: f64) -> SteadyOptions {
    SteadyOptions::default().for_sample_interval(sample_interval_s)
}

/// A finished offline run.
pub struct EstimateRun {
    pub estimates: Vec<TemperatureEstimate>,
    pub segments: SegmentReport,
    pub stats: Option<ErrorStats>,
}

/// Run the estimator over `rec` and score it.
pub fn run_over(
    model: &CalibratedModel,
    setup: &EstimatorSetup,
    rec: &Recording,
    data: &Path,
    region_boundary_a: f64,
) -> anyhow::Result<EstimateRun> {
    // Without a daemon config, the auxiliary channels a model extension reads are
    // taken from the recording by name (pmtemp diagnose).
    let aux = crate::cmd::diagnose::aux_names(model, setup);
    let map = aux_map(rec, &aux, data)?;
    let mut estimator = Estimator::with_aux_channels(model.clone(), setup.config.clone(), &aux)
        .with_context(|| format!("estimator with {}", setup.source))?;
    let estimates = evaluate::run_estimator(&mut estimator, rec, &map);
    let pole_pairs = model.parameters.sets[3][0].pole_pairs;
    let segments = segments::detect_segments(
        rec,
        scoring_steady_options(super::calibrate::median_interval_s(&rec.t_s)),
        pole_pairs,
    );
    let stats = evaluate::error_stats_after(
        rec,
        &estimates,
        &segments,
        pole_pairs,
        region_boundary_a,
        evaluate::scoring_holdoff_s(&setup.config),
    );
    Ok(EstimateRun {
        estimates,
        segments,
        stats,
    })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let model = load_tables(&args.tables)?;
    let setup = args.input.estimator()?;
    let pole_pairs = args
        .pole_pairs
        .unwrap_or(model.parameters.sets[3][0].pole_pairs);
    let opts = args.input.read_options(pole_pairs)?;
    let rec = rec_io::read(&args.data, &opts)?;
    if rec.is_empty() {
        bail!("{}: the recording has no rows", args.data.display());
    }
    let run = run_over(
        &model,
        &setup,
        &rec,
        &args.data,
        model.parameters.region_boundary_a,
    )?;
    write_estimates(&args.out, &rec, &run.estimates, model.tables.len())?;
    match (&run.stats, args.json) {
        (Some(stats), true) => {
            let summary = serde_json::json!({
                "data": args.data.display().to_string(),
                "tables": args.tables,
                "rows": rec.len(),
                "estimator": setup.source,
                "steady_segments": run.segments.segments.len(),
                "stats": stats,
            });
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        (None, true) => {
            let summary = serde_json::json!({
                "data": args.data.display().to_string(),
                "rows": rec.len(),
                "stats": null,
                "note": "no t_magnet_c in the recording: nothing to compare with",
            });
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        (Some(stats), false) => {
            println!(
                "{} rows, {} steady segments; estimates written to {} (settings: {})",
                rec.len(),
                run.segments.segments.len(),
                args.out.display(),
                setup.source
            );
            print!("{}", stats_text(stats));
        }
        (None, false) => {
            println!(
                "{} rows; estimates written to {}; no t_magnet_c in the recording, so no error statistics",
                rec.len(),
                args.out.display()
            );
        }
    }
    Ok(())
}

/// Error statistics as an aligned text table.
pub fn stats_text(stats: &ErrorStats) -> String {
    let mut s = String::from(
        "error over valid samples of steady segments (estimate − thermocouple, °C):\n  group          steady    valid  coverage      RMS  max |e|     mean\n",
    );
    let row = |g: &evaluate::GroupStats| {
        format!(
            "  {:<12} {:>8} {:>8} {:>8.1} % {:>8.2} {:>8.2} {:>8.2}\n",
            g.label,
            g.steady_samples,
            g.valid_steady_samples,
            100.0 * g.coverage,
            g.rms_c,
            g.max_abs_c,
            g.mean_c
        )
    };
    s.push_str(&row(&stats.all));
    for g in &stats.per_speed {
        s.push_str(&row(g));
    }
    for g in &stats.per_region {
        s.push_str(&row(g));
    }
    s
}

/// One CSV row per input row.
fn write_estimates(
    path: &Path,
    rec: &Recording,
    estimates: &[TemperatureEstimate],
    tables: usize,
) -> anyhow::Result<()> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    let mut header = String::from("t_s,t_magnet_est_c,valid,t_magnet_raw_c");
    for k in 0..tables {
        header.push_str(&format!(",t_magnet_table{k}_c"));
    }
    header.push_str(",uncertainty_c,flags,table_in_use,parameter_set,selection_mode\n");
    let werr = |e: std::io::Error| anyhow::anyhow!("cannot write {}: {e}", path.display());
    w.write_all(header.as_bytes()).map_err(werr)?;
    let mut line = String::with_capacity(256);
    for (t, e) in rec.t_s.iter().zip(estimates) {
        use std::fmt::Write as _;
        line.clear();
        let _ = write!(
            line,
            "{},{},{},{}",
            t,
            num(e.t_magnet_filtered_c),
            u8::from(e.is_valid()),
            num(e.t_magnet_raw_c)
        );
        for k in 0..tables {
            let _ = write!(line, ",{}", num(e.t_magnet_per_table_c[k]));
        }
        let _ = writeln!(
            line,
            ",{},{},{},{},{}",
            num(e.uncertainty_c),
            e.flags,
            e.table_in_use,
            e.parameter_set,
            e.selection_mode
        );
        w.write_all(line.as_bytes()).map_err(werr)?;
    }
    w.flush().map_err(werr)?;
    Ok(())
}

/// Empty cell for NaN (what the recording reader reads back as a missing value).
fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.4}")
    } else {
        String::new()
    }
}
