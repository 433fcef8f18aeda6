//! Value parsers of the `pmtemp produce` options: finite numbers within the bounds the
//! producer's arithmetic takes; clap names the option in the message.

/// A finite number within `min..=max` (`unit` for the message); clap names the option.
pub fn ranged(text: &str, min: f64, max: f64, unit: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number"))?;
    if !(v.is_finite() && (min..=max).contains(&v)) {
        return Err(format!("must be between {min} and {max} {unit}, got {v}"));
    }
    Ok(v)
}

// The bounds keep every period and deadline in whole nanoseconds within u64 and the
// pacer's arithmetic exact: a rate of 1e-9 Hz would be a period of 31 years.
pub fn rate_hz(text: &str) -> Result<f64, String> {
    ranged(text, 1.0, 1e6, "Hz")
}

pub fn duration_s(text: &str) -> Result<f64, String> {
    let v = ranged(text, 0.0, 365.0 * 86_400.0, "s")?;
    if v == 0.0 {
        return Err("must be above 0 s (omit --duration to run until the source ends)".into());
    }
    Ok(v)
}

pub fn speedup(text: &str) -> Result<f64, String> {
    ranged(text, 1e-3, 1e3, "(times the source's own pace)")
}

pub fn interval_us(text: &str) -> Result<f64, String> {
    ranged(text, 1.0, 1e6, "µs")
}

pub fn spin_us(text: &str) -> Result<f64, String> {
    ranged(text, 0.0, 1e6, "µs")
}

pub fn max_catch_up_ms(text: &str) -> Result<f64, String> {
    ranged(text, 0.0, 60_000.0, "ms")
}

pub fn wait_timeout_s(text: &str) -> Result<f64, String> {
    ranged(text, 0.0, 86_400.0, "s")
}
