//! Which estimator runs offline: its settings (a daemon config's drive, or defaults,
//! with `--set` overrides), the table file, and the recording's auxiliary channels.

use std::path::Path;

use anyhow::{Context, bail};
use pmtemp_shared::AUX_CHANNELS;
use pmtemp_tables::recording::Recording;
use pmtemp_tables::{CalibratedModel, EstimatorConfig};

use crate::daemon::builtin;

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

/// Auxiliary slot names for running `model`: the daemon config's when given, else
/// the channels the model's extension reads (in the recording under those names).
pub fn aux_names(model: &CalibratedModel, setup: &EstimatorSetup) -> Vec<String> {
    if setup.aux_channels.is_empty() {
        model
            .extension
            .aux_channels()
            .into_iter()
            .map(String::from)
            .collect()
    } else {
        setup.aux_channels.clone()
    }
}
