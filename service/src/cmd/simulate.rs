//! `pmtemp simulate`: run a scenario of the software test bench (`pmtemp-sim`) and write
//! the recording it produces, in either format.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use pmtemp_sim::Scenario;
use pmtemp_tables::recording::Recording;

use crate::recording;

#[derive(Debug, clap::Args)]
#[command(arg_required_else_help = true)]
pub struct Args {
    /// Scenario: a TOML file, or the name of a built-in scenario (see --list).
    #[arg(long, required_unless_present_any = ["list", "show"])]
    pub scenario: Option<String>,
    /// Recording to write: .csv (interchange) or .pmrec (binary capture).
    #[arg(long, required_unless_present_any = ["list", "show"])]
    pub out: Option<PathBuf>,
    /// Seed of every random choice, replacing the scenario's `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Keep only the first S seconds of the run (at most the scenario's length).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Override a scenario key, TOML syntax with dotted keys (repeatable):
    /// --set effects.vdc_dead_time=0 --set sensors.current_noise_a=0.5
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// List the built-in scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// Print the TOML of a built-in scenario (to start a file from) and exit.
    #[arg(long, value_name = "NAME")]
    pub show: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.list {
        print!("{}", list_text());
        return Ok(());
    }
    if let Some(name) = &args.show {
        let text = Scenario::builtin_text(name).with_context(|| unknown_builtin(name))?;
        print!("{text}");
        return Ok(());
    }
    let (Some(spec), Some(out)) = (&args.scenario, &args.out) else {
        bail!("give --scenario FILE_OR_NAME and --out FILE (or --list)");
    };
    // Checked before simulating: a long run should not end in "unknown extension".
    recording::Format::from_path(out)?;

    let mut scenario = load(spec)?;
    if !args.overrides.is_empty() {
        scenario = scenario
            .with_overrides(&args.overrides.join("\n"))
            .with_context(|| format!("applying --set to scenario `{spec}`"))?;
    }
    if let Some(seed) = args.seed {
        scenario.seed = seed;
    }
    let full_s = scenario.duration_s();
    if let Some(d) = args.duration
        && !(d > 0.0 && d <= full_s)
    {
        bail!(
            "--duration {d}: scenario `{}` lasts {full_s:.3} s; --duration can only shorten it (0 < S <= {full_s:.3})",
            scenario.name
        );
    }

    let started = Instant::now();
    let mut rec =
        pmtemp_sim::simulate(&scenario).with_context(|| format!("simulating scenario `{spec}`"))?;
    let simulated_s = started.elapsed().as_secs_f64();
    if let Some(d) = args.duration {
        truncate(&mut rec, d);
    }
    recording::write(out, &rec)?;
    eprintln!(
        "scenario `{}` (seed {}): {} samples, {:.1} s of bench time, simulated in {:.2} s, written to {} in {:.2} s",
        scenario.name,
        scenario.seed,
        rec.len(),
        rec.t_s
            .last()
            .map_or(0.0, |t| t + 1.0 / scenario.sample_rate_hz),
        simulated_s,
        out.display(),
        started.elapsed().as_secs_f64() - simulated_s
    );
    Ok(())
}

fn unknown_builtin(name: &str) -> String {
    format!(
        "no built-in scenario `{name}`; built-ins are: {} (or give a TOML file)",
        Scenario::builtin_names().join(", ")
    )
}

/// A file if one exists under that name, else a built-in.
fn load(spec: &str) -> anyhow::Result<Scenario> {
    let path = Path::new(spec);
    if path.is_file() {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read scenario file {}", path.display()))?;
        return Scenario::from_toml_str(&text)
            .with_context(|| format!("in scenario file {}", path.display()));
    }
    if let Some(s) = Scenario::builtin(spec) {
        return Ok(s);
    }
    if spec.ends_with(".toml") || spec.contains(std::path::MAIN_SEPARATOR) {
        bail!("scenario file {spec} does not exist");
    }
    bail!("{}", unknown_builtin(spec))
}

/// The built-in scenarios, one line each: name, length, samples, description.
pub fn list_text() -> String {
    let mut out = String::new();
    for name in Scenario::builtin_names() {
        match Scenario::builtin(name) {
            Some(s) => {
                let one_line: String = s
                    .description
                    .split_whitespace()
                    .collect::<Vec<_>>()
                    .join(" ");
                out.push_str(&format!(
                    "{name:<20} {:>8.1} s {:>10} samples  {one_line}\n",
                    s.duration_s(),
                    s.sample_count()
                ));
            }
            None => out.push_str(&format!(
                "{name:<20} (does not parse: a bug in pmtemp-sim)\n"
            )),
        }
    }
    out
}

/// Keeps the rows with `t_s < duration_s` and says so in the metadata.
fn truncate(rec: &mut Recording, duration_s: f64) {
    let n = rec.t_s.partition_point(|&t| t < duration_s);
    let cut = |v: &mut Vec<f64>| v.truncate(n);
    cut(&mut rec.t_s);
    cut(&mut rec.id_a);
    cut(&mut rec.iq_a);
    cut(&mut rec.vd_ref_v);
    cut(&mut rec.vq_ref_v);
    cut(&mut rec.omega_e_rad_s);
    for v in [
        &mut rec.id_ref_a,
        &mut rec.iq_ref_a,
        &mut rec.theta_e_rad,
        &mut rec.vdc_v,
        &mut rec.t_magnet_c,
        &mut rec.t_winding_c,
        &mut rec.t_coolant_c,
    ]
    .into_iter()
    .flatten()
    {
        cut(v);
    }
    for a in &mut rec.aux {
        cut(&mut a.values);
    }
    match rec.metadata.iter_mut().find(|(k, _)| k == "duration_s") {
        Some((_, v)) => *v = duration_s.to_string(),
        None => rec
            .metadata
            .push(("duration_s".into(), duration_s.to_string())),
    }
}
