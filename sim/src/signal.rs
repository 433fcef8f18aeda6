//! Scripted input signals: DC-link voltage, switching frequency, coolant and ambient
//! temperature, and scripted magnet / winding / heatsink temperatures.
//!
//! A [`Signal`] is written in a scenario either as a plain number (a constant) or as a
//! table combining a level, piecewise-linear knots, a sine and a smooth random wander:
//!
//! ```toml
//! vdc_v = 350                                   # constant
//! vdc_v = { value = 350, random_amplitude = 60, random_period_s = 2.5 }
//! magnet_c = { points = [[0, 20], [34, 90]] }   # ramp 20 -> 90 degC over 34 s
//! ```
//!
//! The value at time `t` is `base(t) + sine(t) + wander(t)`, where `base` is `value`
//! when `points` is empty and the linear interpolation of `points` otherwise (held
//! constant before the first and after the last knot). The wander interpolates linearly
//! between random knots drawn uniformly in `±random_amplitude` every `random_period_s`
//! seconds, so it is continuous (a varying input never jumps inside a steady segment)
//! and reproducible from the scenario seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::de::{self, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};
use std::fmt;

/// A scripted input. See the module documentation for the TOML forms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Signal {
    /// Constant level, used when `points` is empty.
    pub value: f64,
    /// `[t_s, value]` knots, times strictly increasing; when present they replace `value`.
    pub points: Vec<[f64; 2]>,
    /// Amplitude of an added sine, in the signal's unit.
    pub sine_amplitude: f64,
    /// Period of the added sine, s (ignored when `sine_amplitude` is 0).
    pub sine_period_s: f64,
    /// Half-range of an added smooth random wander, in the signal's unit.
    pub random_amplitude: f64,
    /// Spacing of the random wander's knots, s (ignored when `random_amplitude` is 0).
    pub random_period_s: f64,
}

impl Signal {
    /// A signal that is `value` at all times.
    pub const fn constant(value: f64) -> Self {
        Self {
            value,
            points: Vec::new(),
            sine_amplitude: 0.0,
            sine_period_s: 0.0,
            random_amplitude: 0.0,
            random_period_s: 0.0,
        }
    }

    /// True when the signal never changes.
    pub fn is_constant(&self) -> bool {
        self.points.len() <= 1 && self.sine_amplitude == 0.0 && self.random_amplitude == 0.0
    }

    /// Checks the signal; `key` is its scenario key, used in the error.
    pub(crate) fn validate(&self, key: &str) -> Result<(), (String, String)> {
        let bad = |sub: &str, reason: &str| Err((format!("{key}.{sub}"), reason.to_string()));
        if !self.value.is_finite() {
            return bad("value", "must be a finite number");
        }
        let mut last_t = f64::NEG_INFINITY;
        for (i, [t, v]) in self.points.iter().enumerate() {
            if !t.is_finite() || !v.is_finite() {
                return bad(
                    &format!("points[{i}]"),
                    "must hold two finite numbers [t_s, value]",
                );
            }
            if *t <= last_t {
                return bad(
                    &format!("points[{i}]"),
                    "times must increase strictly from one knot to the next",
                );
            }
            last_t = *t;
        }
        if !self.sine_amplitude.is_finite() {
            return bad("sine_amplitude", "must be a finite number");
        }
        if self.sine_amplitude != 0.0
            && !(self.sine_period_s.is_finite() && self.sine_period_s > 0.0)
        {
            return bad("sine_period_s", "must be > 0 when sine_amplitude is not 0");
        }
        if !(self.random_amplitude.is_finite() && self.random_amplitude >= 0.0) {
            return bad("random_amplitude", "must be a finite number >= 0");
        }
        if self.random_amplitude != 0.0
            && !(self.random_period_s.is_finite() && self.random_period_s > 0.0)
        {
            return bad(
                "random_period_s",
                "must be > 0 when random_amplitude is not 0",
            );
        }
        Ok(())
    }
}

impl Default for Signal {
    fn default() -> Self {
        Self::constant(0.0)
    }
}

/// The table form, with every key optional.
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SignalTable {
    value: f64,
    points: Vec<[f64; 2]>,
    sine_amplitude: f64,
    sine_period_s: f64,
    random_amplitude: f64,
    random_period_s: f64,
}

impl Default for SignalTable {
    fn default() -> Self {
        let s = Signal::constant(0.0);
        Self {
            value: s.value,
            points: s.points,
            sine_amplitude: s.sine_amplitude,
            sine_period_s: s.sine_period_s,
            random_amplitude: s.random_amplitude,
            random_period_s: s.random_period_s,
        }
    }
}

impl<'de> Deserialize<'de> for Signal {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Signal;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str(
                    "a number or a table with keys value, points, sine_amplitude, \
                     sine_period_s, random_amplitude, random_period_s",
                )
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Signal, E> {
                Ok(Signal::constant(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Signal, E> {
                Ok(Signal::constant(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Signal, E> {
                Ok(Signal::constant(v as f64))
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Signal, A::Error> {
                let t = SignalTable::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(Signal {
                    value: t.value,
                    points: t.points,
                    sine_amplitude: t.sine_amplitude,
                    sine_period_s: t.sine_period_s,
                    random_amplitude: t.random_amplitude,
                    random_period_s: t.random_period_s,
                })
            }
        }
        d.deserialize_any(V)
    }
}

/// One value or a list of values (`id_a = -50` or `id_a = [-10, -20, -50]`).
#[derive(Debug, Clone, PartialEq)]
pub struct Values(pub Vec<f64>);

impl Values {
    /// A single value.
    pub fn one(v: f64) -> Self {
        Self(vec![v])
    }
}

impl Default for Values {
    fn default() -> Self {
        Self::one(0.0)
    }
}

impl Serialize for Values {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.0.as_slice() {
            [v] => s.serialize_f64(*v),
            vs => vs.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for Values {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Values;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a list of numbers")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Values, E> {
                Ok(Values::one(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Values, E> {
                Ok(Values::one(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Values, E> {
                Ok(Values::one(v as f64))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Values, A::Error> {
                let mut out = Vec::new();
                while let Some(v) = seq.next_element::<f64>()? {
                    out.push(v);
                }
                Ok(Values(out))
            }
        }
        d.deserialize_any(V)
    }
}

/// A per-step duration, s: a number (always that), a list (one of its values per step,
/// uniformly: `ramp_s = [0, 0, 0.3, 1.5]` mixes steps and ramps) or `{ min, max }`
/// (uniform in the range: `hold_s = { min = 0.1, max = 2 }`). Draws come from the
/// scenario seed, so a scenario is reproducible.
#[derive(Debug, Clone, PartialEq)]
pub enum Span {
    /// Always this value, s.
    Fixed(f64),
    /// One of these values, drawn per step, s.
    Choice(Vec<f64>),
    /// Uniform in `[min, max]`, drawn per step, s.
    Range {
        /// Shortest, s.
        min: f64,
        /// Longest, s.
        max: f64,
    },
}

impl Span {
    /// The value for one step; draws from `rng` only when the span is random, so fixed
    /// spans leave every other random choice of a scenario where it was.
    pub(crate) fn draw<R: Rng>(&self, rng: &mut R) -> f64 {
        match self {
            Span::Fixed(v) => *v,
            Span::Choice(vs) => vs[rng.random_range(0..vs.len())],
            Span::Range { min, max } => {
                if max > min {
                    rng.random_range(*min..=*max)
                } else {
                    *min
                }
            }
        }
    }

    /// The shortest value a draw can give, s.
    pub fn min_s(&self) -> f64 {
        match self {
            Span::Fixed(v) => *v,
            Span::Choice(vs) => vs.iter().copied().fold(f64::INFINITY, f64::min),
            Span::Range { min, .. } => *min,
        }
    }

    /// The longest value a draw can give, s.
    pub fn max_s(&self) -> f64 {
        match self {
            Span::Fixed(v) => *v,
            Span::Choice(vs) => vs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            Span::Range { max, .. } => *max,
        }
    }

    /// Checks the span; `key` is its scenario key, used in the error.
    pub(crate) fn validate(&self, key: &str) -> Result<(), (String, String)> {
        let check = |k: String, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err((
                    k,
                    format!("must be a finite number of seconds >= 0, found {v}"),
                ))
            }
        };
        match self {
            Span::Fixed(v) => check(key.to_string(), *v),
            Span::Choice(vs) => {
                if vs.is_empty() {
                    return Err((key.to_string(), "a list needs at least one value".into()));
                }
                for (i, v) in vs.iter().enumerate() {
                    check(format!("{key}[{i}]"), *v)?;
                }
                Ok(())
            }
            Span::Range { min, max } => {
                check(format!("{key}.min"), *min)?;
                check(format!("{key}.max"), *max)?;
                if max < min {
                    return Err((
                        format!("{key}.max"),
                        format!("must be >= min ({min}), found {max}"),
                    ));
                }
                Ok(())
            }
        }
    }
}

impl Default for Span {
    fn default() -> Self {
        Span::Fixed(0.0)
    }
}

impl From<f64> for Span {
    fn from(v: f64) -> Self {
        Span::Fixed(v)
    }
}

impl Serialize for Span {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        match self {
            Span::Fixed(v) => s.serialize_f64(*v),
            Span::Choice(vs) => vs.serialize(s),
            Span::Range { min, max } => {
                let mut m = s.serialize_map(Some(2))?;
                m.serialize_entry("min", min)?;
                m.serialize_entry("max", max)?;
                m.end()
            }
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SpanRange {
    min: f64,
    max: f64,
}

impl<'de> Deserialize<'de> for Span {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Span;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number of seconds, a list of them, or a table { min, max }")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Span, E> {
                Ok(Span::Fixed(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Span, E> {
                Ok(Span::Fixed(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Span, E> {
                Ok(Span::Fixed(v as f64))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Span, A::Error> {
                let mut out = Vec::new();
                while let Some(v) = seq.next_element::<f64>()? {
                    out.push(v);
                }
                Ok(Span::Choice(out))
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Span, A::Error> {
                let r = SpanRange::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(Span::Range {
                    min: r.min,
                    max: r.max,
                })
            }
        }
        d.deserialize_any(V)
    }
}

/// A [`Signal`] prepared for evaluation at increasing times without allocation.
#[derive(Debug, Clone)]
pub(crate) struct SignalRt {
    constant: Option<f64>,
    value: f64,
    points: Vec<[f64; 2]>,
    cursor: usize,
    sine_amplitude: f64,
    sine_omega_rad_s: f64,
    random_knots: Vec<f64>,
    random_period_s: f64,
}

impl SignalRt {
    /// `stream` separates the random wander of different signals drawn from one seed.
    pub(crate) fn new(s: &Signal, seed: u64, stream: u64, duration_s: f64) -> Self {
        let constant = if s.is_constant() {
            Some(s.points.first().map_or(s.value, |p| p[1]))
        } else {
            None
        };
        let mut random_knots = Vec::new();
        if s.random_amplitude > 0.0 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(stream);
            let n = (duration_s / s.random_period_s).ceil() as usize + 2;
            random_knots
                .extend((0..n).map(|_| rng.random_range(-s.random_amplitude..=s.random_amplitude)));
        }
        Self {
            constant,
            value: s.value,
            points: s.points.clone(),
            cursor: 0,
            sine_amplitude: s.sine_amplitude,
            sine_omega_rad_s: if s.sine_amplitude != 0.0 {
                std::f64::consts::TAU / s.sine_period_s
            } else {
                0.0
            },
            random_knots,
            random_period_s: s.random_period_s,
        }
    }

    /// The value at `t_s`. Fastest when `t_s` moves forward a little per call.
    #[inline]
    pub(crate) fn at(&mut self, t_s: f64) -> f64 {
        if let Some(c) = self.constant {
            return c;
        }
        let mut v = self.base(t_s);
        if self.sine_amplitude != 0.0 {
            v += self.sine_amplitude * (self.sine_omega_rad_s * t_s).sin();
        }
        if !self.random_knots.is_empty() {
            let x = (t_s / self.random_period_s).max(0.0);
            let last = self.random_knots.len() - 1;
            let k = (x.floor() as usize).min(last - 1);
            let frac = (x - k as f64).clamp(0.0, 1.0);
            v += self.random_knots[k] + frac * (self.random_knots[k + 1] - self.random_knots[k]);
        }
        v
    }

    fn base(&mut self, t_s: f64) -> f64 {
        let p = &self.points;
        match p.len() {
            0 => self.value,
            1 => p[0][1],
            n => {
                if t_s <= p[0][0] {
                    return p[0][1];
                }
                if t_s >= p[n - 1][0] {
                    return p[n - 1][1];
                }
                while self.cursor + 1 < n - 1 && p[self.cursor + 1][0] <= t_s {
                    self.cursor += 1;
                }
                while self.cursor > 0 && p[self.cursor][0] > t_s {
                    self.cursor -= 1;
                }
                let [t0, v0] = p[self.cursor];
                let [t1, v1] = p[self.cursor + 1];
                v0 + (v1 - v0) * (t_s - t0) / (t1 - t0)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_interpolate_and_hold_at_the_ends() {
        let s = Signal {
            points: vec![[1.0, 10.0], [3.0, 30.0], [4.0, 0.0]],
            ..Signal::constant(0.0)
        };
        let mut rt = SignalRt::new(&s, 1, 0, 5.0);
        assert_eq!(rt.at(0.0), 10.0);
        assert_eq!(rt.at(2.0), 20.0);
        assert_eq!(rt.at(3.5), 15.0);
        assert_eq!(rt.at(9.0), 0.0);
        // Going back in time still gives the right answer.
        assert_eq!(rt.at(1.5), 15.0);
    }

    #[test]
    fn random_wander_is_bounded_continuous_and_seeded() {
        let s = Signal {
            value: 100.0,
            random_amplitude: 5.0,
            random_period_s: 0.5,
            ..Signal::constant(0.0)
        };
        let mut a = SignalRt::new(&s, 7, 3, 10.0);
        let mut b = SignalRt::new(&s, 7, 3, 10.0);
        let mut c = SignalRt::new(&s, 8, 3, 10.0);
        let mut prev = a.at(0.0);
        let mut differs = false;
        for k in 1..10_000 {
            let t = k as f64 * 1e-3;
            let v = a.at(t);
            assert!((95.0..=105.0).contains(&v));
            assert!((v - prev).abs() < 0.05, "jump at t={t}");
            assert_eq!(v, b.at(t));
            differs |= v != c.at(t);
            prev = v;
        }
        assert!(differs, "another seed gives another wander");
    }

    #[test]
    fn validation_names_the_sub_key() {
        let s = Signal {
            points: vec![[0.0, 1.0], [0.0, 2.0]],
            ..Signal::constant(0.0)
        };
        let (key, _) = s.validate("inverter.vdc_v").unwrap_err();
        assert_eq!(key, "inverter.vdc_v.points[1]");
    }
}
