//! The daemon's TOML configuration: parsing, validation and loading of each drive's
//! tables.
//!
//! Unknown keys are errors (a misspelt key silently ignored would run a protection
//! input with settings nobody chose). Every error names the key, and the file and line
//! when the TOML parser knows it. `service/assets/pmtemp.toml` documents every key.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use pmtemp_shared::{AUX_CHANNELS, DEFAULT_NAMESPACE};
use pmtemp_tables::{
    CalibratedModel, ConfigError as EstimatorConfigError, Estimator, EstimatorConfig,
    TableFileError,
};
use serde::{Deserialize, Serialize};

use crate::rt::RtOptions;

use super::builtin;

/// How the daemon waits for samples.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "strategy", rename_all = "lowercase", deny_unknown_fields)]
pub enum WaitStrategy {
    /// Sleep until the producer's `sample_events` notification (producer must run with
    /// `--notify every`). Least CPU; latency of one event hop.
    #[default]
    Event,
    /// As `event`, woken through iceoryx2's semaphore event trigger instead of its
    /// default Unix datagram (`ipc::sem`): one futex per wake-up instead of about eight
    /// system calls, for the one-drive latency path. The producers must notify with
    /// `--event semaphore`; every drive of the namespace shares one wake-up service.
    /// Time-driven work (staleness, status) is woken by an alarm thread, because the
    /// semaphore has no file descriptor to wait on with a timeout.
    Semaphore,
    /// Spin on the subscribers. Lowest latency, one whole core.
    Poll,
    /// Knows the sample period: sleeps until `wake_ahead_us` before the next sample is due,
    /// then polls. Needs no notifications.
    Adaptive {
        /// Expected sample period, microseconds (50 at 20 kHz).
        period_us: f64,
        /// How early to wake before the sample is due, microseconds.
        wake_ahead_us: f64,
    },
    /// Wakes on a fixed timer (absolute deadlines every `period_us`, for example 1000
    /// for 1 kHz), drains every sample waiting on every drive and publishes every
    /// estimate; the producer notifies nothing (`--notify none`). One wake-up serves
    /// all drives and all samples that arrived since the last one, so its cost is
    /// shared by `drives × rate × period` samples: the strategy for many drives
    /// (capacity). Estimates are up to one period older than with `event`.
    Timer {
        /// Timer period, microseconds (1000: 1 kHz).
        period_us: f64,
    },
}

/// `log_level`: an enumeration, so that a misspelt level is an error instead of a
/// tracing filter that matches nothing (`"warnig"` would be a valid filter directive
/// naming a module, and switch every log line off). Per-module filters go in `RUST_LOG`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogLevel {
    Error,
    Warn,
    #[default]
    Info,
    Debug,
    Trace,
}

impl LogLevel {
    pub fn as_str(self) -> &'static str {
        match self {
            LogLevel::Error => "error",
            LogLevel::Warn => "warn",
            LogLevel::Info => "info",
            LogLevel::Debug => "debug",
            LogLevel::Trace => "trace",
        }
    }
}

/// Largest `publish_decimation`: 50 ms between estimates at 20 kHz. More would leave
/// protection clients (`max_age` 50-100 ms) between estimates reading stale.
pub const MAX_PUBLISH_DECIMATION: u32 = 1000;

fn default_namespace() -> String {
    DEFAULT_NAMESPACE.to_string()
}
fn default_decimation() -> u32 {
    1
}
fn default_staleness_ms() -> f64 {
    50.0
}
fn default_status_ms() -> f64 {
    100.0
}

/// One `[[drives]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveConfig {
    /// The `drive_id` samples carry; selects the service names.
    pub id: u32,
    /// `"builtin"` or a path to a table file (relative paths: from the config file).
    pub tables: String,
    /// When set, tables calibrated for another motor are refused.
    #[serde(default)]
    pub motor_id: Option<String>,
    /// Names of the sample's auxiliary slots 0.. (for logs and replays).
    #[serde(default)]
    pub aux_channels: Vec<String>,
    /// Overrides the global `publish_decimation` for this drive.
    #[serde(default)]
    pub publish_decimation: Option<u32>,
    /// Overrides the global `staleness_timeout_ms` for this drive.
    #[serde(default)]
    pub staleness_timeout_ms: Option<f64>,
    /// Overrides the global `max_pause_prediction_s` for this drive.
    #[serde(default)]
    pub max_pause_prediction_s: Option<f64>,
    /// Estimator settings; absent keys take the estimator's defaults.
    #[serde(default)]
    pub estimator: EstimatorConfig,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default = "default_namespace")]
    pub namespace: String,
    #[serde(default)]
    pub log_level: LogLevel,
    #[serde(default = "default_decimation")]
    pub publish_decimation: u32,
    #[serde(default = "default_staleness_ms")]
    pub staleness_timeout_ms: f64,
    #[serde(default = "default_status_ms")]
    pub status_period_ms: f64,
    /// The longest pause without samples the estimator predicts across, seconds; a
    /// longer one resets it. Absent: each drive's `estimator.max_prediction_gap_s`, the
    /// estimator's own bound.
    #[serde(default)]
    pub max_pause_prediction_s: Option<f64>,
    #[serde(default)]
    pub wait: WaitStrategy,
    #[serde(default)]
    pub rt: RtOptions,
    /// Consumer slots per drive: protection clients, and observers on services of their
    /// own.
    #[serde(default)]
    pub limits: super::limits::Limits,
    /// Read access for protection software of other users (the board).
    #[serde(default)]
    pub consumer_group: ConsumerGroup,
    pub drives: Vec<DriveConfig>,
}

/// `[consumer_group]`: the group whose members may read every drive's newest estimate and
/// status from the board (`pmtemp_shared::board`), which only the daemon writes. iceoryx2
/// itself serves the daemon's own user only.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConsumerGroup {
    /// Group name (default `pmtemp`, as the shipped sysusers file creates it); `""`: no
    /// board. A group that does not exist is reported at start and the daemon serves on
    /// without a board.
    #[serde(default = "default_consumer_group")]
    pub group: String,
}

fn default_consumer_group() -> String {
    "pmtemp".into()
}

impl Default for ConsumerGroup {
    fn default() -> Self {
        Self {
            group: default_consumer_group(),
        }
    }
}

/// A configuration error; the message names the file and key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: drives[{index}] (id {id}): {message}")]
    Drive {
        path: PathBuf,
        index: usize,
        id: u32,
        message: String,
        /// The reason without file paths, for the 96-byte `DriveStatus::last_error`.
        short: String,
    },
}

impl ConfigError {
    /// The error in a few words for `DriveStatus::last_error` (96 bytes): the config
    /// file's name, the key, and the reason, without the full paths the log carries.
    pub fn status_text(&self) -> String {
        let file = |path: &Path| {
            path.file_name().map_or_else(
                || path.display().to_string(),
                |n| n.to_string_lossy().into(),
            )
        };
        match self {
            ConfigError::Read { path, source } => format!("{}: {source}", file(path)),
            ConfigError::Parse { path, message } | ConfigError::Invalid { path, message } => {
                // toml's messages span several lines (position, source snippet, reason).
                let mut lines = message.lines().map(str::trim).filter(|l| {
                    !l.is_empty()
                        && !l.starts_with('|')
                        && !l.chars().next().is_some_and(|c| c.is_ascii_digit())
                });
                let first = lines.next().unwrap_or_default();
                match lines.next_back() {
                    Some(reason) => format!("{}: {first}: {reason}", file(path)),
                    None => format!("{}: {first}", file(path)),
                }
            }
            ConfigError::Drive {
                path, index, short, ..
            } => format!("{}: drives[{index}].{short}", file(path)),
        }
    }
}

impl Config {
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        config.validate().map_err(|message| ConfigError::Invalid {
            path: path.to_path_buf(),
            message,
        })?;
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Range and consistency checks that serde cannot express.
    pub fn validate(&self) -> Result<(), String> {
        let ns = &self.namespace;
        if ns.is_empty()
            || !ns
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '/'))
            || ns.starts_with('/')
            || ns.ends_with('/')
        {
            return Err(format!(
                "namespace = \"{ns}\": use letters, digits, '-', '_', '.', inner '/' only"
            ));
        }
        check_decimation("publish_decimation", self.publish_decimation)?;
        check_ms(
            "staleness_timeout_ms",
            self.staleness_timeout_ms,
            0.1,
            600_000.0,
        )?;
        check_ms("status_period_ms", self.status_period_ms, 1.0, 60_000.0)?;
        if let WaitStrategy::Adaptive {
            period_us,
            wake_ahead_us,
        } = self.wait
        {
            if !(period_us.is_finite() && period_us >= 1.0) {
                return Err(format!("wait.period_us = {period_us}: must be at least 1"));
            }
            if !(wake_ahead_us.is_finite() && (0.0..period_us).contains(&wake_ahead_us)) {
                return Err(format!(
                    "wait.wake_ahead_us = {wake_ahead_us}: must be at least 0 and below \
                     wait.period_us ({period_us})"
                ));
            }
        }
        if let WaitStrategy::Timer { period_us } = self.wait
            && !(period_us.is_finite() && (1.0..=1_000_000.0).contains(&period_us))
        {
            return Err(format!(
                "wait.period_us = {period_us}: must be between 1 and 1000000"
            ));
        }
        self.rt.validate()?;
        self.limits.validate()?;
        let group = &self.consumer_group.group;
        if !group
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
            || group.len() > 32
        {
            return Err(format!(
                "consumer_group.group = \"{group}\": a group name of up to 32 letters, digits, \
                 '-', '_', '.' (or \"\" for no group access)"
            ));
        }
        if self.drives.is_empty() {
            return Err("drives: configure at least one [[drives]] entry".into());
        }
        let mut ids = BTreeSet::new();
        for (i, d) in self.drives.iter().enumerate() {
            let key = |k: &str| format!("drives[{i}].{k}");
            if !ids.insert(d.id) {
                return Err(format!("{}: drive id {} appears twice", key("id"), d.id));
            }
            if d.tables.trim().is_empty() {
                return Err(format!(
                    "{}: give \"builtin\" or a table file path",
                    key("tables")
                ));
            }
            if d.aux_channels.len() > AUX_CHANNELS {
                return Err(format!(
                    "{}: {} names, the sample has {AUX_CHANNELS} auxiliary slots",
                    key("aux_channels"),
                    d.aux_channels.len()
                ));
            }
            if let Some(n) = d.publish_decimation {
                check_decimation(&key("publish_decimation"), n)?;
            }
            if let Some(ms) = d.staleness_timeout_ms {
                check_ms(&key("staleness_timeout_ms"), ms, 0.1, 600_000.0)?;
            }
            let (bound_key, bound) = match d.max_pause_prediction_s {
                Some(s) => (key("max_pause_prediction_s"), Some(s)),
                None => (
                    format!("max_pause_prediction_s (for drives[{i}])"),
                    self.max_pause_prediction_s,
                ),
            };
            if let Some(bound) = bound {
                let staleness_ms = d.staleness_timeout_ms.unwrap_or(self.staleness_timeout_ms);
                check_pause_bound(
                    &bound_key,
                    bound,
                    staleness_ms,
                    &key("estimator"),
                    &d.estimator,
                )?;
            }
            check_estimator_limits(&key("estimator"), &d.estimator)?;
        }
        Ok(())
    }
}

/// Physical bounds of the estimator's plausibility limits and range margins
/// (`EstimatorConfig::PHYSICAL_LIMITS`, which `EstimatorConfig::validate` also applies),
/// checked here too so that the error names the file's key: a limit that is infinite, or
/// beyond anything a drive can reach, switches its check off, and a protection input must
/// not run without it.
fn check_estimator_limits(prefix: &str, e: &EstimatorConfig) -> Result<(), String> {
    for limit in EstimatorConfig::PHYSICAL_LIMITS {
        let (key, value, min, max) = (limit.field, limit.value(e), limit.min, limit.max);
        if !(value.is_finite() && (min..=max).contains(&value)) {
            return Err(format!(
                "{prefix}.{key} = {value}: must be a finite number between {min} and {max} \
                 (a limit beyond what a drive can reach switches its plausibility check off)"
            ));
        }
    }
    Ok(())
}

/// `max_pause_prediction_s` lies between the drive's staleness timeout (a shorter gap is
/// no pause: the drive never went stale) and the estimator's own bound
/// `max_prediction_gap_s`, beyond which its filter restarts anyway.
fn check_pause_bound(
    key: &str,
    bound_s: f64,
    staleness_ms: f64,
    estimator_key: &str,
    e: &EstimatorConfig,
) -> Result<(), String> {
    let min_s = staleness_ms / 1e3;
    let max_s = e.max_prediction_gap_s;
    if !max_s.is_finite() || max_s <= 0.0 {
        // The estimator refuses its own setting, naming it, when the tables load.
        return Ok(());
    }
    if !(bound_s.is_finite() && (min_s..=max_s).contains(&bound_s)) {
        return Err(format!(
            "{key} = {bound_s}: must be between the drive's staleness timeout ({min_s} s: a \
             shorter gap is no pause) and {estimator_key}.max_prediction_gap_s ({max_s} s: \
             beyond it the estimator restarts its filter anyway); lower it, or raise \
             {estimator_key}.max_prediction_gap_s"
        ));
    }
    Ok(())
}

fn check_decimation(key: &str, n: u32) -> Result<(), String> {
    if !(1..=MAX_PUBLISH_DECIMATION).contains(&n) {
        return Err(format!(
            "{key} = {n}: must be between 1 (every estimate) and {MAX_PUBLISH_DECIMATION} \
             (clients between two estimates read stale otherwise)"
        ));
    }
    Ok(())
}

fn check_ms(key: &str, v: f64, min: f64, max: f64) -> Result<(), String> {
    if !(v.is_finite() && (min..=max).contains(&v)) {
        return Err(format!("{key} = {v}: must be between {min} and {max}"));
    }
    Ok(())
}

/// A drive whose tables are loaded and whose estimator is built.
pub struct LoadedDrive {
    pub config: DriveConfig,
    pub estimator: Estimator,
    /// `builtin` or the resolved table file path.
    pub table_label: String,
    pub motor_id: String,
    pub decimation: u32,
    pub staleness_timeout_ms: f64,
    /// The longest pause predicted across (`max_pause_prediction_s`, else the
    /// estimator's `max_prediction_gap_s`).
    pub max_pause_prediction_s: f64,
}

impl std::fmt::Debug for LoadedDrive {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedDrive")
            .field("id", &self.config.id)
            .field("tables", &self.table_label)
            .field("motor_id", &self.motor_id)
            .finish()
    }
}

/// Resolves a drive's `tables` value against the directory of the config file.
pub fn table_path(config_path: &Path, tables: &str) -> PathBuf {
    let p = Path::new(tables);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        config_path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(p)
    }
}

/// A table file error without the file's path (the status text has no room for it).
fn table_reason(e: &TableFileError) -> String {
    match e {
        // The OS error alone ("No such file or directory") says nothing without the
        // action.
        TableFileError::Read { source, .. } => format!("cannot read the file: {source}"),
        other => other.kind().to_string(),
    }
}

/// Loads every drive's tables and builds its estimator; all or nothing, so that a bad
/// reload can be refused as a whole.
pub fn load_drives(config: &Config, config_path: &Path) -> Result<Vec<LoadedDrive>, ConfigError> {
    let mut out = Vec::with_capacity(config.drives.len());
    for (index, d) in config.drives.iter().enumerate() {
        let fail = |message: String, short: String| ConfigError::Drive {
            path: config_path.to_path_buf(),
            index,
            id: d.id,
            message,
            short,
        };
        let (model, table_label) = if d.tables == "builtin" {
            (
                builtin::model().map_err(|e| {
                    fail(
                        format!("built-in tables: {e}"),
                        format!("tables: built-in: {e}"),
                    )
                })?,
                "builtin".to_string(),
            )
        } else {
            let path = table_path(config_path, &d.tables);
            let model = CalibratedModel::load(&path).map_err(|e| {
                fail(
                    format!("tables = \"{}\": {e}", d.tables),
                    format!("tables: {}", table_reason(&e)),
                )
            })?;
            (model, path.display().to_string())
        };
        let motor_id = model.motor_id.clone();
        if let Some(expected) = &d.motor_id
            && model.check_motor(expected).is_err()
        {
            return Err(fail(
                format!(
                    "motor_id: the tables {table_label} are calibrated for motor `{motor_id}`, \
                     the configuration expects `{expected}`; use the right table file or fix \
                     motor_id"
                ),
                format!("motor_id: tables are for motor `{motor_id}`, expected `{expected}`"),
            ));
        }
        // The model's extension terms (pmtemp diagnose) find their auxiliary channels
        // by name in this drive's aux_channels.
        let estimator = Estimator::with_aux_channels(model, d.estimator.clone(), &d.aux_channels)
            .map_err(|e| {
            // Name the key as it is written in the file.
            let text = match &e {
                EstimatorConfigError::Setting {
                    field,
                    value,
                    reason,
                } => format!("estimator.{field} = {value}: {reason}"),
                other => format!("estimator: {other}"),
            };
            fail(text.clone(), text)
        })?;
        out.push(LoadedDrive {
            config: d.clone(),
            estimator,
            table_label,
            motor_id,
            decimation: d.publish_decimation.unwrap_or(config.publish_decimation),
            staleness_timeout_ms: d
                .staleness_timeout_ms
                .unwrap_or(config.staleness_timeout_ms),
            max_pause_prediction_s: d
                .max_pause_prediction_s
                .or(config.max_pause_prediction_s)
                .unwrap_or(d.estimator.max_prediction_gap_s),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml_str(text, Path::new("/etc/pmtemp/pmtemp.toml"))
    }

    const MINIMAL: &str = r#"
[[drives]]
id = 0
tables = "builtin"
"#;

    #[test]
    fn minimal_config_takes_documented_defaults() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.namespace, "pmtemp");
        assert_eq!(c.publish_decimation, 1);
        assert_eq!(c.staleness_timeout_ms, 50.0);
        assert_eq!(c.status_period_ms, 100.0);
        assert_eq!(c.wait, WaitStrategy::Event);
        assert!(c.rt.is_empty());
    }

    #[test]
    fn unknown_keys_are_errors_that_name_the_key() {
        let e = parse(&format!("namspace = \"x\"\n{MINIMAL}"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("namspace"), "{e}");
        assert!(e.contains("pmtemp.toml"), "{e}");
        let e = parse(&format!("{MINIMAL}colour = 1\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("colour"), "{e}");
        let e = parse(&format!("[rt]\nlock_mem = true\n{MINIMAL}"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("lock_mem"), "{e}");
    }

    #[test]
    fn wait_strategies_parse() {
        let c = parse(&format!(
            "wait = {{ strategy = \"adaptive\", period_us = 50, wake_ahead_us = 10 }}\n{MINIMAL}"
        ))
        .unwrap();
        assert_eq!(
            c.wait,
            WaitStrategy::Adaptive {
                period_us: 50.0,
                wake_ahead_us: 10.0
            }
        );
        let c = parse(&format!("wait = {{ strategy = \"poll\" }}\n{MINIMAL}")).unwrap();
        assert_eq!(c.wait, WaitStrategy::Poll);
        let c = parse(&format!("wait = {{ strategy = \"semaphore\" }}\n{MINIMAL}")).unwrap();
        assert_eq!(c.wait, WaitStrategy::Semaphore);
        let e = parse(&format!(
            "wait = {{ strategy = \"adaptive\", period_us = 50, wake_ahead_us = 60 }}\n{MINIMAL}"
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("wait.wake_ahead_us"), "{e}");
        let c = parse(&format!(
            "wait = {{ strategy = \"timer\", period_us = 1000 }}\n{MINIMAL}"
        ))
        .unwrap();
        assert_eq!(c.wait, WaitStrategy::Timer { period_us: 1000.0 });
        let e = parse(&format!(
            "wait = {{ strategy = \"timer\", period_us = 0 }}\n{MINIMAL}"
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("wait.period_us"), "{e}");
        let e = parse(&format!("wait = {{ strategy = \"sleepy\" }}\n{MINIMAL}"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("sleepy"), "{e}");
    }

    #[test]
    fn validation_errors_name_the_key() {
        let cases = [
            ("publish_decimation = 0\n", "publish_decimation"),
            ("staleness_timeout_ms = -1\n", "staleness_timeout_ms"),
            ("status_period_ms = 0\n", "status_period_ms"),
            ("namespace = \"a b\"\n", "namespace"),
            ("log_level = \"pmtemp=loud\"\n", "log_level"),
            ("publish_decimation = 1001\n", "publish_decimation = 1001"),
            (
                "rt = { sched_fifo_priority = 120 }\n",
                "rt.sched_fifo_priority",
            ),
        ];
        for (prefix, key) in cases {
            let e = parse(&format!("{prefix}{MINIMAL}"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "`{prefix}` gave `{e}`");
        }
        let e = parse(&format!("{MINIMAL}{MINIMAL}"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("drives[1].id"), "{e}");
        let e = parse("namespace = \"x\"\n").unwrap_err().to_string();
        assert!(e.contains("drives"), "{e}");
        let e = parse(&format!(
            "{MINIMAL}aux_channels = [\"a\", \"b\", \"c\", \"d\", \"e\"]\n"
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("drives[0].aux_channels"), "{e}");
    }

    #[test]
    fn relative_table_paths_are_relative_to_the_config_file() {
        assert_eq!(
            table_path(Path::new("/etc/pmtemp/pmtemp.toml"), "m.bin"),
            PathBuf::from("/etc/pmtemp/m.bin")
        );
        assert_eq!(
            table_path(Path::new("/etc/pmtemp/pmtemp.toml"), "/var/x.bin"),
            PathBuf::from("/var/x.bin")
        );
    }

    #[test]
    fn builtin_tables_load_and_a_wrong_motor_is_refused() {
        let path = Path::new("/etc/pmtemp/pmtemp.toml");
        let c = parse(MINIMAL).unwrap();
        let drives = load_drives(&c, path).unwrap();
        assert_eq!(drives[0].table_label, "builtin");
        let c = parse(&format!("{MINIMAL}motor_id = \"some-other-motor\"\n")).unwrap();
        let e = load_drives(&c, path).unwrap_err().to_string();
        assert!(e.contains("drives[0]") && e.contains("motor_id"), "{e}");
        let c = parse("[[drives]]\nid = 3\ntables = \"missing.bin\"\n").unwrap();
        let e = load_drives(&c, path).unwrap_err().to_string();
        assert!(e.contains("missing.bin") && e.contains("id 3"), "{e}");
    }

    #[test]
    fn estimator_errors_name_the_dotted_key() {
        let path = Path::new("/etc/pmtemp/pmtemp.toml");
        let c = parse(&format!(
            "{MINIMAL}[drives.estimator]\nsettle_time_s = -1\n"
        ))
        .unwrap();
        let e = load_drives(&c, path).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("drives[0]") && text.contains("estimator.settle_time_s = -1"),
            "{text}"
        );
        assert!(
            e.status_text()
                .starts_with("pmtemp.toml: drives[0].estimator.settle_time_s = -1"),
            "{}",
            e.status_text()
        );
        let e = parse(&format!("{MINIMAL}[drives.estimator]\nsettle_time = 1\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("settle_time"), "{e}");
    }

    #[test]
    fn status_text_keeps_key_and_reason_without_paths() {
        let long = Path::new("/srv/some/very/long/installation/directory/pmtemp.toml");
        let c = parse("[[drives]]\nid = 3\ntables = \"missing.bin\"\n").unwrap();
        let e = load_drives(&c, long).unwrap_err();
        let t = e.status_text();
        assert!(
            t.starts_with("pmtemp.toml: drives[0].tables: cannot read the file"),
            "{t}"
        );
        assert!(!t.contains("/srv"), "{t}");
        assert!(e.to_string().contains("/srv/some/very/long"), "{e}");

        let e = Config::from_toml_str("namespace = \"x\"\nthis is not toml\n", long).unwrap_err();
        let t = e.status_text();
        assert!(
            t.starts_with("pmtemp.toml: TOML parse error at line 2"),
            "{t}"
        );
        assert!(!t.contains('\n'), "{t}");

        let c = parse(&format!("{MINIMAL}motor_id = \"other-motor\"\n")).unwrap();
        let t = load_drives(&c, long).unwrap_err().status_text();
        assert!(
            t.contains("drives[0].motor_id") && t.contains("other-motor"),
            "{t}"
        );
    }

    #[test]
    fn shipped_example_config_is_valid() {
        let text = include_str!("../../assets/pmtemp.toml");
        let c = parse(text).unwrap();
        assert!(!c.drives.is_empty());
    }

    /// `pmtemp.toml` documents every key with its default (and the README's stated
    /// defaults are checked against it by `shared/tests/readme_defaults.rs`), so the file
    /// must mean exactly what the built-in defaults mean.
    #[test]
    fn shipped_example_config_states_the_built_in_defaults() {
        let shipped = parse(include_str!("../../assets/pmtemp.toml")).unwrap();
        assert_eq!(
            shipped,
            parse(MINIMAL).unwrap(),
            "service/assets/pmtemp.toml differs from the built-in defaults: change the \
             file's value (or the default) so both say the same"
        );
    }

    #[test]
    fn a_misspelt_log_level_is_refused_with_the_valid_values() {
        let e = parse(&format!("log_level = \"warnig\"\n{MINIMAL}"))
            .unwrap_err()
            .to_string();
        for needle in ["log_level", "warnig", "`error`", "`warn`", "`trace`"] {
            assert!(e.contains(needle), "`{needle}` missing: {e}");
        }
        // A tracing filter directive is not a level either (RUST_LOG takes those).
        assert!(parse(&format!("log_level = \"info,pmtemp=debug\"\n{MINIMAL}")).is_err());
        for level in ["error", "warn", "info", "debug", "trace"] {
            let c = parse(&format!("log_level = \"{level}\"\n{MINIMAL}")).unwrap();
            assert_eq!(c.log_level.as_str(), level);
        }
    }

    #[test]
    fn the_pause_prediction_bound_defaults_to_the_estimators_and_is_checked() {
        let path = Path::new("/etc/pmtemp/pmtemp.toml");
        let c = parse(MINIMAL).unwrap();
        let d = &load_drives(&c, path).unwrap()[0];
        assert_eq!(
            d.max_pause_prediction_s,
            EstimatorConfig::default().max_prediction_gap_s
        );
        let c = parse(&format!("max_pause_prediction_s = 30.0\n{MINIMAL}")).unwrap();
        assert_eq!(
            load_drives(&c, path).unwrap()[0].max_pause_prediction_s,
            30.0
        );
        let c = parse(&format!(
            "max_pause_prediction_s = 30.0\n{MINIMAL}max_pause_prediction_s = 5\n"
        ))
        .unwrap();
        assert_eq!(
            load_drives(&c, path).unwrap()[0].max_pause_prediction_s,
            5.0
        );
        for (text, shown) in [
            (
                format!("max_pause_prediction_s = 900.0\n{MINIMAL}"),
                "max_pause_prediction_s (for drives[0]) = 900",
            ),
            (
                format!("{MINIMAL}max_pause_prediction_s = 0.01\n"),
                "drives[0].max_pause_prediction_s = 0.01",
            ),
            (
                format!("{MINIMAL}max_pause_prediction_s = nan\n"),
                "drives[0].max_pause_prediction_s = NaN",
            ),
            (
                format!(
                    "{MINIMAL}max_pause_prediction_s = 120\n[drives.estimator]\n\
                     max_prediction_gap_s = 60\n"
                ),
                "drives[0].max_pause_prediction_s = 120",
            ),
        ] {
            let e = parse(&text).unwrap_err().to_string();
            assert!(
                e.contains(shown) && e.contains("max_prediction_gap_s") && e.contains("staleness"),
                "`{text}` gave `{e}`"
            );
        }
    }

    #[test]
    fn decimation_is_bounded_globally_and_per_drive() {
        assert!(parse(&format!("publish_decimation = 1000\n{MINIMAL}")).is_ok());
        let e = parse(&format!("publish_decimation = 4294967295\n{MINIMAL}"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("publish_decimation = 4294967295") && e.contains("1000"),
            "{e}"
        );
        let e = parse(&format!("{MINIMAL}publish_decimation = 5000\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("drives[0].publish_decimation = 5000"), "{e}");
    }

    #[test]
    fn plausibility_limits_must_be_finite_and_physical() {
        let cases = [
            ("max_abs_current_a = inf", "max_abs_current_a = inf"),
            ("max_abs_current_a = 1e9", "max_abs_current_a = 1000000000"),
            ("max_abs_current_a = 0.0", "max_abs_current_a = 0"),
            ("max_abs_voltage_v = inf", "max_abs_voltage_v = inf"),
            ("max_abs_speed_rad_s = inf", "max_abs_speed_rad_s = inf"),
            (
                "speed_range_margin_rad_s = inf",
                "speed_range_margin_rad_s = inf",
            ),
            (
                "current_range_margin_a = nan",
                "current_range_margin_a = NaN",
            ),
            ("min_plausible_temp_c = -inf", "min_plausible_temp_c = -inf"),
            ("min_plausible_temp_c = -300", "min_plausible_temp_c = -300"),
            ("max_plausible_temp_c = inf", "max_plausible_temp_c = inf"),
            ("max_plausible_temp_c = 5000", "max_plausible_temp_c = 5000"),
        ];
        for (line, shown) in cases {
            let e = parse(&format!("{MINIMAL}[drives.estimator]\n{line}\n"))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(&format!("drives[0].estimator.{shown}")) && e.contains("finite"),
                "`{line}` gave `{e}`"
            );
        }
        // The shipped defaults are within the bounds.
        let c = parse(&format!("{MINIMAL}[drives.estimator]\n")).unwrap();
        assert!(check_estimator_limits("x", &c.drives[0].estimator).is_ok());
    }
}
