//! The live terminal view of `pmtemp watch`: the estimates and status of one or more
//! drives, read and rendered.
//!
//! Opens the daemon's observer services of each drive, `observers/estimates` and
//! `observers/status` (never creates them), which carry the same estimates and status as
//! the protection clients' services but have a subscriber limit of their own (`[limits]
//! observers` of the daemon): a watcher never takes a protection client's slot. Redraws every `--interval-ms`: in place with ANSI escapes on a terminal, as
//! one plain `key=value` line per drive otherwise (or with `--plain`). `--once` prints a
//! single snapshot and exits. Freshness follows the client library: an estimate older
//! than `--max-age-ms` is STALE, one not flagged VALID is INVALID.
//!
//! A drive whose daemon is not running yet is shown as `absent` and picked up as soon as
//! its services appear; a daemon that restarts is picked up again.

use anyhow::Context;
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use pmtemp_shared::{
    DriveState, DriveStatus, ServiceNames, ServicePayload, TemperatureEstimate, flags,
};
use std::fmt::Write as _;
use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// What `pmtemp watch` shows, and how often.
#[derive(Debug, Clone)]
pub struct Options {
    /// iceoryx2 namespace the daemon uses.
    pub namespace: String,
    /// Drive to show; repeat for several (`--drive 0 --drive 1`).
    pub drives: Vec<u32>,
    /// Redraw period.
    pub interval_ms: u64,
    /// Estimates older than this are shown as STALE.
    pub max_age_ms: u64,
    /// Print one snapshot and exit; fails (exit 1) if a drive sent no estimate within
    /// `--wait-ms`.
    pub once: bool,
    /// With `--once`: how long to wait for the first estimate and status of every drive.
    pub wait_ms: u64,
    /// Plain lines even when stdout is a terminal.
    pub plain: bool,
}

fn flag_names(bits: u32) -> String {
    flags::FlagNames(bits).to_string()
}

type OpenFeed<T> = (
    pmtemp_shared::PubSubFactory<T>,
    Subscriber<ipc::Service, T, ()>,
);

/// One publish-subscribe service opened for reading, or why not.
struct Feed<T: ServicePayload + ?Sized> {
    name: ServiceName,
    port: Option<OpenFeed<T>>,
    newest: Option<T::Message>,
    error: Option<String>,
}

impl<T: ServicePayload + ?Sized> Feed<T> {
    fn new(name: &str) -> anyhow::Result<Self> {
        Ok(Self {
            name: ServiceName::new(name)
                .map_err(|e| anyhow::anyhow!("invalid service name {name:?}: {e:?}"))?,
            port: None,
            newest: None,
            error: None,
        })
    }

    /// Opens the service if needed, then drains it to the newest sample. Returns whether
    /// something new arrived.
    fn poll(&mut self, node: &Node<ipc::Service>) -> bool {
        if self.port.is_none() {
            match T::open(node.service_builder(&self.name).publish_subscribe::<T>()) {
                Ok(factory) => match factory.subscriber_builder().create() {
                    Ok(sub) => {
                        self.port = Some((factory, sub));
                        self.error = None;
                    }
                    Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers) => {
                        self.error = Some(format!(
                            "all {} observer slots of {} are taken (by other watchers or \
                             bridges); stop one, or raise `[limits] observers` of the daemon \
                             (protection clients are not affected)",
                            factory.static_config().max_subscribers(),
                            self.name.as_str()
                        ))
                    }
                    Err(e) => self.error = Some(format!("cannot subscribe: {e:?}")),
                },
                Err(
                    PublishSubscribeOpenError::DoesNotExist
                    | PublishSubscribeOpenError::IsMarkedForDestruction
                    | PublishSubscribeOpenError::HangsInCreation,
                ) => self.error = None,
                Err(PublishSubscribeOpenError::IncompatibleTypes) => {
                    self.error = Some(
                        "daemon uses another message layout; run watch and daemon from the same \
                         pmtemp build"
                            .into(),
                    )
                }
                Err(e) => self.error = Some(format!("cannot open: {e:?}")),
            }
        }
        let Some((factory, sub)) = &self.port else {
            return false;
        };
        let got = match T::drain_newest(sub) {
            Ok(Some(m)) => {
                self.newest = Some(m);
                self.error = None;
                true
            }
            Ok(None) => false,
            Err(e) => {
                self.error = Some(format!("cannot receive: {e:?}"));
                false
            }
        };
        if !got && factory.dynamic_config().number_of_publishers() == 0 {
            // Nobody publishes: let go so that a daemon that recreates the service is
            // found on the next poll.
            self.port = None;
        }
        got
    }
}

struct DriveView {
    drive_id: u32,
    estimates: Feed<[TemperatureEstimate]>,
    status: Feed<DriveStatus>,
}

/// Freshness as the client library defines it.
fn freshness(
    est: Option<&TemperatureEstimate>,
    now_ns: u64,
    max_age_ns: u64,
    present: bool,
) -> &'static str {
    match est {
        None if present => "waiting",
        None => "absent",
        Some(e) => match now_ns.checked_sub(e.publish_timestamp_ns) {
            Some(age) if age <= max_age_ns => {
                if e.is_valid() && e.t_magnet_filtered_c.is_finite() {
                    "FRESH"
                } else {
                    "INVALID"
                }
            }
            _ => "STALE",
        },
    }
}

fn age_ms(ts_ns: u64, now_ns: u64) -> String {
    match now_ns.checked_sub(ts_ns) {
        Some(a) => format!("{:.1}", a as f64 / 1e6),
        None => "future".into(),
    }
}

fn tables(e: &TemperatureEstimate) -> String {
    let n = usize::from(e.table_count).min(e.t_magnet_per_table_c.len());
    if n == 0 {
        return "none".into();
    }
    e.t_magnet_per_table_c[..n]
        .iter()
        .map(|t| format!("{t:.2}"))
        .collect::<Vec<_>>()
        .join(",")
}

fn selection(mode: u8) -> &'static str {
    match mode {
        0 => "nearest",
        1 => "blend",
        _ => "unknown",
    }
}

fn state_name(s: &DriveStatus) -> &'static str {
    match s.drive_state() {
        DriveState::Waiting => "Waiting",
        DriveState::Running => "Running",
        DriveState::Stale => "Stale",
        DriveState::Fault => "Fault",
    }
}

fn last_sample_age(s: &DriveStatus) -> String {
    if s.last_sample_age_ns == u64::MAX {
        "never".into()
    } else {
        format!("{:.1}", s.last_sample_age_ns as f64 / 1e6)
    }
}

impl DriveView {
    fn present(&self) -> bool {
        self.estimates
            .port
            .as_ref()
            .is_some_and(|(f, _)| f.dynamic_config().number_of_publishers() > 0)
    }

    fn plain_line(&self, now_ns: u64, max_age_ns: u64) -> String {
        let mut line = String::new();
        let est = self.estimates.newest.as_ref();
        let _ = write!(
            line,
            "drive={} estimate={}",
            self.drive_id,
            freshness(est, now_ns, max_age_ns, self.present())
        );
        if let Some(e) = est {
            let _ = write!(
                line,
                " age_ms={} seq={} t_filtered_c={:.2} t_raw_c={:.2} uncertainty_c={:.2} \
                 tables_c={} table_in_use={} selection={} parameter_set={} flags={}",
                age_ms(e.publish_timestamp_ns, now_ns),
                e.sequence,
                e.t_magnet_filtered_c,
                e.t_magnet_raw_c,
                e.uncertainty_c,
                tables(e),
                e.table_in_use,
                selection(e.selection_mode),
                e.parameter_set,
                flag_names(e.flags)
            );
        }
        match &self.status.newest {
            Some(s) => {
                let _ = write!(
                    line,
                    " status={} status_age_ms={} uptime_s={:.1} samples_in={} lost={} invalid={} \
                     late={} estimates_out={} last_sample_age_ms={} error={:?}",
                    state_name(s),
                    age_ms(s.publish_timestamp_ns, now_ns),
                    s.uptime_ns as f64 / 1e9,
                    s.samples_in,
                    s.samples_lost,
                    s.samples_invalid,
                    s.samples_late,
                    s.estimates_out,
                    last_sample_age(s),
                    s.last_error()
                );
            }
            None => line.push_str(" status=none"),
        }
        for err in [&self.estimates.error, &self.status.error]
            .into_iter()
            .flatten()
        {
            let _ = write!(line, " problem={err:?}");
        }
        line
    }

    fn block(&self, out: &mut String, now_ns: u64, max_age_ns: u64) {
        let est = self.estimates.newest.as_ref();
        let fresh = freshness(est, now_ns, max_age_ns, self.present());
        let colour = match fresh {
            "FRESH" => "\x1b[32m",
            "INVALID" => "\x1b[33m",
            _ => "\x1b[31m",
        };
        let _ = writeln!(
            out,
            "\x1b[1mdrive {}\x1b[0m  {colour}{fresh}\x1b[0m",
            self.drive_id
        );
        match est {
            Some(e) => {
                let _ = writeln!(
                    out,
                    "  magnet   filtered {:8.2} °C   raw {:8.2} °C   ±{:.2} °C",
                    e.t_magnet_filtered_c, e.t_magnet_raw_c, e.uncertainty_c
                );
                let _ = writeln!(
                    out,
                    "  tables   {}   in use #{}   {}   parameter set {}",
                    match tables(e).as_str() {
                        "none" => "none".to_string(),
                        t => format!("{t} °C"),
                    },
                    e.table_in_use,
                    selection(e.selection_mode),
                    e.parameter_set
                );
                let _ = writeln!(
                    out,
                    "  flags    {}   seq {}   age {} ms",
                    flag_names(e.flags),
                    e.sequence,
                    age_ms(e.publish_timestamp_ns, now_ns)
                );
            }
            None => {
                let _ = writeln!(out, "  no estimate received");
            }
        }
        match &self.status.newest {
            Some(s) => {
                let _ = writeln!(
                    out,
                    "  daemon   {}   up {:.1} s   status age {} ms   last sample {}",
                    state_name(s),
                    s.uptime_ns as f64 / 1e9,
                    age_ms(s.publish_timestamp_ns, now_ns),
                    match last_sample_age(s).as_str() {
                        "never" => "never".to_string(),
                        ms => format!("{ms} ms ago"),
                    }
                );
                let _ = writeln!(
                    out,
                    "  samples  in {}   lost {}   invalid {}   late {}   estimates out {}",
                    s.samples_in,
                    s.samples_lost,
                    s.samples_invalid,
                    s.samples_late,
                    s.estimates_out
                );
                if !s.last_error().is_empty() {
                    let _ = writeln!(out, "  error    {}", s.last_error());
                }
            }
            None => {
                let _ = writeln!(out, "  no status received");
            }
        }
        for err in [&self.estimates.error, &self.status.error]
            .into_iter()
            .flatten()
        {
            let _ = writeln!(out, "  \x1b[31mproblem  {err}\x1b[0m");
        }
        out.push('\n');
    }
}

pub fn run(args: &Options) -> anyhow::Result<()> {
    anyhow::ensure!(
        !args.drives.is_empty(),
        "--drive: give at least one drive id"
    );
    anyhow::ensure!(args.interval_ms > 0, "--interval-ms must be greater than 0");
    crate::ipc::init_iceoryx2_logging();
    let node = NodeBuilder::new()
        .name(&NodeName::new("pmtemp-watch").context("node name")?)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create the iceoryx2 node: {e:?}"))?;
    let mut drives = Vec::new();
    for &drive_id in &args.drives {
        let names = ServiceNames::new(&args.namespace, drive_id);
        drives.push(DriveView {
            drive_id,
            estimates: Feed::new(&names.observer_estimates)?,
            status: Feed::new(&names.observer_status)?,
        });
    }
    let max_age_ns = args.max_age_ms.saturating_mul(1_000_000);
    let interval = Duration::from_millis(args.interval_ms);
    let stdout = std::io::stdout();

    if args.once {
        let deadline = Instant::now() + Duration::from_millis(args.wait_ms);
        loop {
            for d in &mut drives {
                d.estimates.poll(&node);
                d.status.poll(&node);
            }
            let complete = drives
                .iter()
                .all(|d| d.estimates.newest.is_some() && d.status.newest.is_some());
            if complete || Instant::now() >= deadline {
                break;
            }
            if node.wait(Duration::from_millis(10)).is_err() {
                break;
            }
        }
        let now_ns = crate::ipc::now_ns();
        let mut out = stdout.lock();
        for d in &drives {
            writeln!(out, "{}", d.plain_line(now_ns, max_age_ns))?;
        }
        let missing: Vec<String> = drives
            .iter()
            .filter(|d| d.estimates.newest.is_none())
            .map(|d| d.drive_id.to_string())
            .collect();
        // A watcher refused for the observer limit says so, not "is the daemon running".
        if let Some(refused) = drives
            .iter()
            .filter(|d| d.estimates.newest.is_none())
            .find_map(|d| d.estimates.error.clone())
        {
            anyhow::bail!(
                "no estimate from drive(s) {}: {refused}",
                missing.join(", ")
            );
        }
        anyhow::ensure!(
            missing.is_empty(),
            "no estimate from drive(s) {} within {} ms; is `pmtemp serve` running with \
             namespace {:?}?",
            missing.join(", "),
            args.wait_ms,
            args.namespace
        );
        return Ok(());
    }

    let fancy = !args.plain && stdout.is_terminal();
    if fancy {
        // Hide the cursor while redrawing; shown again on exit.
        print!("\x1b[?25l");
    }
    let result = (|| -> anyhow::Result<()> {
        loop {
            for d in &mut drives {
                d.estimates.poll(&node);
                d.status.poll(&node);
            }
            let now_ns = crate::ipc::now_ns();
            let mut out = stdout.lock();
            if fancy {
                let mut screen = String::from("\x1b[H\x1b[2J");
                let _ = writeln!(
                    screen,
                    "pmtemp watch   namespace {}   every {} ms   stale after {} ms   Ctrl-C quits\n",
                    args.namespace, args.interval_ms, args.max_age_ms
                );
                for d in &drives {
                    d.block(&mut screen, now_ns, max_age_ns);
                }
                out.write_all(screen.as_bytes())?;
            } else {
                for d in &drives {
                    writeln!(out, "{}", d.plain_line(now_ns, max_age_ns))?;
                }
            }
            out.flush()?;
            drop(out);
            // Returns an error on SIGINT/SIGTERM (iceoryx2 handles them for the node).
            if node.wait(interval).is_err() {
                return Ok(());
            }
        }
    })();
    if fancy {
        print!("\x1b[?25h");
        let _ = std::io::stdout().flush();
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_are_named() {
        assert_eq!(flag_names(0), "none");
        assert_eq!(flag_names(flags::VALID | flags::SETTLING), "VALID|SETTLING");
        assert_eq!(flag_names(flags::LOW_SPEED | 1 << 20), "LOW_SPEED|0x100000");
    }

    #[test]
    fn freshness_matches_the_client_rules() {
        let e = TemperatureEstimate {
            flags: flags::VALID,
            t_magnet_filtered_c: 80.0,
            publish_timestamp_ns: 1_000,
            ..Default::default()
        };
        assert_eq!(freshness(Some(&e), 1_500, 500, true), "FRESH");
        assert_eq!(freshness(Some(&e), 1_501, 500, true), "STALE");
        assert_eq!(freshness(Some(&e), 999, 500, true), "STALE");
        let inv = TemperatureEstimate {
            flags: flags::LOW_SPEED,
            ..e
        };
        assert_eq!(freshness(Some(&inv), 1_000, 500, true), "INVALID");
        assert_eq!(freshness(None, 0, 500, true), "waiting");
        assert_eq!(freshness(None, 0, 500, false), "absent");
    }

    #[test]
    fn plain_line_shows_estimate_and_status() {
        let mut view = DriveView {
            drive_id: 1,
            estimates: Feed::new("t/drive-1/estimates").unwrap(),
            status: Feed::new("t/drive-1/status").unwrap(),
        };
        let line = view.plain_line(0, 1);
        assert_eq!(line, "drive=1 estimate=absent status=none");
        view.estimates.newest = Some(TemperatureEstimate {
            drive_id: 1,
            flags: flags::VALID,
            sequence: 42,
            t_magnet_filtered_c: 85.25,
            t_magnet_raw_c: 86.0,
            t_magnet_per_table_c: [80.0, 90.5, 0.0, 0.0],
            table_count: 2,
            table_in_use: 1,
            publish_timestamp_ns: 1_000_000,
            ..Default::default()
        });
        let mut s = DriveStatus {
            drive_id: 1,
            state: DriveState::Running as u8,
            samples_in: 10,
            ..Default::default()
        };
        s.set_last_error("bad table");
        view.status.newest = Some(s);
        let line = view.plain_line(3_000_000, 10_000_000);
        assert!(
            line.starts_with("drive=1 estimate=FRESH age_ms=2.0 seq=42 t_filtered_c=85.25"),
            "{line}"
        );
        assert!(
            line.contains("tables_c=80.00,90.50 table_in_use=1 selection=nearest"),
            "{line}"
        );
        assert!(line.contains("flags=VALID status=Running"), "{line}");
        assert!(
            line.contains("samples_in=10") && line.contains("error=\"bad table\""),
            "{line}"
        );
        assert!(line.contains("last_sample_age_ms=never"), "{line}");
    }
}
