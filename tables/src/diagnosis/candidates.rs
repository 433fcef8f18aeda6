//! Candidate effects: which terms are tried, what they mean physically, and whether a
//! fitted coefficient is physically plausible.
//!
//! Every candidate is a small set of [`ExtensionTerm`] shapes `(x − r)·m` on one
//! channel `x` (or none) with operating-point multipliers `m`:
//!
//! * **Physical** templates, tried for channels whose name says what they measure:
//!   - `ra_winding`: `(t_winding − r)·iq`, the stator resistance following the winding
//!     temperature (copper: 0.393 %/K);
//!   - `dead_time_vdc`: `(vdc − r)·ΔVq_dead`, the dead-time error `t_d·f_sw·Vdc`
//!     scaling with the DC-link voltage (`ΔVq_dead` is the table's dead-time-shaped
//!     part, see [`Multiplier::DeadTimeDvq`]);
//!   - `dead_time_fsw`: `(f_sw − r)·ΔVq_dead`, the same with the switching frequency;
//!   - `device_drop_<x>`: `(x − r)·ΔVq_dead + (x − r)·iq` for any other temperature
//!     channel (heatsink, coolant, ambient): the device threshold and slope following
//!     the device temperature.
//! * **Operating-point** terms without a channel: errors of the model's own
//!   parameters (`ra_error` ∝ iq, `flux_error` ∝ ωe, `ld_error` ∝ ωe·id,
//!   `cross_coupling` ∝ ωe·iq), of the magnet's flux against temperature away from the
//!   tables' calibration temperatures (`beta_error` ∝ ωe·δT, `flux_curvature` adds
//!   ωe·δT²: NdFeB's flux is not linear in temperature), of the current magnitude or
//!   angle, and a scale error of the tables (`table_scale`, `dead_time_scale`) or a
//!   constant offset.
//! * **Generic** terms for every channel: `(x − r)`, `(x − r)·iq`, `(x − r)·ωe`,
//!   `(x − r)·ΔVq`.
//!
//! Channel names come from the data; the recognised ones are listed in
//! [`ChannelRole::of`].

use crate::extension::{ExtensionTerm, Multiplier, fmt_g, fmt_references};
use crate::model::CalibratedModel;
use crate::recording::names;
use serde::Serialize;

/// What a channel measures, as far as its name tells.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelRole {
    /// Stator winding temperature (`t_winding_c`, or a name with `winding`/`stator`).
    WindingTemperature,
    /// DC-link voltage (`vdc_v`, or a name with `vdc`, `udc`, `dc_link`).
    DcLinkVoltage,
    /// Switching frequency (a name with `f_sw`, `fsw`, `switching`, `pwm`).
    SwitchingFrequency,
    /// Any other temperature (a name ending in `_c` or containing `temp`).
    OtherTemperature,
    /// Anything else.
    Other,
}

impl ChannelRole {
    pub fn of(name: &str) -> ChannelRole {
        let n = name.to_ascii_lowercase();
        let has = |s: &str| n.contains(s);
        if n == names::T_WINDING_C || has("winding") || has("stator") {
            ChannelRole::WindingTemperature
        } else if n == names::VDC_V || has("vdc") || has("udc") || has("dc_link") {
            ChannelRole::DcLinkVoltage
        } else if has("f_sw") || has("fsw") || has("switching") || has("pwm") {
            ChannelRole::SwitchingFrequency
        } else if n.ends_with("_c") || has("temp") {
            ChannelRole::OtherTemperature
        } else {
            ChannelRole::Other
        }
    }
}

/// Family of a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CandidateKind {
    Physical,
    OperatingPoint,
    Generic,
}

/// The template a candidate instantiates (decides its meaning and plausibility).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Template {
    RaWinding,
    DeadTimeVdc,
    DeadTimeFsw,
    DeviceDrop,
    OperatingPoint(Multiplier),
    CurrentAngle,
    FluxCurvature,
    Generic(Multiplier),
}

/// One candidate effect: a channel (index into the diagnosis channel list, or none)
/// and the multipliers of its terms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateSpec {
    pub name: String,
    pub kind: CandidateKind,
    pub template: Template,
    pub channel: Option<usize>,
    pub multipliers: Vec<Multiplier>,
}

/// `t_heatsink_c` → `heatsink`, `f_sw_hz` → `f_sw`: for effect names.
fn short(name: &str) -> &str {
    let s = name.strip_prefix("t_").unwrap_or(name);
    for suffix in ["_c", "_v", "_hz", "_a", "_rad_s"] {
        if let Some(x) = s.strip_suffix(suffix) {
            return x;
        }
    }
    s
}

/// Every candidate for the given channels (names of the diagnosis channel list).
pub fn candidates(channels: &[String]) -> Vec<CandidateSpec> {
    let mut out = Vec::new();
    for (c, name) in channels.iter().enumerate() {
        let physical = match ChannelRole::of(name) {
            ChannelRole::WindingTemperature => Some((
                if name == names::T_WINDING_C {
                    "ra_winding".to_string()
                } else {
                    format!("ra_{}", short(name))
                },
                Template::RaWinding,
                vec![Multiplier::Iq],
            )),
            ChannelRole::DcLinkVoltage => Some((
                if name == names::VDC_V {
                    "dead_time_vdc".to_string()
                } else {
                    format!("dead_time_{}", short(name))
                },
                Template::DeadTimeVdc,
                vec![Multiplier::DeadTimeDvq],
            )),
            ChannelRole::SwitchingFrequency => Some((
                "dead_time_fsw".to_string(),
                Template::DeadTimeFsw,
                vec![Multiplier::DeadTimeDvq],
            )),
            ChannelRole::OtherTemperature => Some((
                format!("device_drop_{}", short(name)),
                Template::DeviceDrop,
                vec![Multiplier::DeadTimeDvq, Multiplier::Iq],
            )),
            ChannelRole::Other => None,
        };
        let mut physical_single = None;
        if let Some((n, template, multipliers)) = physical {
            if multipliers.len() == 1 {
                physical_single = Some(multipliers[0]);
            }
            out.push(CandidateSpec {
                name: n,
                kind: CandidateKind::Physical,
                template,
                channel: Some(c),
                multipliers,
            });
        }
        for m in [
            Multiplier::One,
            Multiplier::Iq,
            Multiplier::OmegaE,
            Multiplier::TableDvq,
        ] {
            if physical_single == Some(m) {
                continue; // the physical template is this very term
            }
            out.push(CandidateSpec {
                name: match m {
                    Multiplier::One => name.clone(),
                    m => format!("{name}*{}", m.label()),
                },
                kind: CandidateKind::Generic,
                template: Template::Generic(m),
                channel: Some(c),
                multipliers: vec![m],
            });
        }
    }
    let op = |name: &str, m: Multiplier| CandidateSpec {
        name: name.to_string(),
        kind: CandidateKind::OperatingPoint,
        template: Template::OperatingPoint(m),
        channel: None,
        multipliers: vec![m],
    };
    out.push(op("ra_error", Multiplier::Iq));
    out.push(op("flux_error", Multiplier::OmegaE));
    out.push(op("ld_error", Multiplier::IdOmegaE));
    out.push(op("cross_coupling", Multiplier::IqOmegaE));
    out.push(op("current_magnitude", Multiplier::CurrentMagnitude));
    out.push(CandidateSpec {
        name: "current_angle".into(),
        kind: CandidateKind::OperatingPoint,
        template: Template::CurrentAngle,
        channel: None,
        multipliers: vec![Multiplier::SinCurrentAngle, Multiplier::CosCurrentAngle],
    });
    out.push(op("beta_error", Multiplier::OmegaTemperatureDeviation));
    out.push(CandidateSpec {
        name: "flux_curvature".into(),
        kind: CandidateKind::OperatingPoint,
        template: Template::FluxCurvature,
        channel: None,
        multipliers: vec![
            Multiplier::OmegaTemperatureDeviation,
            Multiplier::OmegaTemperatureDeviationSq,
        ],
    });
    out.push(op("dead_time_scale", Multiplier::DeadTimeDvq));
    out.push(op("table_scale", Multiplier::TableDvq));
    out.push(op("dvq_offset", Multiplier::One));
    out
}

/// What a fitted effect means and whether its size is physically possible.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plausibility {
    /// The physical mechanism in one sentence.
    pub meaning: String,
    /// The fitted size in physical terms (implied coefficients, references).
    pub implied: String,
    /// `Some(true)`: within the physical range; `Some(false)`: outside it (the term
    /// still reduces the error, but probably stands for something else); `None`: a
    /// generic term with no physical prior.
    pub plausible: Option<bool>,
}

/// Context for [`plausibility`]: the model and the channel statistics of the data.
pub struct Context<'a> {
    pub model: &'a CalibratedModel,
    /// (name, mean over the diagnosis segments) of every channel.
    pub channel_means: &'a [(String, f64)],
}

impl Context<'_> {
    fn mean_of(&self, pred: impl Fn(&str) -> bool) -> Option<f64> {
        self.channel_means
            .iter()
            .find(|(n, _)| pred(n))
            .map(|(_, v)| *v)
    }
}

/// Meaning and plausibility of a fitted candidate (`terms` in its multiplier order).
pub fn plausibility(spec: &CandidateSpec, terms: &[ExtensionTerm], cx: &Context) -> Plausibility {
    // The set under the tables: the one the estimator applies for general (id, iq).
    let p = cx.model.parameters.sets[3][1];
    let v_sat = cx
        .model
        .tables
        .first()
        .map(|t| t.inverter.v_sat_v)
        .unwrap_or(0.0);
    let coefficient = |m: Multiplier| {
        terms
            .iter()
            .filter(|t| t.multiplier == m)
            .map(|t| t.coefficient)
            .sum::<f64>()
    };
    let references = terms
        .iter()
        .find(|t| t.channel.is_some())
        .map(|t| t.reference.clone())
        .unwrap_or_default();
    let reference_text = fmt_references(&references);
    // One number for the implied sizes: the mean over the tables.
    let reference = if references.is_empty() {
        f64::NAN
    } else {
        references.iter().sum::<f64>() / references.len() as f64
    };
    let channel = terms
        .first()
        .and_then(|t| t.channel.clone())
        .unwrap_or_default();
    let volts_per_k_1000 = (p.flux_wb * p.beta_per_k * 1000.0).abs();
    match spec.template {
        Template::RaWinding => {
            let c = coefficient(Multiplier::Iq);
            let alpha_model = c / p.ra_ohm;
            let copper = 3.93e-3;
            let r20_copper = c / copper;
            Plausibility {
                meaning: format!(
                    "the stator resistance follows the winding temperature `{channel}`: ΔVq = ΔRa·iq with ΔRa = c·({channel} − {reference_text})"
                ),
                implied: format!(
                    "c = {} Ω/K = {:.3} %/K of the model's Ra {:.3} mΩ (copper: 0.393 %/K, but the model's Ra also holds the device slope); with copper's coefficient the winding is {:.3} mΩ at 20 °C; the model was right at {channel} = {reference_text} (per table: each table absorbed the winding temperature of its calibration data)",
                    fmt_g(c),
                    100.0 * alpha_model,
                    1e3 * p.ra_ohm,
                    1e3 * r20_copper,
                ),
                plausible: Some(
                    c > 0.0 && r20_copper <= 1.5 * p.ra_ohm && r20_copper >= 0.1 * p.ra_ohm,
                ),
            }
        }
        Template::DeadTimeVdc | Template::DeadTimeFsw => {
            let c = coefficient(Multiplier::DeadTimeDvq);
            let share = c * reference;
            let (what, other) = if spec.template == Template::DeadTimeVdc {
                (
                    "DC-link voltage",
                    cx.mean_of(|n| ChannelRole::of(n) == ChannelRole::SwitchingFrequency)
                        .map(|f| ("f_sw", f))
                        .unwrap_or(("f_sw (assumed)", 10_000.0)),
                )
            } else {
                (
                    "switching frequency",
                    cx.mean_of(|n| ChannelRole::of(n) == ChannelRole::DcLinkVoltage)
                        .map(|v| ("Vdc", v))
                        .unwrap_or(("Vdc (assumed)", 350.0)),
                )
            };
            let dead_amplitude_v = share * v_sat;
            let dead_time_s = if reference != 0.0 && other.1 != 0.0 {
                dead_amplitude_v / (reference * other.1)
            } else {
                f64::NAN
            };
            Plausibility {
                meaning: format!(
                    "the dead-time voltage error t_d·f_sw·Vdc scales with the {what} `{channel}`: ΔVq = c·({channel} − {reference_text})·ΔVq_dead"
                ),
                implied: format!(
                    "{:.1} % of the dead-time-shaped error (v_sat {:.3} V) is proportional to {channel} at {}: a dead-time amplitude of {:.3} V per phase, i.e. t_d = {:.3} µs at {} = {}",
                    100.0 * share,
                    v_sat,
                    fmt_g(reference),
                    dead_amplitude_v,
                    1e6 * dead_time_s,
                    other.0,
                    fmt_g(other.1)
                ),
                // The proportional part cannot exceed the whole saturating error, and a
                // dead-time compensation rarely removes more than 90 % of it.
                plausible: Some((0.1..=1.1).contains(&share)),
            }
        }
        Template::DeviceDrop => {
            let c1 = coefficient(Multiplier::DeadTimeDvq);
            let c2 = coefficient(Multiplier::Iq);
            Plausibility {
                meaning: format!(
                    "the inverter devices' threshold and on-state slope follow the temperature `{channel}`: ΔVq = c1·({channel} − r)·ΔVq_dead + c2·({channel} − r)·iq, r = {reference_text}"
                ),
                implied: format!(
                    "the saturating error changes by {:.3} %/K ({:.2} mV/K of its {:.3} V), the device slope by {} µΩ/K; device drops move by 0.1..1 %/K",
                    100.0 * c1,
                    1e3 * c1 * v_sat,
                    v_sat,
                    fmt_g(1e6 * c2)
                ),
                plausible: Some(c1.abs() <= 0.01 && (c2 * 100.0).abs() <= p.ra_ohm.max(1e-4)),
            }
        }
        Template::OperatingPoint(m) => {
            let c = coefficient(m);
            let (meaning, implied, plausible) = match m {
                Multiplier::Iq => (
                    "the model's resistance is off: ΔVq = ΔRa·iq".to_string(),
                    format!(
                        "ΔRa = {} mΩ ({:+.1} % of the model's {:.3} mΩ)",
                        fmt_g(1e3 * c),
                        100.0 * c / p.ra_ohm,
                        1e3 * p.ra_ohm
                    ),
                    Some((c / p.ra_ohm).abs() <= 0.5),
                ),
                Multiplier::OmegaE => (
                    "the model's magnet flux is off: ΔVq = ΔΦ·ωe".to_string(),
                    format!(
                        "ΔΦ = {} mWb ({:+.2} % of Φn, {:+.1} K of magnet temperature)",
                        fmt_g(1e3 * c),
                        100.0 * c / p.flux_wb,
                        c / (p.flux_wb * p.beta_per_k)
                    ),
                    Some((c / p.flux_wb).abs() <= 0.05),
                ),
                Multiplier::IdOmegaE => (
                    "the model's d-axis inductance is off: ΔVq = ΔLd·ωe·id".to_string(),
                    format!(
                        "ΔLd = {} µH ({:+.1} % of the model's {:.1} µH)",
                        fmt_g(1e6 * c),
                        100.0 * c / p.ld_h,
                        1e6 * p.ld_h
                    ),
                    Some((c / p.ld_h).abs() <= 0.3),
                ),
                Multiplier::IqOmegaE => (
                    "cross-coupling: the magnet flux seen on the q axis changes with iq (cross-saturation): ΔVq = c·ωe·iq".to_string(),
                    format!(
                        "c = {} µWb/A: {:+.2} % of Φn per 100 A",
                        fmt_g(1e6 * c),
                        100.0 * 100.0 * c / p.flux_wb
                    ),
                    Some((100.0 * c / p.flux_wb).abs() <= 0.05),
                ),
                Multiplier::CurrentMagnitude => (
                    "an error growing with the current magnitude (saturation, losses)".to_string(),
                    format!("{} V per 100 A", fmt_g(100.0 * c)),
                    None,
                ),
                Multiplier::DeadTimeDvq => (
                    "the dead-time-shaped part of the tables is off by a constant factor".to_string(),
                    format!("{:+.1} % of it", 100.0 * c),
                    Some(c.abs() <= 0.3),
                ),
                Multiplier::TableDvq => (
                    "the tables' ΔVq is off by a constant factor".to_string(),
                    format!("{:+.1} % of it", 100.0 * c),
                    Some(c.abs() <= 0.3),
                ),
                Multiplier::One => (
                    "a constant q-axis voltage offset (sensor or reference offset)".to_string(),
                    format!(
                        "{} V, {:+.1} K at 1000 rad/s",
                        fmt_g(c),
                        c / volts_per_k_1000
                    ),
                    None,
                ),
                Multiplier::OmegaTemperatureDeviation => (
                    "the magnet's flux changes with temperature faster or slower than the model's β away from the tables' calibration temperatures: ΔVq = ΔΦnβ·ωe·(T̂ − T_cal)".to_string(),
                    format!(
                        "Δβ = {} %/K ({:+.1} % of the model's β {:.4} %/K)",
                        fmt_g(100.0 * c / p.flux_wb),
                        100.0 * c / (p.flux_wb * p.beta_per_k),
                        100.0 * p.beta_per_k
                    ),
                    Some((c / (p.flux_wb * p.beta_per_k)).abs() <= 0.3),
                ),
                Multiplier::SinCurrentAngle
                | Multiplier::CosCurrentAngle
                | Multiplier::OmegaTemperatureDeviationSq
                | Multiplier::OmegaFluxCurvature => {
                    (m.label().to_string(), String::new(), None)
                }
            };
            Plausibility {
                meaning,
                implied,
                plausible,
            }
        }
        Template::FluxCurvature => {
            let c1 = coefficient(Multiplier::OmegaTemperatureDeviation);
            let c2 = coefficient(Multiplier::OmegaTemperatureDeviationSq);
            let beta2 = c2 / p.flux_wb;
            Plausibility {
                meaning: "the magnet's flux is not linear in temperature (eq. 2 is first order): away from the tables' calibration temperatures T_cal, ΔVq = ωe·Φn·(Δβ·δT + β2·δT²), δT = T̂ − T_cal".into(),
                implied: format!(
                    "β2 = {} /K² (NdFeB: of order −1e-6 /K²), Δβ = {} %/K ({:+.1} % of the model's β)",
                    fmt_g(beta2),
                    fmt_g(100.0 * c1 / p.flux_wb),
                    100.0 * c1 / (p.flux_wb * p.beta_per_k)
                ),
                plausible: Some(beta2.abs() <= 2e-5 && (c1 / (p.flux_wb * p.beta_per_k)).abs() <= 0.3),
            }
        }
        Template::CurrentAngle => Plausibility {
            meaning: "an error following the current angle (what the ΔVq tables should hold)"
                .into(),
            implied: format!(
                "{} V·sin + {} V·cos of the current angle",
                fmt_g(coefficient(Multiplier::SinCurrentAngle)),
                fmt_g(coefficient(Multiplier::CosCurrentAngle))
            ),
            plausible: None,
        },
        Template::Generic(m) => {
            let c = coefficient(m);
            Plausibility {
                meaning: format!(
                    "no physical template: ΔVq depends linearly on `{channel}`{}",
                    match m {
                        Multiplier::One => String::new(),
                        m => format!(", times {}", m.label()),
                    }
                ),
                implied: format!(
                    "{} V per unit of {channel}{} (zero at {channel} = {reference_text})",
                    fmt_g(c),
                    match m {
                        Multiplier::One => String::new(),
                        m => format!(" and {}{}", m.label(), unit_suffix(m)),
                    },
                ),
                plausible: None,
            }
        }
    }
}

fn unit_suffix(m: Multiplier) -> String {
    if m.unit().is_empty() {
        String::new()
    } else {
        format!(" ({})", m.unit())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_from_names() {
        assert_eq!(
            ChannelRole::of("t_winding_c"),
            ChannelRole::WindingTemperature
        );
        assert_eq!(ChannelRole::of("vdc_v"), ChannelRole::DcLinkVoltage);
        assert_eq!(ChannelRole::of("f_sw_hz"), ChannelRole::SwitchingFrequency);
        assert_eq!(
            ChannelRole::of("t_heatsink_c"),
            ChannelRole::OtherTemperature
        );
        assert_eq!(ChannelRole::of("oil_pressure_bar"), ChannelRole::Other);
    }

    #[test]
    fn candidates_cover_templates_without_duplicates() {
        let channels: Vec<String> = ["vdc_v", "t_winding_c", "t_heatsink_c", "f_sw_hz", "x"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let c = candidates(&channels);
        let names: Vec<&str> = c.iter().map(|c| c.name.as_str()).collect();
        for n in [
            "dead_time_vdc",
            "ra_winding",
            "device_drop_heatsink",
            "dead_time_fsw",
            "x*iq",
            "vdc_v*dvq",
            "ra_error",
            "current_angle",
        ] {
            assert!(names.contains(&n), "{n} missing from {names:?}");
        }
        // t_winding_c*iq is ra_winding itself.
        assert!(!names.contains(&"t_winding_c*iq"));
        let mut sorted = names.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), names.len());
    }
}
