//! The multi-drive report: capacity table (strategy × transport), every run, the
//! iceoryx2 ÷ uds capacity ratio, and an SVG of drives against CPU and estimate age p99.

use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;

use crate::report::style::{PALETTE, canvas, draw_err};
use serde::{Deserialize, Serialize};

use super::cabinet::{AGE_P99_LIMIT_US, CabinetResult, CapacityRow, Strategy, StrategyParams};
use super::floor::FloorReport;
use super::report::Machine;
use crate::transport::Transport;

/// Capacity of iceoryx2 against the socket baseline with the same strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CapacityRatio {
    pub strategy: Strategy,
    pub iceoryx2_max_drives: Option<u32>,
    pub uds_max_drives: Option<u32>,
    /// iceoryx2 ÷ uds; `None` when either held no count.
    pub ratio: Option<f64>,
}

/// The whole multi-drive load test (`--json` prints this, without CDF points).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CabinetSummary {
    pub machine: Machine,
    pub command: String,
    pub started_unix_s: u64,
    pub params: StrategyParams,
    /// The capacity criterion: estimate age p99 at the subscriber, µs (and zero loss).
    pub age_p99_limit_us: f64,
    /// The rate criterion: the share of the nominal rate the producer must keep (reports
    /// older than the rule read 0: judged without it).
    #[serde(default)]
    pub min_rate_fraction: f64,
    pub runs: Vec<CabinetResult>,
    /// `--capacity` only.
    pub capacity: Vec<CapacityRow>,
    pub capacity_ratios: Vec<CapacityRatio>,
    pub failures: Vec<String>,
    pub floor: Option<FloorReport>,
}

impl CabinetSummary {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        machine: Machine,
        command: String,
        started_unix_s: u64,
        params: StrategyParams,
        runs: Vec<CabinetResult>,
        capacity: Vec<CapacityRow>,
        failures: Vec<String>,
        floor: Option<FloorReport>,
    ) -> Self {
        let mut capacity_ratios = Vec::new();
        for st in Strategy::ALL {
            let find = |t: Transport| {
                capacity
                    .iter()
                    .find(|r| r.transport == t && r.strategy == st)
            };
            if let (Some(i), Some(u)) = (find(Transport::Iceoryx2), find(Transport::Uds)) {
                capacity_ratios.push(CapacityRatio {
                    strategy: st,
                    iceoryx2_max_drives: i.max_drives,
                    uds_max_drives: u.max_drives,
                    ratio: match (i.max_drives, u.max_drives) {
                        (Some(a), Some(b)) if b > 0 => Some(f64::from(a) / f64::from(b)),
                        _ => None,
                    },
                });
            }
        }
        Self {
            machine,
            command,
            started_unix_s,
            params,
            age_p99_limit_us: AGE_P99_LIMIT_US,
            min_rate_fraction: super::cabinet::MIN_RATE_FRACTION,
            runs,
            capacity,
            capacity_ratios,
            failures,
            floor,
        }
    }

    /// Without the CDF points of every histogram.
    pub fn compact(&self) -> Self {
        let mut s = self.clone();
        let strip = |r: &mut CabinetResult| {
            let sub = &mut r.subscriber;
            sub.age_at_read = sub.age_at_read.without_cdf();
            sub.delivery_age = sub.delivery_age.without_cdf();
            sub.sample_to_estimate = sub.sample_to_estimate.without_cdf();
        };
        s.runs.iter_mut().for_each(strip);
        for row in &mut s.capacity {
            if let Some(r) = &mut row.at_max {
                strip(r);
            }
        }
        s
    }
}

fn us(v: f64) -> String {
    if v >= 10_000.0 {
        format!("{:.1} ms", v / 1e3)
    } else if v >= 100.0 {
        format!("{v:.0} µs")
    } else {
        format!("{v:.1} µs")
    }
}

pub fn markdown(s: &CabinetSummary) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "# pmtemp loadtest: several drives\n");
    let _ = writeln!(m, "`{}`\n", s.command);
    let _ = writeln!(
        m,
        "{} CPUs ({}), {}. Each run: one producer process publishing every drive, one \
         daemon serving them all, one 1 kHz protection task reading every drive; age = \
         now − sample time stamp of each drive's newest estimate at each tick. A run holds \
         with zero loss, age p99 ≤ {:.0} µs and the producer at ≥ {:.0} % of the nominal \
         rate.\n",
        s.machine.cpus,
        s.machine.cpu_model,
        s.machine.kernel,
        s.age_p99_limit_us,
        100.0 * s.min_rate_fraction
    );
    if let Some(f) = &s.floor {
        let _ = writeln!(
            m,
            "Machine floor before the runs: CPU time taken away from a spinning probe thread \
             (by the hypervisor, the kernel or other processes) {} % (per CPU); a reference \
             sleeper misses {:.1} % of its deadlines, {:.1} µs CPU per wake-up.\n",
            f.cpus
                .iter()
                .map(|c| format!("{:.1}", c.frozen_pct))
                .collect::<Vec<_>>()
                .join(" / "),
            f.sleeper.miss_pct,
            f.sleeper.cpu_us_per_wakeup
        );
    }
    if !s.capacity.is_empty() {
        let _ = writeln!(m, "## Capacity\n");
        let _ = writeln!(
            m,
            "| transport | strategy | max drives | first failing | why | CPU µs/sample daemon \
             | all processes | CPU all, % of a core | age p50 | p99 | p99.9 |"
        );
        let _ = writeln!(m, "|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|");
        for row in &s.capacity {
            let cells = match &row.at_max {
                Some(r) => {
                    let a = &r.subscriber.age_at_read;
                    format!(
                        "{:.2} | {:.2} | {:.0} | {} | {} | {}",
                        r.cpu.daemon_cpu_us_per_sample,
                        r.cpu.total_cpu_us_per_sample,
                        r.cpu.total_pct,
                        us(a.p50_us),
                        us(a.p99_us),
                        us(a.p999_us)
                    )
                }
                None => "— | — | — | — | — | —".into(),
            };
            let _ = writeln!(
                m,
                "| {} | {} | {} | {} | {} | {cells} |",
                row.transport,
                row.strategy_label,
                row.max_drives.map_or("none".into(), |d| d.to_string()),
                row.first_failing_drives
                    .map_or("none (all held)".into(), |d| d.to_string()),
                row.failure.as_deref().unwrap_or("")
            );
        }
        if !s.capacity_ratios.is_empty() {
            let _ = writeln!(m, "\n| strategy | iceoryx2 max drives ÷ uds max drives |");
            let _ = writeln!(m, "|---|---:|");
            for r in &s.capacity_ratios {
                let _ = writeln!(
                    m,
                    "| {} | {} |",
                    r.strategy.name(),
                    r.ratio.map_or_else(
                        || format!("— ({:?} / {:?})", r.iceoryx2_max_drives, r.uds_max_drives),
                        |v| format!("{v:.2}")
                    )
                );
            }
        }
        m.push('\n');
    }
    let _ = writeln!(m, "## Runs\n");
    let _ = writeln!(
        m,
        "| run | age p50 | p90 | p99 | p99.9 | max | delivery p99 | sample→estimate p99 | lost \
         | missing | producer misses | CPU % P/D/S/all | CPU µs/sample P/D/S/all | holds |"
    );
    let _ = writeln!(
        m,
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"
    );
    for r in &s.runs {
        let a = &r.subscriber.age_at_read;
        let c = &r.cpu;
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.2} % | {:.0}/{:.0}/{:.0}/{:.0} \
             | {:.2}/{:.2}/{:.2}/{:.2} | {} |",
            r.label,
            us(a.p50_us),
            us(a.p90_us),
            us(a.p99_us),
            us(a.p999_us),
            us(a.max_us),
            us(r.subscriber.delivery_age.p99_us),
            us(r.subscriber.sample_to_estimate.p99_us),
            r.lost_samples,
            r.missing_at_subscriber,
            r.deadline_miss_pct,
            c.producer_pct,
            c.daemon_pct,
            c.subscriber_pct,
            c.total_pct,
            c.producer_cpu_us_per_sample,
            c.daemon_cpu_us_per_sample,
            c.subscriber_cpu_us_per_sample,
            c.total_cpu_us_per_sample,
            if r.holds { "yes" } else { "**no**" }
        );
    }
    if !s.failures.is_empty() {
        let _ = writeln!(m, "\n## Failed runs\n");
        for f in &s.failures {
            let _ = writeln!(m, "- {}", f.lines().next().unwrap_or(""));
        }
    }
    m
}

/// Drives against CPU (all processes, % of one core; thin: the daemon alone) on the
/// left, against estimate age p99 at the subscriber (log scale, dashed: the 1 ms limit)
/// on the right; one line per transport and strategy, × where a run did not hold.
pub fn plot(path: &Path, s: &CabinetSummary) -> anyhow::Result<()> {
    let e = draw_err(path);
    let mut combos: Vec<(Transport, String)> = Vec::new();
    for r in &s.runs {
        let key = (r.spec.transport, r.strategy_label.clone());
        if !combos.contains(&key) {
            combos.push(key);
        }
    }
    let max_drives = s.runs.iter().map(|r| r.spec.drives).max().unwrap_or(1);
    let x1 = f64::from(max_drives) * 1.1 + 0.5;
    let cpu_max = s.runs.iter().map(|r| r.cpu.total_pct).fold(100.0, f64::max) * 1.1;
    let ages: Vec<f64> = s
        .runs
        .iter()
        .map(|r| r.subscriber.age_at_read.p99_us)
        .filter(|v| *v > 0.0)
        .collect();
    let a0 = ages.iter().copied().fold(AGE_P99_LIMIT_US, f64::min) * 0.7;
    let a1 = ages.iter().copied().fold(AGE_P99_LIMIT_US, f64::max) * 1.5;
    let root = canvas(path, (1300, 560))?;
    let (left, right) = root.split_horizontally(650);
    let mut cpu = ChartBuilder::on(&left)
        .caption(
            "CPU, all pmtemp processes (thin: daemon)",
            ("sans-serif", 18),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x1, 0.0..cpu_max)
        .map_err(&e)?;
    cpu.configure_mesh()
        .x_desc("drives (20 kHz each)")
        .y_desc("% of one core")
        .draw()
        .map_err(&e)?;
    let mut age = ChartBuilder::on(&right)
        .caption(
            "estimate age p99 at the protection task (dashed: 1 ms)",
            ("sans-serif", 18),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x1, (a0..a1).log_scale())
        .map_err(&e)?;
    age.configure_mesh()
        .x_desc("drives (20 kHz each)")
        .y_desc("age p99, µs")
        .draw()
        .map_err(&e)?;
    age.draw_series(DashedLineSeries::new(
        vec![(0.0, AGE_P99_LIMIT_US), (x1, AGE_P99_LIMIT_US)],
        6,
        4,
        BLACK.stroke_width(1),
    ))
    .map_err(&e)?;
    for (k, (t, label)) in combos.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let mut mine: Vec<&CabinetResult> = s
            .runs
            .iter()
            .filter(|r| r.spec.transport == *t && &r.strategy_label == label)
            .collect();
        mine.sort_by_key(|r| r.spec.drives);
        let pts = |f: &dyn Fn(&CabinetResult) -> f64| -> Vec<(f64, f64)> {
            mine.iter()
                .map(|r| (f64::from(r.spec.drives), f(r)))
                .collect()
        };
        cpu.draw_series(LineSeries::new(
            pts(&|r| r.cpu.total_pct),
            color.stroke_width(2),
        ))
        .map_err(&e)?
        .label(format!("{t} {label}"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
        cpu.draw_series(LineSeries::new(
            pts(&|r| r.cpu.daemon_pct),
            color.stroke_width(1),
        ))
        .map_err(&e)?;
        let age_pts: Vec<(f64, f64)> = pts(&|r| r.subscriber.age_at_read.p99_us)
            .into_iter()
            .filter(|p| p.1 > 0.0)
            .collect();
        age.draw_series(LineSeries::new(age_pts, color.stroke_width(2)))
            .map_err(&e)?;
        age.draw_series(mine.iter().filter(|r| !r.holds).map(|r| {
            Cross::new(
                (
                    f64::from(r.spec.drives),
                    r.subscriber.age_at_read.p99_us.max(a0),
                ),
                7,
                color.stroke_width(2),
            )
        }))
        .map_err(&e)?;
    }
    cpu.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(&e)?;
    root.present().map_err(&e)?;
    Ok(())
}
