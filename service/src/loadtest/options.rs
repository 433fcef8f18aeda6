//! The load test's options as `pmtemp loadtest` parses them (one set for every role:
//! the orchestrator passes them on to the subscriber processes it spawns).

use std::path::PathBuf;

use crate::producer::NotifyMode;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TransportChoice {
    Iceoryx2,
    Uds,
    /// Both, run after run, so that every report shows the ratio.
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitChoice {
    Event,
    Poll,
    Adaptive,
    All,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SubscriberChoice {
    /// The same strategy as the daemon's wait.
    Match,
    Event,
    Poll,
    Adaptive,
    /// A 1 kHz protection task reading the newest estimate.
    Cyclic,
    All,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    Orchestrator,
    Subscriber,
    /// The multi-drive protection subscriber (`--drives`).
    CabinetSubscriber,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Sample rate of the producer, Hz.
    #[arg(long, default_value_t = 20_000.0)]
    pub rate: f64,
    /// Seconds of samples per run.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Transport of samples and estimates.
    #[arg(long, value_enum, default_value = "iceoryx2")]
    pub transport: TransportChoice,
    /// The daemon's wait strategy (`all`: one run each).
    #[arg(long, value_enum, default_value = "event")]
    pub wait: WaitChoice,
    /// The subscriber's wait strategy.
    #[arg(long, value_enum, default_value = "match")]
    pub subscriber: SubscriberChoice,
    /// iceoryx2 event trigger(s) of the event-driven runs: `socket` (iceoryx2's default,
    /// a Unix datagram) and/or `semaphore` (`ipc::sem`: daemon `wait = { strategy =
    /// "semaphore" }`, producer `--event semaphore`, an event subscriber on the drive's
    /// semaphore estimate events). `socket,semaphore` runs both, side by side with uds.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "socket")]
    pub event: Vec<crate::ipc::EventTrigger>,
    /// Sweep the rates of `--sweep-rates` (each for `--duration`), per combination up to
    /// the first rate that loses samples.
    #[arg(long)]
    pub sweep: bool,
    /// Rates of the sweep, Hz, ascending.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1000,10000,20000,50000,100000,200000,300000,500000,1000000"
    )]
    pub sweep_rates: Vec<f64>,
    /// Print the JSON summary instead of the Markdown tables.
    #[arg(long)]
    pub json: bool,
    /// Write loadtest.md, loadtest.json and the SVG figures into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// SCHED_FIFO (and locked memory) for all three, from P to P+3: downstream first for
    /// processes that sleep (producer P+1, daemon P+2, subscriber P+3), P for one that
    /// polls, so that it never starves a process sharing its CPU. Without privileges each
    /// logs a warning and runs normally.
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// CPUs of producer, daemon and subscriber, e.g. `0,1,0`.
    #[arg(long, value_delimiter = ',')]
    pub cpus: Vec<usize>,
    /// Adaptive strategies (daemon and subscriber) wake this long before the next sample
    /// is due, µs (at most half a period).
    #[arg(long, default_value_t = 15.0)]
    pub wake_ahead_us: f64,
    /// The producer spins this long before each deadline instead of sleeping, µs.
    #[arg(long)]
    pub producer_spin_us: Option<f64>,
    /// When the producer notifies an event-driven daemon: after every sample, or `batch`
    /// (the same while it keeps up, once per 16 samples while it is more than 16 periods
    /// behind).
    #[arg(long, value_enum, default_value = "batch")]
    pub producer_notify: NotifyMode,
    /// Seconds of each machine-floor probe before the runs (freezes of each CPU, and a
    /// reference sleeper at the rate); 0 skips them.
    #[arg(long, default_value_t = 3.0)]
    pub floor_s: f64,
    /// Period of the cyclic subscriber, µs.
    #[arg(long, default_value_t = 1000.0)]
    pub cyclic_period_us: f64,
    /// Keep every run's directory (configuration, scenario, logs).
    #[arg(long)]
    pub keep_logs: bool,
    /// Exit with status 2 if any run lost a sample.
    #[arg(long)]
    pub require_zero_loss: bool,
    /// Several drives at `--rate` each: one producer process publishing them all, one
    /// daemon serving them all, one 1 kHz protection subscriber reading every drive; one
    /// run per `--strategy` and transport.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub drives: Option<u32>,
    /// Find the largest drive count of `--capacity-drives` that holds zero loss and an
    /// estimate age p99 ≤ 1 ms at the subscriber for `--duration`, per strategy and
    /// transport.
    #[arg(long)]
    pub capacity: bool,
    /// Drive counts a capacity search tries, ascending (it stops at the first that fails).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1,2,4,8,12,16,24,32,48,64"
    )]
    pub capacity_drives: Vec<u32>,
    /// Multi-drive wake-up strategies (`--drives`, `--capacity`); default all five.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub strategy: Vec<super::cabinet::Strategy>,
    /// `every-k`: the producer notifies once per this many samples per drive.
    #[arg(long, default_value_t = 16)]
    pub batch_samples: u32,
    /// `interval`: the producer notifies at most once per this many µs per drive.
    #[arg(long, default_value_t = 500.0)]
    pub batch_interval_us: f64,
    /// `timer`: the daemon's timer period, µs. 250 by default: the age a 1 kHz
    /// protection task sees is up to one timer period plus the drain of every drive plus
    /// its own phase; measured at 16 drives for 60 s, 250 µs held the 1 ms p99 (878 µs)
    /// and 500 µs did not (1133 µs), docs/loadtest/RESULTS.md.
    #[arg(long, default_value_t = 250.0)]
    pub timer_us: f64,
    /// Internal: this process is a run's subscriber.
    #[arg(long, value_enum, default_value = "orchestrator", hide = true)]
    pub role: Role,
    /// Internal (subscriber): the run's namespace.
    #[arg(long, hide = true)]
    pub namespace: Option<String>,
    /// Internal (subscriber): where to write the report.
    #[arg(long, hide = true)]
    pub out: Option<PathBuf>,
}
