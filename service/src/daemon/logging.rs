//! `tracing` set-up for the pmtemp programs.
//!
//! Logs go to stderr. `RUST_LOG`, when set, wins over the configured level. Colours only
//! on a terminal, and no timestamps under systemd (`JOURNAL_STREAM` set), since the
//! journal stamps every line itself. The filter can be replaced at run time (SIGHUP
//! reload of the daemon's `log_level`).

use std::io::IsTerminal;

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Registry, reload};

/// Changes the level after start-up.
#[derive(Clone)]
pub struct LogHandle {
    handle: Option<reload::Handle<EnvFilter, Registry>>,
    from_env: bool,
}

impl std::fmt::Debug for LogHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogHandle")
            .field("from_env", &self.from_env)
            .finish()
    }
}

/// Checks a `log_level` value (a level or a full filter directive like
/// `info,pmtemp_service::daemon=debug`).
pub fn parse_filter(level: &str) -> Result<EnvFilter, String> {
    EnvFilter::try_new(level).map_err(|e| {
        format!("log_level = \"{level}\": {e} (use error, warn, info, debug or trace)")
    })
}

/// Installs the global subscriber. Call once per process; later calls return a handle
/// that does nothing.
pub fn init(default_level: &str) -> LogHandle {
    let from_env = std::env::var_os("RUST_LOG").is_some_and(|v| !v.is_empty());
    let filter = if from_env {
        EnvFilter::from_default_env()
    } else {
        parse_filter(default_level).unwrap_or_else(|_| EnvFilter::new("info"))
    };
    let (filter, handle) = reload::Layer::new(filter);
    let journal = std::env::var_os("JOURNAL_STREAM").is_some();
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false);
    let installed = if journal {
        Registry::default()
            .with(filter)
            .with(fmt.without_time())
            .try_init()
    } else {
        Registry::default().with(filter).with(fmt).try_init()
    };
    LogHandle {
        handle: installed.is_ok().then_some(handle),
        from_env,
    }
}

impl LogHandle {
    /// Applies a new configured level; ignored while `RUST_LOG` is in charge.
    pub fn set_level(&self, level: &str) -> Result<(), String> {
        if self.from_env {
            return Ok(());
        }
        let filter = parse_filter(level)?;
        if let Some(h) = &self.handle {
            h.reload(filter).map_err(|e| e.to_string())?;
        }
        Ok(())
    }
}
