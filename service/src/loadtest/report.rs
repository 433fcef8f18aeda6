//! The load test report: Markdown tables, a JSON summary and SVG figures (latency CDF
//! and tail per run; p99 against rate for a sweep), in the style of the calibration
//! report (plotters, SVG backend, no font files).

use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;

use crate::report::style::{PALETTE, canvas, draw_err};
use serde::{Deserialize, Serialize};

use super::floor::FloorReport;
use super::stats::LatencyStats;
use super::{DaemonWait, RunResult, SubscriberMode, SweepResult, format_rate};
use crate::ipc::EventTrigger;
use crate::producer::NotifyMode;
use crate::transport::Transport;

/// Where the numbers were taken.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    pub cpus: usize,
    pub cpu_model: String,
    pub kernel: String,
    pub hostname: String,
    pub pmtemp_version: String,
}

impl Machine {
    pub fn describe() -> Self {
        let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|m| m.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        // SAFETY: utsname is plain data; uname fills it with NUL-terminated strings.
        let mut u: libc::utsname = unsafe { std::mem::zeroed() };
        let (kernel, hostname) = if unsafe { libc::uname(&mut u) } == 0 {
            let text = |f: &[libc::c_char]| {
                let bytes: Vec<u8> = f
                    .iter()
                    .take_while(|&&c| c != 0)
                    .map(|&c| c as u8)
                    .collect();
                String::from_utf8_lossy(&bytes).into_owned()
            };
            (
                format!(
                    "{} {} {}",
                    text(&u.sysname),
                    text(&u.release),
                    text(&u.machine)
                ),
                text(&u.nodename),
            )
        } else {
            ("unknown".into(), "unknown".into())
        };
        Self {
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model,
            kernel,
            hostname,
            pmtemp_version: env!("CARGO_PKG_VERSION").into(),
        }
    }
}

/// p99 ratio uds ÷ iceoryx2 of runs that differ only in the transport.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ratio {
    pub wait: DaemonWait,
    pub subscriber: SubscriberMode,
    pub rate_hz: f64,
    /// The iceoryx2 run's event trigger.
    #[serde(default)]
    pub event: EventTrigger,
    pub sample_to_estimate_p99: f64,
    pub sample_to_estimate_p999: f64,
    /// `None` for the cyclic subscriber.
    pub sample_to_subscriber_p99: Option<f64>,
}

/// iceoryx2 default event ÷ semaphore event, of runs that differ only in the trigger
/// (above 1: the semaphore is faster, or cheaper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRatio {
    pub wait: DaemonWait,
    pub subscriber: SubscriberMode,
    pub rate_hz: f64,
    pub sample_to_estimate_p50: f64,
    pub sample_to_estimate_p99: f64,
    pub sample_to_estimate_p999: f64,
    /// `None` for the cyclic subscriber.
    pub sample_to_subscriber_p99: Option<f64>,
    /// Daemon CPU µs per sample.
    pub daemon_cpu_per_sample: f64,
    /// Producer CPU µs per sample.
    pub producer_cpu_per_sample: f64,
}

/// The whole load test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub machine: Machine,
    pub command: String,
    pub started_unix_s: u64,
    pub runs: Vec<RunResult>,
    pub ratios: Vec<Ratio>,
    /// Default event ÷ semaphore event (`--event socket,semaphore`).
    #[serde(default)]
    pub event_ratios: Vec<EventRatio>,
    pub sweeps: Vec<SweepResult>,
    /// Runs that could not be carried out, with the reason.
    pub failures: Vec<String>,
    /// The machine's own floor, probed before the runs (`--floor-s 0`: not probed).
    #[serde(default)]
    pub floor: Option<FloorReport>,
}

impl Summary {
    pub fn new(
        machine: Machine,
        command: String,
        started_unix_s: u64,
        runs: Vec<RunResult>,
        sweeps: Vec<SweepResult>,
        failures: Vec<String>,
        floor: Option<FloorReport>,
    ) -> Self {
        let ratios = ratios(&runs);
        let event_ratios = event_ratios(&runs);
        Self {
            machine,
            command,
            started_unix_s,
            runs,
            ratios,
            event_ratios,
            sweeps,
            failures,
            floor,
        }
    }

    /// The summary without the CDF points (what `--json` prints).
    pub fn compact(&self) -> Self {
        let mut s = self.clone();
        for r in &mut s.runs {
            let sub = &mut r.subscriber;
            sub.sample_to_estimate = sub.sample_to_estimate.without_cdf();
            sub.sample_to_subscriber = sub.sample_to_subscriber.as_ref().map(|l| l.without_cdf());
            sub.age_at_read = sub.age_at_read.as_ref().map(|l| l.without_cdf());
        }
        s
    }
}

fn ratios(runs: &[RunResult]) -> Vec<Ratio> {
    let mut out = Vec::new();
    for a in runs
        .iter()
        .filter(|r| r.spec.transport == Transport::Iceoryx2)
    {
        let Some(b) = runs.iter().find(|b| {
            b.spec.transport == Transport::Uds
                && b.spec.wait == a.spec.wait
                && b.spec.subscriber == a.spec.subscriber
                && b.spec.rate_hz == a.spec.rate_hz
        }) else {
            continue;
        };
        let ratio = |x: f64, y: f64| if x > 0.0 { y / x } else { f64::NAN };
        let (ea, eb) = (
            &a.subscriber.sample_to_estimate,
            &b.subscriber.sample_to_estimate,
        );
        out.push(Ratio {
            wait: a.spec.wait,
            subscriber: a.spec.subscriber,
            rate_hz: a.spec.rate_hz,
            event: if a.spec.semaphore() {
                EventTrigger::Semaphore
            } else {
                EventTrigger::Socket
            },
            sample_to_estimate_p99: ratio(ea.p99_us, eb.p99_us),
            sample_to_estimate_p999: ratio(ea.p999_us, eb.p999_us),
            sample_to_subscriber_p99: match (
                &a.subscriber.sample_to_subscriber,
                &b.subscriber.sample_to_subscriber,
            ) {
                (Some(x), Some(y)) => Some(ratio(x.p99_us, y.p99_us)),
                _ => None,
            },
        });
    }
    out
}

fn event_ratios(runs: &[RunResult]) -> Vec<EventRatio> {
    let ratio = |x: f64, y: f64| if x > 0.0 { y / x } else { f64::NAN };
    let mut out = Vec::new();
    for sem in runs.iter().filter(|r| r.spec.semaphore()) {
        let Some(def) = runs.iter().find(|b| {
            b.spec.transport == Transport::Iceoryx2
                && !b.spec.semaphore()
                && b.spec.wait == sem.spec.wait
                && b.spec.subscriber == sem.spec.subscriber
                && b.spec.rate_hz == sem.spec.rate_hz
        }) else {
            continue;
        };
        let (s, d) = (
            &sem.subscriber.sample_to_estimate,
            &def.subscriber.sample_to_estimate,
        );
        out.push(EventRatio {
            wait: sem.spec.wait,
            subscriber: sem.spec.subscriber,
            rate_hz: sem.spec.rate_hz,
            sample_to_estimate_p50: ratio(s.p50_us, d.p50_us),
            sample_to_estimate_p99: ratio(s.p99_us, d.p99_us),
            sample_to_estimate_p999: ratio(s.p999_us, d.p999_us),
            sample_to_subscriber_p99: match (
                &sem.subscriber.sample_to_subscriber,
                &def.subscriber.sample_to_subscriber,
            ) {
                (Some(x), Some(y)) => Some(ratio(x.p99_us, y.p99_us)),
                _ => None,
            },
            daemon_cpu_per_sample: ratio(
                sem.cpu.daemon_us_per_sample,
                def.cpu.daemon_us_per_sample,
            ),
            producer_cpu_per_sample: ratio(
                sem.cpu.producer_us_per_sample,
                def.cpu.producer_us_per_sample,
            ),
        });
    }
    out
}

/// `12.3`, `1234`, `—` for nothing.
fn us(v: f64) -> String {
    if !v.is_finite() {
        "—".into()
    } else if v >= 1000.0 {
        format!("{v:.0}")
    } else if v >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn latency_cells(l: Option<&LatencyStats>) -> String {
    match l {
        Some(l) if l.count > 0 => format!(
            "{} | {} | {} | {} | {} | {}",
            us(l.p50_us),
            us(l.p90_us),
            us(l.p99_us),
            us(l.p999_us),
            us(l.p9999_us),
            us(l.max_us)
        ),
        _ => "— | — | — | — | — | —".into(),
    }
}

/// The Markdown report.
/// A ratio with two significant digits below 1 (`0.04×`), one decimal above (`4.5×`).
fn times(v: f64) -> String {
    if v < 1.0 {
        format!("{v:.2}×")
    } else {
        format!("{v:.1}×")
    }
}

fn floor_markdown(m: &mut String, f: &FloorReport) {
    let _ = writeln!(
        m,
        "Machine floor, probed for {} s before the runs (`loadtest::floor`): a thread \
         spinning on each CPU (a gap is the CPU taken away from it: by the hypervisor, \
         the kernel or other processes), and a reference sleeper that does nothing but \
         sleep to absolute deadlines.\n",
        f.probe_s
    );
    let _ = writeln!(
        m,
        "| CPU | time taken away (gaps > 10 µs) | gaps > 1 ms per s | longest gap |"
    );
    let _ = writeln!(m, "|---:|---:|---:|---:|");
    for c in &f.cpus {
        let _ = writeln!(
            m,
            "| {} | {:.2} % | {:.1} | {:.1} ms |",
            c.cpu, c.frozen_pct, c.long_gaps_per_s, c.max_gap_ms
        );
    }
    let w = &f.sleeper;
    let l = &w.lateness;
    let _ = writeln!(
        m,
        "\nFrozen at the same time on all CPUs: {:.0} % of CPU {}'s long-gap time. Reference \
         sleeper at {} on CPU {} ({}): wake-up lateness p50 {} µs, p99 {} µs, p99.9 {} µs, \
         max {} µs; {:.3} % of wake-ups more than one period late (the floor of the \
         producer's deadline misses); {:.1} µs of CPU per sleep and wake-up.\n",
        f.frozen_together_pct,
        f.cpus.first().map_or(0, |c| c.cpu),
        format_rate(w.rate_hz),
        w.cpu,
        w.sched_fifo_priority
            .map_or("normal scheduling".into(), |p| format!("SCHED_FIFO {p}")),
        us(l.p50_us),
        us(l.p99_us),
        us(l.p999_us),
        us(l.max_us),
        w.miss_pct,
        w.cpu_us_per_wakeup
    );
}

pub fn markdown(s: &Summary) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "## pmtemp load test\n");
    let _ = writeln!(m, "`{}`\n", s.command);
    let _ = writeln!(
        m,
        "Machine: {} CPU(s), {}; {}; pmtemp {}.\n",
        s.machine.cpus, s.machine.cpu_model, s.machine.kernel, s.machine.pmtemp_version
    );
    if let Some(f) = &s.floor {
        floor_markdown(&mut m, f);
    }
    if !s.runs.is_empty() {
        let _ = writeln!(
            m,
            "Latency, µs (sample→estimate: sample publish to estimate publish; \
             sample→subscriber: to arrival in the subscriber; for the cyclic subscriber, \
             the age of the newest estimate at each 1 kHz tick):\n"
        );
        let _ = writeln!(
            m,
            "| run | sample→estimate p50 | p90 | p99 | p99.9 | p99.99 | max | \
             sample→subscriber (cyclic: age) p50 | p90 | p99 | p99.9 | p99.99 | max |"
        );
        let _ = writeln!(m, "|---|{}", "---:|".repeat(12));
        for r in &s.runs {
            let sub = &r.subscriber;
            let second = sub
                .sample_to_subscriber
                .as_ref()
                .or(sub.age_at_read.as_ref());
            let _ = writeln!(
                m,
                "| {} | {} | {} |",
                r.label,
                latency_cells(Some(&sub.sample_to_estimate)),
                latency_cells(second)
            );
        }
        let _ = writeln!(m, "\nLoss, deadlines and CPU (% of one core):\n");
        let _ = writeln!(
            m,
            "| run | samples | lost (daemon) | missing at subscriber | producer misses | \
             achieved rate | CPU producer | CPU daemon | CPU subscriber | CPU µs/sample P,D,S | \
             CPUs P,D,S | producer notify | load | verdict |"
        );
        let _ = writeln!(m, "|---|{}---:|---|---|---:|---|", "---:|".repeat(8));
        for r in &s.runs {
            let verdict = if r.sustained {
                "zero loss"
            } else if r.zero_loss {
                "zero loss, rate not kept"
            } else {
                "LOSS"
            };
            let _ = writeln!(
                m,
                "| {} | {} | {} | {}{} | {} ({:.3} %) | {} | {:.1} | {:.1} | {:.1} | \
                 {:.1},{:.1},{:.1} | {},{},{} | {} | {:.1}→{:.1} | {} |",
                r.label,
                r.producer.samples,
                r.lost_samples,
                r.missing_at_subscriber,
                if r.spec.subscriber == SubscriberMode::Cyclic {
                    " (newest only)"
                } else {
                    ""
                },
                r.producer.missed_deadlines,
                r.deadline_miss_pct,
                format_rate(r.achieved_rate_hz),
                r.cpu.producer_pct,
                r.cpu.daemon_pct,
                r.cpu.subscriber_pct,
                r.cpu.producer_us_per_sample,
                r.cpu.daemon_us_per_sample,
                r.cpu.subscriber_us_per_sample,
                r.cpus[0],
                r.cpus[1],
                r.cpus[2],
                r.producer_notify.map_or("none", NotifyMode::name),
                r.load_before,
                r.load_after,
                verdict
            );
        }
    }
    if !s.ratios.is_empty() {
        let _ = writeln!(
            m,
            "\nuds ÷ iceoryx2 (same run otherwise; above 1: the socket baseline is slower):\n"
        );
        let _ = writeln!(
            m,
            "| daemon wait | subscriber | iceoryx2 event | rate | sample→estimate p99 | p99.9 | \
             sample→subscriber p99 |"
        );
        let _ = writeln!(m, "|---|---|---|---:|---:|---:|---:|");
        for q in &s.ratios {
            let _ = writeln!(
                m,
                "| {} | {} | {} | {} | {} | {} | {} |",
                q.wait.name(),
                q.subscriber.name(),
                q.event,
                format_rate(q.rate_hz),
                times(q.sample_to_estimate_p99),
                times(q.sample_to_estimate_p999),
                q.sample_to_subscriber_p99.map_or("—".into(), times)
            );
        }
    }
    if !s.event_ratios.is_empty() {
        let _ = writeln!(
            m,
            "\niceoryx2 default event ÷ semaphore event (same run otherwise; above 1: the \
             semaphore is faster or cheaper):\n"
        );
        let _ = writeln!(
            m,
            "| daemon wait | subscriber | rate | sample→estimate p50 | p99 | p99.9 | \
             sample→subscriber p99 | daemon CPU/sample | producer CPU/sample |"
        );
        let _ = writeln!(m, "|---|---|---:|---:|---:|---:|---:|---:|---:|");
        for q in &s.event_ratios {
            let _ = writeln!(
                m,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                q.wait.name(),
                q.subscriber.name(),
                format_rate(q.rate_hz),
                times(q.sample_to_estimate_p50),
                times(q.sample_to_estimate_p99),
                times(q.sample_to_estimate_p999),
                q.sample_to_subscriber_p99.map_or("—".into(), times),
                times(q.daemon_cpu_per_sample),
                times(q.producer_cpu_per_sample)
            );
        }
    }
    if !s.sweeps.is_empty() {
        let _ = writeln!(
            m,
            "\nRate sweep (highest rate without loss over the duration):\n"
        );
        let _ = writeln!(
            m,
            "| transport | daemon wait | subscriber | highest zero-loss rate | first failing |"
        );
        let _ = writeln!(m, "|---|---|---|---:|---:|");
        for w in &s.sweeps {
            let _ = writeln!(
                m,
                "| {} | {} | {} | {} | {} |",
                w.transport,
                w.wait.name(),
                w.subscriber.name(),
                w.highest_zero_loss_hz.map_or("none".into(), format_rate),
                w.first_failing_hz
                    .map_or("none (all held)".into(), format_rate)
            );
        }
    }
    if !s.failures.is_empty() {
        let _ = writeln!(m, "\nRuns that failed:\n");
        for f in &s.failures {
            let _ = writeln!(m, "- {}", f.replace('\n', " "));
        }
    }
    m
}

/// Smallest tail fraction drawn (1 − CDF).
const TAIL_FLOOR: f64 = 1e-6;

/// Latency CDF (top) and tail, 1 − CDF on a log scale (bottom), of sample→estimate
/// (left) and sample→subscriber (right) for every run.
pub fn cdf_plot(path: &Path, runs: &[&RunResult]) -> anyhow::Result<()> {
    let e = draw_err(path);
    let root = canvas(path, (1200, 900))?;
    let panels = root.split_evenly((2, 2));
    let series = |r: &RunResult, which: usize| -> Option<LatencyStats> {
        let sub = &r.subscriber;
        match which {
            0 => Some(sub.sample_to_estimate.clone()),
            _ => sub
                .sample_to_subscriber
                .clone()
                .or_else(|| sub.age_at_read.clone()),
        }
        .filter(|l| l.count > 0 && !l.cdf.is_empty())
    };
    for which in 0..2 {
        let all: Vec<(usize, LatencyStats)> = runs
            .iter()
            .enumerate()
            .filter_map(|(k, r)| series(r, which).map(|l| (k, l)))
            .collect();
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for (_, l) in &all {
            lo = lo.min(l.min_us.max(0.05));
            hi = hi.max(l.max_us);
        }
        if !lo.is_finite() || hi <= lo {
            (lo, hi) = (0.1, 1000.0);
        }
        let (x0, x1) = (lo * 0.8, hi * 1.25);
        let what = if which == 0 {
            "sample → estimate"
        } else {
            "sample → subscriber (cyclic: age at read)"
        };
        for row in 0..2 {
            let panel = &panels[row * 2 + which];
            let mut builder = ChartBuilder::on(panel);
            builder
                .caption(
                    if row == 0 {
                        format!("{what}: CDF")
                    } else {
                        format!("{what}: tail, 1 − CDF")
                    },
                    ("sans-serif", 16),
                )
                .margin(12)
                .x_label_area_size(35)
                .y_label_area_size(55);
            if row == 0 {
                let mut chart = builder
                    .build_cartesian_2d((x0..x1).log_scale(), 0.0..1.0)
                    .map_err(&e)?;
                chart
                    .configure_mesh()
                    .x_desc("latency, µs")
                    .y_desc("fraction ≤ latency")
                    .draw()
                    .map_err(&e)?;
                for (k, l) in &all {
                    let color = PALETTE[k % PALETTE.len()];
                    chart
                        .draw_series(LineSeries::new(
                            l.cdf.iter().copied(),
                            color.stroke_width(2),
                        ))
                        .map_err(&e)?
                        .label(runs[*k].label.clone())
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                        });
                }
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::LowerRight)
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 11))
                    .draw()
                    .map_err(&e)?;
            } else {
                let mut chart = builder
                    .build_cartesian_2d((x0..x1).log_scale(), (TAIL_FLOOR..1.0).log_scale())
                    .map_err(&e)?;
                chart
                    .configure_mesh()
                    .x_desc("latency, µs")
                    .y_desc("fraction > latency")
                    .y_label_formatter(&|v| format!("{v:.0e}"))
                    .draw()
                    .map_err(&e)?;
                for (k, l) in &all {
                    let color = PALETTE[k % PALETTE.len()];
                    chart
                        .draw_series(LineSeries::new(
                            l.cdf
                                .iter()
                                .map(|&(x, q)| (x, (1.0 - q).max(TAIL_FLOOR)))
                                .take_while(|&(_, t)| t > TAIL_FLOOR),
                            color.stroke_width(2),
                        ))
                        .map_err(&e)?;
                }
            }
        }
    }
    root.present().map_err(&e)?;
    Ok(())
}

/// Sample→estimate p99 and p99.9 against rate, one line per swept combination; the
/// failing rate (first loss) is marked with a cross.
pub fn sweep_plot(path: &Path, runs: &[&RunResult]) -> anyhow::Result<()> {
    let e = draw_err(path);
    let mut combos: Vec<(Transport, DaemonWait, SubscriberMode)> = Vec::new();
    for r in runs {
        let key = (r.spec.transport, r.spec.wait, r.spec.subscriber);
        if !combos.contains(&key) {
            combos.push(key);
        }
    }
    let rates: Vec<f64> = runs.iter().map(|r| r.spec.rate_hz).collect();
    let (r0, r1) = (
        rates.iter().copied().fold(f64::INFINITY, f64::min),
        rates.iter().copied().fold(0.0, f64::max),
    );
    let vals: Vec<f64> = runs
        .iter()
        .flat_map(|r| {
            let l = &r.subscriber.sample_to_estimate;
            [l.p99_us, l.p999_us]
        })
        .filter(|v| *v > 0.0)
        .collect();
    let (y0, y1) = (
        vals.iter().copied().fold(f64::INFINITY, f64::min),
        vals.iter().copied().fold(0.0, f64::max),
    );
    if !r0.is_finite() || !y0.is_finite() {
        return Ok(());
    }
    let root = canvas(path, (900, 560))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Rate sweep: sample → estimate p99 (solid) and p99.9 (thin); × = loss",
            ("sans-serif", 18),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            ((r0 * 0.8)..(r1 * 1.25)).log_scale(),
            ((y0 * 0.8)..(y1 * 1.25)).log_scale(),
        )
        .map_err(&e)?;
    chart
        .configure_mesh()
        .x_desc("sample rate, Hz")
        .y_desc("latency, µs")
        .draw()
        .map_err(&e)?;
    for (k, &(t, w, sm)) in combos.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let mine: Vec<&&RunResult> = runs
            .iter()
            .filter(|r| (r.spec.transport, r.spec.wait, r.spec.subscriber) == (t, w, sm))
            .collect();
        let p99: Vec<(f64, f64)> = mine
            .iter()
            .map(|r| (r.spec.rate_hz, r.subscriber.sample_to_estimate.p99_us))
            .filter(|p| p.1 > 0.0)
            .collect();
        let p999: Vec<(f64, f64)> = mine
            .iter()
            .map(|r| (r.spec.rate_hz, r.subscriber.sample_to_estimate.p999_us))
            .filter(|p| p.1 > 0.0)
            .collect();
        chart
            .draw_series(LineSeries::new(p99.clone(), color.stroke_width(2)))
            .map_err(&e)?
            .label(format!("{t} {}/{}", w.name(), sm.name()))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        chart
            .draw_series(LineSeries::new(p999, color.stroke_width(1)))
            .map_err(&e)?;
        chart
            .draw_series(
                mine.iter()
                    .filter(|r| !r.zero_loss && r.subscriber.sample_to_estimate.p99_us > 0.0)
                    .map(|r| {
                        Cross::new(
                            (r.spec.rate_hz, r.subscriber.sample_to_estimate.p99_us),
                            7,
                            color.stroke_width(2),
                        )
                    }),
            )
            .map_err(&e)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(&e)?;
    root.present().map_err(&e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loadtest::subscriber::SubscriberReport;
    use crate::loadtest::{CpuUsage, RunSpec};
    use crate::producer::ProducerSummary;

    fn run(transport: Transport, p99_us: f64) -> RunResult {
        run_with(transport, EventTrigger::Socket, p99_us)
    }

    fn run_with(transport: Transport, event: EventTrigger, p99_us: f64) -> RunResult {
        let lat = LatencyStats {
            count: 100,
            min_us: 1.0,
            p50_us: p99_us / 4.0,
            p90_us: p99_us / 2.0,
            p99_us,
            p999_us: p99_us * 2.0,
            p9999_us: p99_us * 3.0,
            max_us: p99_us * 4.0,
            mean_us: p99_us / 3.0,
            cdf: vec![(1.0, 0.1), (p99_us, 0.99), (p99_us * 4.0, 1.0)],
        };
        let spec = RunSpec {
            transport,
            wait: DaemonWait::Event,
            subscriber: SubscriberMode::Event,
            rate_hz: 20_000.0,
            duration_s: 1.0,
            event,
        };
        RunResult {
            spec,
            label: spec.label(),
            producer: ProducerSummary {
                samples: 100,
                ..Default::default()
            },
            subscriber: SubscriberReport {
                sample_to_estimate: lat.clone(),
                sample_to_subscriber: Some(lat),
                ..Default::default()
            },
            cpu: CpuUsage {
                daemon_us_per_sample: p99_us,
                producer_us_per_sample: p99_us,
                ..Default::default()
            },
            cpus: [1, 1, 1],
            producer_notify: Some(NotifyMode::Batch),
            lost_samples: 0,
            missing_at_subscriber: 0,
            deadline_miss_pct: 0.0,
            achieved_rate_hz: 20_000.0,
            zero_loss: true,
            sustained: true,
            load_before: 1.0,
            load_after: 1.0,
            log_dir: None,
        }
    }

    #[test]
    fn ratio_pairs_runs_that_differ_only_in_transport() {
        let runs = vec![run(Transport::Iceoryx2, 10.0), run(Transport::Uds, 45.0)];
        let s = Summary::new(
            Machine::describe(),
            "x".into(),
            0,
            runs,
            vec![],
            vec![],
            None,
        );
        assert_eq!(s.ratios.len(), 1);
        assert!((s.ratios[0].sample_to_estimate_p99 - 4.5).abs() < 1e-12);
        let md = markdown(&s);
        assert!(md.contains("4.5×"), "{md}");
        assert!(md.contains("| iceoryx2 event/event 20 kHz |"), "{md}");
        assert!(
            s.compact().runs[0]
                .subscriber
                .sample_to_estimate
                .cdf
                .is_empty()
        );
    }

    #[test]
    fn the_semaphore_run_is_paired_with_the_default_event_and_with_sockets() {
        let runs = vec![
            run(Transport::Iceoryx2, 40.0),
            run_with(Transport::Iceoryx2, EventTrigger::Semaphore, 10.0),
            run(Transport::Uds, 20.0),
        ];
        let s = Summary::new(
            Machine::describe(),
            "x".into(),
            0,
            runs,
            vec![],
            vec![],
            None,
        );
        assert_eq!(s.ratios.len(), 2);
        let sem = s
            .ratios
            .iter()
            .find(|r| r.event == EventTrigger::Semaphore)
            .unwrap();
        assert!((sem.sample_to_estimate_p99 - 2.0).abs() < 1e-12);
        assert_eq!(s.event_ratios.len(), 1);
        let q = &s.event_ratios[0];
        assert!((q.sample_to_estimate_p99 - 4.0).abs() < 1e-12);
        assert!((q.daemon_cpu_per_sample - 4.0).abs() < 1e-12);
        let md = markdown(&s);
        assert!(md.contains("| iceoryx2(sem) event/event 20 kHz |"), "{md}");
        assert!(md.contains("default event ÷ semaphore event"), "{md}");
    }

    #[test]
    fn plots_are_written() {
        let dir = tempfile::tempdir().unwrap();
        let runs = [run(Transport::Iceoryx2, 10.0), run(Transport::Uds, 45.0)];
        let refs: Vec<&RunResult> = runs.iter().collect();
        let cdf = dir.path().join("cdf.svg");
        cdf_plot(&cdf, &refs).unwrap();
        let text = std::fs::read_to_string(&cdf).unwrap();
        assert!(text.contains("<svg") && text.contains("uds event/event"));
        let sweep = dir.path().join("sweep.svg");
        sweep_plot(&sweep, &refs).unwrap();
        assert!(std::fs::metadata(&sweep).unwrap().len() > 1000);
    }
}
