//! `bridge.toml`: which cabinet, which drives, how often, and where the Zenoh network is.
//!
//! Every key is documented in `bridge/assets/bridge.toml`. Errors name the file and the
//! key, and say what to do.

use pmtemp_client::protection::{FailSafeAction, ProtectionConfig};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// First key-expression chunk after `pmtemp/`: the plant or site.
    pub site: String,
    /// Second chunk: this cabinet (one bridge per cabinet).
    pub cabinet: String,
    /// Drive ids of the cabinet's daemon (its `[[drives]] id`s).
    pub drives: Vec<u32>,
    /// iceoryx2 namespace of the cabinet's daemon (its `namespace`).
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// Same iceoryx2 config file the daemon uses, if it uses one.
    #[serde(default)]
    pub iceoryx2_config_file: Option<PathBuf>,
    /// Estimates and status per drive and second on Zenoh; the newest wins in between.
    #[serde(default = "default_rate")]
    pub estimate_rate_hz: f64,
    /// How often the cabinet's observer services are read: bounds the alarm delay the
    /// bridge adds.
    #[serde(default = "default_poll")]
    pub poll_interval_ms: f64,
    /// Alarms kept per drive for an outage of the Zenoh network (the oldest are dropped
    /// beyond it, and counted).
    #[serde(default = "default_alarm_buffer")]
    pub alarm_buffer: usize,
    /// Alarms raised this long before the network was lost are sent again after it (the
    /// last ones before a loss may have gone into a dead connection).
    #[serde(default = "default_replay_window")]
    pub alarm_replay_window_ms: f64,
    /// SCHED_FIFO priority of the bridge (poll loop and Zenoh's threads), below the
    /// daemon's; none: normal scheduling.
    #[serde(default)]
    pub sched_fifo_priority: Option<u8>,
    pub protection: ProtectionSettings,
    #[serde(default)]
    pub zenoh: ZenohSettings,
}

/// The thresholds the bridge judges alarms by: those of the cabinet's protection
/// software, so that the plant sees the levels the drive acts on.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtectionSettings {
    pub warn_c: f64,
    pub derate_c: f64,
    pub trip_c: f64,
    #[serde(default)]
    pub hysteresis_c: f64,
    #[serde(default = "default_margin")]
    pub uncertainty_margin_sigmas: f64,
    #[serde(default = "default_max_uncertainty")]
    pub max_uncertainty_c: f64,
    /// An estimate whose data is older than this is stale (the client's `max_age`).
    #[serde(default = "default_max_age")]
    pub max_age_ms: f64,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// `client` (default: through a router) or `peer`.
    #[serde(default)]
    pub mode: Option<String>,
    /// Endpoints to connect to, e.g. `["tcp/10.0.0.1:7447"]`.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints to listen on (peer mode).
    #[serde(default)]
    pub listen: Vec<String>,
    /// A Zenoh configuration file (JSON5) loaded first: TLS, access control, user and
    /// password, anything Zenoh offers; `mode`, `connect` and `listen` above override it.
    #[serde(default)]
    pub config_file: Option<PathBuf>,
}

fn default_namespace() -> String {
    pmtemp_shared::DEFAULT_NAMESPACE.to_string()
}
fn default_rate() -> f64 {
    10.0
}
fn default_poll() -> f64 {
    // 1 ms costs 2.3-3.1 % of a core for 4 drives at 20 kHz on a loaded 2-vCPU machine, 2 ms
    // 1.7-1.8 % (the budget is 2 %); the alarm delay it adds stays within 2 ms.
    2.0
}
fn default_alarm_buffer() -> usize {
    1024
}
fn default_replay_window() -> f64 {
    2000.0
}
fn default_margin() -> f64 {
    ProtectionConfig::DEFAULT_UNCERTAINTY_MARGIN_SIGMAS
}
fn default_max_uncertainty() -> f64 {
    ProtectionConfig::DEFAULT_MAX_UNCERTAINTY_C
}
fn default_max_age() -> f64 {
    100.0
}

/// A key-expression chunk: no `/`, no wildcards or selector characters.
fn valid_chunk(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
}

impl BridgeConfig {
    pub fn load(path: &Path) -> anyhow::Result<BridgeConfig> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// `origin` names the file in errors.
    pub fn parse(text: &str, origin: &str) -> anyhow::Result<BridgeConfig> {
        let cfg: BridgeConfig =
            toml::from_str(text).map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
        cfg.validate()
            .map_err(|(key, problem)| anyhow::anyhow!("{origin}: `{key}` {problem}"))?;
        Ok(cfg)
    }

    fn validate(&self) -> Result<(), (&'static str, String)> {
        let chunk = "must be letters, digits, '-', '_' or '.' (one key-expression chunk: no '/', \
                     '*', '$', '?', '#')";
        if !valid_chunk(&self.site) {
            return Err(("site", format!("{:?} {chunk}", self.site)));
        }
        if !valid_chunk(&self.cabinet) {
            return Err(("cabinet", format!("{:?} {chunk}", self.cabinet)));
        }
        if self.drives.is_empty() {
            return Err(("drives", "must list at least one drive id".into()));
        }
        let mut sorted = self.drives.clone();
        sorted.sort_unstable();
        if sorted.windows(2).any(|w| w[0] == w[1]) {
            return Err(("drives", "lists a drive twice".into()));
        }
        if self.namespace.is_empty() {
            return Err((
                "namespace",
                "must not be empty (the daemon's default is \"pmtemp\")".into(),
            ));
        }
        if !(self.estimate_rate_hz > 0.0 && self.estimate_rate_hz <= 1000.0) {
            return Err((
                "estimate_rate_hz",
                format!("= {} must be in (0, 1000]", self.estimate_rate_hz),
            ));
        }
        if !(self.poll_interval_ms >= 0.1 && self.poll_interval_ms <= 100.0) {
            return Err((
                "poll_interval_ms",
                format!("= {} must be in [0.1, 100]", self.poll_interval_ms),
            ));
        }
        if !(1..=1_000_000).contains(&self.alarm_buffer) {
            return Err((
                "alarm_buffer",
                format!("= {} must be in 1..=1000000", self.alarm_buffer),
            ));
        }
        if !(self.alarm_replay_window_ms >= 0.0 && self.alarm_replay_window_ms <= 600_000.0) {
            return Err((
                "alarm_replay_window_ms",
                format!("= {} must be in [0, 600000]", self.alarm_replay_window_ms),
            ));
        }
        if let Some(p) = self.sched_fifo_priority
            && !(1..=99).contains(&p)
        {
            return Err((
                "sched_fifo_priority",
                format!("= {p} must be 1..=99 (SCHED_FIFO range; leave it out for none)"),
            ));
        }
        if !(self.protection.max_age_ms > 0.0 && self.protection.max_age_ms.is_finite()) {
            return Err((
                "protection.max_age_ms",
                format!("= {} must be > 0", self.protection.max_age_ms),
            ));
        }
        pmtemp_client::protection::Protection::new(self.protection_config())
            .map_err(|e| ("protection", format!("is refused: {e}")))?;
        match self.zenoh.mode.as_deref() {
            None | Some("client") | Some("peer") => {}
            Some(other) => {
                return Err((
                    "zenoh.mode",
                    format!(
                        "= {other:?} must be \"client\" or \"peer\" (run a router with `pmtemp-bridge router`)"
                    ),
                ));
            }
        }
        Ok(())
    }

    pub fn protection_config(&self) -> ProtectionConfig {
        let p = &self.protection;
        ProtectionConfig {
            warn_c: p.warn_c,
            derate_c: p.derate_c,
            trip_c: p.trip_c,
            hysteresis_c: p.hysteresis_c,
            uncertainty_margin_sigmas: p.uncertainty_margin_sigmas,
            max_uncertainty_c: p.max_uncertainty_c,
            // The bridge reports levels; it acts on nothing, so the fail-safe action only
            // decides the factor it reports.
            fail_safe: FailSafeAction::Trip,
            ..Default::default()
        }
    }

    pub fn max_age(&self) -> Duration {
        Duration::from_secs_f64(self.protection.max_age_ms / 1e3)
    }

    pub fn poll_interval(&self) -> Duration {
        Duration::from_secs_f64(self.poll_interval_ms / 1e3)
    }

    pub fn estimate_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.estimate_rate_hz)
    }

    pub fn replay_window(&self) -> Duration {
        Duration::from_secs_f64(self.alarm_replay_window_ms / 1e3)
    }

    /// `pmtemp/<site>/<cabinet>/drive-<n>`.
    pub fn drive_prefix(&self, drive: u32) -> String {
        format!("pmtemp/{}/{}/drive-{drive}", self.site, self.cabinet)
    }

    /// `pmtemp/<site>/<cabinet>/**`: what this bridge's queryable answers.
    pub fn cabinet_keys(&self) -> String {
        format!("pmtemp/{}/{}/**", self.site, self.cabinet)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
site = "plant-a"
cabinet = "cab-1"
drives = [0, 1]
[protection]
warn_c = 120
derate_c = 130
trip_c = 150
"#;

    #[test]
    fn defaults_are_ten_hertz_and_a_two_millisecond_poll() {
        let c = BridgeConfig::parse(GOOD, "bridge.toml").unwrap();
        assert_eq!(c.estimate_rate_hz, 10.0);
        assert_eq!(c.poll_interval_ms, 2.0);
        assert_eq!(c.namespace, "pmtemp");
        assert_eq!(c.drive_prefix(1), "pmtemp/plant-a/cab-1/drive-1");
        assert_eq!(c.cabinet_keys(), "pmtemp/plant-a/cab-1/**");
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let bad = GOOD.replace("cab-1", "cab/1");
        let e = BridgeConfig::parse(&bad, "b.toml").unwrap_err().to_string();
        assert!(e.contains("b.toml") && e.contains("`cabinet`"), "{e}");
        let bad = GOOD.replace("[protection]", "estimate_rate_hz = 0\n[protection]");
        let e = BridgeConfig::parse(&bad, "b.toml").unwrap_err().to_string();
        assert!(e.contains("`estimate_rate_hz`"), "{e}");
        let bad = GOOD.replace("trip_c = 150", "trip_c = 125");
        let e = BridgeConfig::parse(&bad, "b.toml").unwrap_err().to_string();
        assert!(e.contains("`protection`"), "{e}");
        let bad = format!("{GOOD}\n[zenoh]\nmode = \"router\"\n");
        let e = BridgeConfig::parse(&bad, "b.toml").unwrap_err().to_string();
        assert!(e.contains("`zenoh.mode`"), "{e}");
        let bad = GOOD.replace(
            "drives = [0, 1]",
            "drives = [0, 1]\nsched_fifo_priority = 0",
        );
        let e = BridgeConfig::parse(&bad, "b.toml").unwrap_err().to_string();
        assert!(e.contains("`sched_fifo_priority`"), "{e}");
        let good = GOOD.replace(
            "drives = [0, 1]",
            "drives = [0, 1]\nsched_fifo_priority = 20",
        );
        let c = BridgeConfig::parse(&good, "b.toml").unwrap();
        assert_eq!(c.sched_fifo_priority, Some(20));
        let bad = GOOD.replace("drives = [0, 1]", "drives = [0, 1]\ncolour = 3");
        let e = BridgeConfig::parse(&bad, "b.toml").unwrap_err().to_string();
        assert!(e.contains("b.toml") && e.contains("colour"), "{e}");
    }

    #[test]
    fn the_documented_example_parses() {
        let text = include_str!("../assets/bridge.toml");
        BridgeConfig::parse(text, "assets/bridge.toml").unwrap();
    }
}
