//! `CLOCK_MONOTONIC`, the time base of every pmtemp timestamp.
//!
//! The daemon stamps each estimate with `CLOCK_MONOTONIC` when it publishes it; the
//! client judges age against the same clock. Both must run on the same machine and in
//! the same time namespace (Linux time namespaces can offset `CLOCK_MONOTONIC`).

use std::time::Duration;

/// Nanoseconds on `CLOCK_MONOTONIC`.
///
/// `clock_gettime(CLOCK_MONOTONIC)` cannot fail on Linux with a valid pointer; should it
/// fail anyway, 0 is returned, which makes every estimate look like it comes from the
/// future, and such estimates are reported as stale (never as fresh).
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC is always available.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// Age of a `CLOCK_MONOTONIC` timestamp at `now_ns`, or `None` when the timestamp lies
/// in the future (a clock or daemon fault: its age cannot be judged).
pub fn age_at(timestamp_ns: u64, now_ns: u64) -> Option<Duration> {
    now_ns.checked_sub(timestamp_ns).map(Duration::from_nanos)
}

/// Age of a `CLOCK_MONOTONIC` timestamp now; see [`age_at`].
pub fn age_of(timestamp_ns: u64) -> Option<Duration> {
    age_at(timestamp_ns, monotonic_now_ns())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_now_ns();
        std::thread::sleep(Duration::from_millis(2));
        let b = monotonic_now_ns();
        assert!(a > 0);
        assert!(b - a >= 2_000_000, "clock advanced only {} ns", b - a);
    }

    #[test]
    fn future_timestamps_have_no_age() {
        assert_eq!(age_at(10, 5), None);
        assert_eq!(age_at(5, 10), Some(Duration::from_nanos(5)));
        assert_eq!(age_at(7, 7), Some(Duration::ZERO));
    }
}
