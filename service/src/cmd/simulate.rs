//! `pmtemp simulate`: run a scenario of the software test bench (`pmtemp-sim`) and write
//! the recording it produces, in either format. Samples go to the file as they are
//! simulated, so memory does not grow with the length of the run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use pmtemp_sim::{Scenario, Simulator};

use pmtemp_recording as recording;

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
    /// Simulate only the first S seconds of the scenario (at most its length).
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

    // Simulated and written sample by sample: a long run never sits in memory, and
    // `--duration` stops the simulation instead of cutting a finished one.
    let duration_s = args.duration.unwrap_or(full_s);
    let started = Instant::now();
    let mut sim =
        Simulator::new(&scenario).with_context(|| format!("simulating scenario `{spec}`"))?;
    let mut writer = recording::RecordingWriter::create_replacing(
        out,
        &pmtemp_sim::recording_metadata(&scenario, duration_s),
        &pmtemp_sim::channel_names(),
    )?;
    let rows = match write_rows(&mut sim, &mut writer, duration_s) {
        Ok(rows) => rows,
        Err(e) => {
            writer.abandon();
            return Err(e.into());
        }
    };
    writer.finish()?;
    eprintln!(
        "scenario `{}` (seed {}): {rows} samples, {:.1} s of bench time, simulated and written to {} in {:.2} s",
        scenario.name,
        scenario.seed,
        rows as f64 / scenario.sample_rate_hz(),
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Writes the samples with `t_s < duration_s`; returns how many.
fn write_rows(
    sim: &mut Simulator,
    writer: &mut recording::RecordingWriter,
    duration_s: f64,
) -> Result<u64, recording::RecordingError> {
    let mut rows = 0;
    for x in sim.by_ref().take_while(|x| x.t_s < duration_s) {
        writer.write_row(&pmtemp_sim::sample_row(&x))?;
        rows += 1;
    }
    Ok(rows)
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
