//! `pmtemp family report`: the family's table from every machine's `scores.json`, the
//! worst machine per score, the pass count per target, and `family.json` with it all.

use std::path::Path;

use anyhow::{Context, bail};
use pmtemp_sim::family::FamilyMachine;
use pmtemp_sim::family::score::{Rule, TARGETS, Target};
use serde_json::{Value, json};

use super::{machine_summary, write_text};

/// One machine's entry of the report: its scores, or why it has none.
struct Entry {
    index: u32,
    scores: Option<Value>,
    error: Option<String>,
    elapsed_s: Option<f64>,
}

fn read_entry(path: &Path, index: u32) -> anyhow::Result<Entry> {
    let read = |f: &str| std::fs::read_to_string(path.join(f)).ok();
    let scores: Option<Value> = match read("scores.json") {
        Some(t) => Some(
            serde_json::from_str(&t)
                .with_context(|| format!("{}/scores.json is not JSON", path.display()))?,
        ),
        None => None,
    };
    let error = read("error.txt").map(|e| e.trim().to_string()).or_else(|| {
        scores
            .is_none()
            .then(|| "no scores.json: the machine did not finish".to_string())
    });
    Ok(Entry {
        index,
        scores,
        error,
        elapsed_s: read("elapsed_s").and_then(|t| t.trim().parse().ok()),
    })
}

fn read_entries(dir: &Path) -> anyhow::Result<Vec<Entry>> {
    let listing =
        std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    let mut entries = Vec::new();
    for item in listing {
        let path = item?.path();
        let index = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("machine-"))
            .and_then(|k| k.parse::<u32>().ok());
        if let Some(index) = index {
            entries.push(read_entry(&path, index)?);
        }
    }
    entries.sort_by_key(|e| e.index);
    if entries.is_empty() {
        bail!(
            "{}: no machine-K directories; run scripts/family.sh first",
            dir.display()
        );
    }
    Ok(entries)
}

pub fn report(dir: &Path) -> anyhow::Result<()> {
    let entries = read_entries(dir)?;
    print!("{}", table_text(&entries));
    print!("{}", sigma_table_text(&entries));
    let worst = worst_per_target(&entries);
    print!("{}", worst_text(&worst));
    let summary = target_summary(&entries);
    print!("{}", summary_text(&summary));
    let machines: Vec<Value> = entries
        .iter()
        .map(|e| {
            json!({
                "index": e.index,
                "scores": e.scores,
                "error": e.error,
                "elapsed_s": e.elapsed_s,
            })
        })
        .collect();
    let out = json!({
        "targets": summary,
        "worst": worst,
        "machines": machines,
    });
    let path = dir.join("family.json");
    write_text(&path, &serde_json::to_string_pretty(&out)?)?;
    println!("all figures: {}", path.display());
    Ok(())
}

fn f(v: &Value) -> Option<f64> {
    v.as_f64()
}

/// A figure with its verdict: `✗` after a missed target.
fn cell(text: String, verdict: Option<&Value>) -> String {
    match verdict.and_then(Value::as_str) {
        Some("fail") => format!("{text}✗"),
        _ => text,
    }
}

fn pct(v: &Value) -> String {
    f(v).map_or("-".into(), |x| format!("{:.1}", 100.0 * x))
}

fn num(v: &Value, digits: usize) -> String {
    f(v).map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn seconds_or_never(v: &Value, known: bool) -> String {
    if !known {
        return "n/a".into();
    }
    f(v).map_or("never".into(), |x| format!("{x:.2}"))
}

/// Column headers, formatted with the widths of the rows.
fn table_header() -> String {
    let machine = format!(
        "{:>4} {:<6} {:>2} {:>5} {:>5} {:>5} {:>5} {:>5} {:>5} {:>4} {:>6} ",
        "id", "magnet", "p", "Φ/mWb", "Ld/mH", "Lq/Ld", "Ra/mΩ", "n/rpm", "I/A", "Vdc", "fs/kHz"
    );
    let run = |name: &str| {
        format!(
            "| {:>13} {:>6} {:>6} {:>6} ",
            format!("{name}: 1σ%"),
            "2σ%",
            "max°C",
            "cov%"
        )
    };
    let join = format!(
        "| {:>13} {:>6} {:>4} {:>7} {:>8} ",
        "joined: gap/s", "jump/K", "bad", "valid/s", "incons/s"
    );
    format!(
        "{machine}{}{}{join}| {:>5} {:>6}\n",
        run("steady"),
        run("cycle"),
        "pass",
        "time/s"
    )
}

fn machine_columns(m: &Value) -> String {
    let x = |k: &str| f(&m[k]).unwrap_or(f64::NAN);
    format!(
        "{:>4} {:<6} {:>2} {:>5.1} {:>5.3} {:>5.2} {:>5.1} {:>5.0} {:>5.0} {:>4.0} {:>6} ",
        m["index"].as_u64().map_or("?".into(), |k| k.to_string()),
        m["magnet"].as_str().unwrap_or("?"),
        m["pole_pairs"]
            .as_u64()
            .map_or("?".into(), |p| p.to_string()),
        1e3 * x("flux_wb"),
        1e3 * x("ld_h"),
        x("saliency"),
        1e3 * x("ra_ohm"),
        x("rated_speed_rpm"),
        x("rated_current_a"),
        x("vdc_v"),
        x("sample_rate_hz") / 1e3,
    )
}

fn run_columns(s: &Value, run: &str) -> String {
    let r = &s["runs"][run];
    let v = |k: &str| s["verdicts"].get(format!("{run}.{k}"));
    format!(
        "| {:>13} {:>6} {:>6} {:>6} ",
        cell(pct(&r["within_1_sigma"]), v("within_1_sigma")),
        cell(pct(&r["within_2_sigma"]), v("within_2_sigma")),
        cell(num(&r["max_abs_valid_error_c"], 2), v("max_error")),
        cell(pct(&r["coverage_at_speed"]), v("coverage")),
    )
}

fn join_columns(s: &Value) -> String {
    let j = &s["runs"]["joined"]["join"];
    let v = |k: &str| s["verdicts"].get(format!("joined.{k}"));
    let known = j["inconsistent_flag_known"].as_bool().unwrap_or(false);
    format!(
        "| {:>13} {:>6} {:>4} {:>7} {:>8} ",
        num(&j["gap_s"], 2),
        num(&j["jump_k"], 0),
        cell(
            j["valid_beyond_3_sigma"].to_string(),
            v("no_valid_beyond_3_sigma")
        ),
        cell(
            seconds_or_never(&j["valid_again_s"], true),
            v("valid_again")
        ),
        cell(
            seconds_or_never(&j["inconsistent_after_s"], known),
            v("inconsistent")
        ),
    )
}

fn table_text(entries: &[Entry]) -> String {
    let mut out = table_header();
    for e in entries {
        let time = e.elapsed_s.map_or("-".into(), |t| format!("{t:.0}"));
        let Some(s) = &e.scores else {
            let m = FamilyMachine::draw(e.index);
            let why = e.error.as_deref().unwrap_or("?");
            out.push_str(&format!(
                "{}| FAILED: {}   time/s {time}\n",
                machine_columns(&machine_summary(&m)),
                why.lines().next().unwrap_or("?")
            ));
            continue;
        };
        let verdicts: Vec<&str> = s["verdicts"]
            .as_object()
            .map(|o| o.values().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        let passed = verdicts.iter().filter(|v| **v == "pass").count();
        let applicable = verdicts.iter().filter(|v| **v != "na").count();
        out.push_str(&machine_columns(&s["machine"]));
        out.push_str(&run_columns(s, "steady"));
        out.push_str(&run_columns(s, "cycle"));
        out.push_str(&join_columns(s));
        out.push_str(&format!(
            "| {:>5} {time:>6}\n",
            format!("{passed}/{applicable}")
        ));
    }
    out
}

/// Runs of the error-bar table.
const SIGMA_RUNS: [&str; 4] = ["steady", "cycle", "joined", "joined_plain"];

/// How far off the error bar is per machine and run, the `INCONSISTENT` false alarms
/// on runs without a jump, and the joined run's bad samples before and after the gap.
fn sigma_table_text(entries: &[Entry]) -> String {
    let mut out = String::from(
        "\nerror bar: sigma scale = median |error|/σ over a Gaussian's (< 1 too wide, > 1 too narrow); \
         INCONSISTENT rows on runs without a jump; joined bad samples before / after the gap\n",
    );
    out.push_str(&format!(
        "{:>4} {:<6} {:>6} | {:>6} {:>6} {:>6} {:>12} | {:>14} {:>7} | {:>12}\n",
        "id",
        "magnet",
        "fs/kHz",
        "steady",
        "cycle",
        "joined",
        "joined_plain",
        "incons steady",
        "cycle",
        "bad bef/aft"
    ));
    let mut extremes: Vec<(f64, u32, &str)> = Vec::new();
    for e in entries {
        let Some(s) = &e.scores else { continue };
        let scale = |run: &str| f(&s["runs"][run]["sigma_scale"]);
        for run in SIGMA_RUNS {
            if let Some(x) = scale(run) {
                extremes.push((x, e.index, run));
            }
        }
        let shown = |run: &str| scale(run).map_or("-".into(), |x| format!("{x:.2}"));
        let incons = |run: &str| {
            let r = &s["runs"][run];
            match (f(&r["inconsistent"]), f(&r["samples"])) {
                (Some(k), Some(n)) if n > 0.0 => format!("{:.1} %", 100.0 * k / n),
                _ => "n/a".into(),
            }
        };
        let j = &s["runs"]["joined"]["join"];
        let (bad, before) = (
            f(&j["valid_beyond_3_sigma"]),
            f(&j["valid_beyond_3_sigma_before_jump"]),
        );
        let bad_text = match (bad, before) {
            (Some(b), Some(p)) => format!("{p:.0} / {:.0}", b - p),
            _ => "-".into(),
        };
        out.push_str(&format!(
            "{:>4} {:<6} {:>6} | {:>6} {:>6} {:>6} {:>12} | {:>14} {:>7} | {:>12}\n",
            e.index,
            s["machine"]["magnet"].as_str().unwrap_or("?"),
            f(&s["machine"]["sample_rate_hz"]).map_or("-".into(), |x| format!("{}", x / 1e3)),
            shown("steady"),
            shown("cycle"),
            shown("joined"),
            shown("joined_plain"),
            incons("steady"),
            incons("cycle"),
            bad_text,
        ));
    }
    extremes.sort_by(|a, b| a.0.total_cmp(&b.0));
    if let (Some(lo), Some(hi)) = (extremes.first(), extremes.last()) {
        out.push_str(&format!(
            "widest error bar: machine {} {} (scale {:.2}); narrowest: machine {} {} (scale {:.2})\n",
            lo.1, lo.2, lo.0, hi.1, hi.2, hi.0
        ));
    }
    out
}

/// The score `target` reads on a machine and how bad it is (larger is worse); a
/// missing time counts as infinitely late.
fn badness(target: &Target, s: &Value) -> Option<(f64, f64)> {
    let r = &s["runs"][target.run.name()];
    let j = &r["join"];
    // Outside the band: the distance to it; inside: a tie-break towards its edges.
    let band = |v: Option<f64>, lo: f64, hi: f64| {
        v.map(|x| {
            let outside = (lo - x).max(x - hi).max(0.0);
            (x, outside + 1e-3 * (x - 0.5 * (lo + hi)).abs())
        })
    };
    let late = |v: Option<f64>| Some(v.map_or((f64::INFINITY, f64::INFINITY), |x| (x, x)));
    match target.rule {
        Rule::Within1Sigma => band(f(&r["within_1_sigma"]), 0.55, 0.85),
        Rule::Within2Sigma => band(f(&r["within_2_sigma"]), 0.90, 0.985),
        Rule::MaxError => f(&r["max_abs_valid_error_c"]).map(|x| (x, x)),
        Rule::Coverage => f(&r["coverage_at_speed"]).map(|x| (x, -x)),
        Rule::NoValidBeyond3Sigma => f(&j["valid_beyond_3_sigma"]).map(|x| (x, x)),
        Rule::ValidAgain => late(f(&j["valid_again_s"])),
        Rule::Inconsistent => late(f(&j["inconsistent_after_s"])),
    }
}

fn worst_per_target(entries: &[Entry]) -> Value {
    let mut out = serde_json::Map::new();
    for t in &TARGETS {
        let worst = entries
            .iter()
            .filter_map(|e| {
                let s = e.scores.as_ref()?;
                if s["verdicts"][t.name] == "na" {
                    return None;
                }
                badness(t, s).map(|(value, bad)| (e.index, value, bad))
            })
            .max_by(|a, b| a.2.total_cmp(&b.2));
        let entry = match worst {
            Some((index, value, _)) => {
                json!({ "machine": index, "value": finite_or_null(value), "rule": t.text })
            }
            None => json!({ "machine": null, "value": null, "rule": t.text }),
        };
        out.insert(t.name.to_string(), entry);
    }
    Value::Object(out)
}

fn finite_or_null(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

fn worst_text(worst: &Value) -> String {
    let mut out = String::from("\nworst machine per score:\n");
    for t in &TARGETS {
        let w = &worst[t.name];
        let share = matches!(
            t.rule,
            Rule::Within1Sigma | Rule::Within2Sigma | Rule::Coverage
        );
        let value = match f(&w["value"]) {
            None if w["machine"].is_null() => "no machine".to_string(),
            None => "never".to_string(),
            Some(x) if share => format!("{:.1} %", 100.0 * x),
            Some(x) => format!("{x:.2}"),
        };
        out.push_str(&format!(
            "  {:<32} machine {:>4}: {value:<10} ({})\n",
            t.name, w["machine"], t.text
        ));
    }
    out
}

fn target_summary(entries: &[Entry]) -> Value {
    let targets: Vec<Value> = TARGETS
        .iter()
        .map(|t| {
            let count = |want: &str| {
                entries
                    .iter()
                    .filter(|e| {
                        e.scores
                            .as_ref()
                            .is_some_and(|s| s["verdicts"][t.name] == want)
                    })
                    .count()
            };
            json!({
                "name": t.name,
                "rule": t.text,
                "pass": count("pass"),
                "fail": count("fail"),
                "na": count("na"),
            })
        })
        .collect();
    let failed = entries.iter().filter(|e| e.scores.is_none()).count();
    json!({
        "per_target": targets,
        "machines": entries.len(),
        "machines_without_scores": failed,
    })
}

fn summary_text(summary: &Value) -> String {
    let mut out = format!(
        "\ntargets over {} machines ({} without scores): pass / fail / n/a\n",
        summary["machines"], summary["machines_without_scores"]
    );
    for t in summary["per_target"].as_array().into_iter().flatten() {
        out.push_str(&format!(
            "  {:<32} {:>3} / {:>3} / {:>3}\n",
            t["name"].as_str().unwrap_or("?"),
            t["pass"],
            t["fail"],
            t["na"]
        ));
    }
    out
}
