//! Latency histograms (HdrHistogram, nanoseconds, 3 significant digits) and the summary
//! the subscriber hands back to the orchestrator.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Highest latency a histogram holds; anything longer is recorded as this (and shows as
/// the max). 100 s is far beyond any run's length.
const HIGHEST_NS: u64 = 100_000_000_000;

/// A latency histogram in nanoseconds.
pub struct Latency {
    hist: Histogram<u64>,
}

impl Default for Latency {
    fn default() -> Self {
        Self::new()
    }
}

impl Latency {
    pub fn new() -> Self {
        Self {
            // 1 ns .. 100 s with 3 significant digits: about 30 kB, no allocation when
            // recording.
            hist: Histogram::new_with_bounds(1, HIGHEST_NS, 3)
                .expect("constant histogram bounds are valid"),
        }
    }

    pub fn record_ns(&mut self, ns: u64) {
        self.hist.saturating_record(ns.max(1));
    }

    /// Adds every value of `other` (histograms of several drives into one).
    pub fn add(&mut self, other: &Latency) {
        // Same bounds and precision on both sides, so adding cannot fail.
        let _ = self.hist.add(&other.hist);
    }

    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    pub fn summary(&self) -> LatencyStats {
        let h = &self.hist;
        let us = |ns: u64| ns as f64 / 1e3;
        if h.is_empty() {
            return LatencyStats::default();
        }
        let mut cdf: Vec<(f64, f64)> = Vec::new();
        // Points get denser towards the tail (each halving of the remaining fraction
        // gets 4 more), which is what a tail plot needs.
        for v in h.iter_quantiles(4) {
            let point = (us(v.value_iterated_to()), v.quantile_iterated_to());
            // Several quantile steps can end in one bucket; the highest fraction counts.
            match cdf.last_mut() {
                Some(last) if last.0 == point.0 => *last = point,
                _ => cdf.push(point),
            }
        }
        LatencyStats {
            count: h.len(),
            min_us: us(h.min()),
            mean_us: h.mean() / 1e3,
            p50_us: us(h.value_at_quantile(0.50)),
            p90_us: us(h.value_at_quantile(0.90)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            p9999_us: us(h.value_at_quantile(0.9999)),
            max_us: us(h.max()),
            cdf,
        }
    }
}

/// Percentiles of one latency, microseconds.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencyStats {
    pub count: u64,
    pub min_us: f64,
    pub mean_us: f64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub p9999_us: f64,
    pub max_us: f64,
    /// (latency µs, fraction of samples at or below it), for the CDF plot.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cdf: Vec<(f64, f64)>,
}

impl LatencyStats {
    /// The same statistics without the CDF points (for compact JSON summaries).
    pub fn without_cdf(&self) -> Self {
        Self {
            cdf: Vec::new(),
            ..self.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut l = Latency::new();
        // 1..=10000 µs, uniformly.
        for k in 1..=10_000u64 {
            l.record_ns(k * 1000);
        }
        let s = l.summary();
        assert_eq!(s.count, 10_000);
        let close = |a: f64, b: f64| (a - b).abs() <= b * 0.002 + 1e-9;
        assert!(close(s.p50_us, 5000.0), "{}", s.p50_us);
        assert!(close(s.p99_us, 9900.0), "{}", s.p99_us);
        assert!(close(s.p999_us, 9990.0), "{}", s.p999_us);
        assert!(close(s.max_us, 10_000.0), "{}", s.max_us);
        assert!(close(s.min_us, 1.0), "{}", s.min_us);
        let last = s.cdf.last().unwrap();
        assert!((last.1 - 1.0).abs() < 1e-9);
        assert!(
            s.cdf
                .windows(2)
                .all(|w| w[0].0 < w[1].0 && w[0].1 <= w[1].1)
        );
    }

    #[test]
    fn empty_and_out_of_range_values() {
        assert_eq!(Latency::new().summary().count, 0);
        let mut l = Latency::new();
        l.record_ns(0);
        l.record_ns(u64::MAX);
        let s = l.summary();
        assert_eq!(s.count, 2);
        assert!(s.max_us >= 99_000_000.0);
    }
}
