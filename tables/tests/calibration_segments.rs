//! Steady-segment detection: holds found and trimmed, gaps and bad rows split runs,
//! long holds resolved, streaming in chunks identical to one pass.

use pmtemp_tables::calibration::segments::{
    DiscardReason, SegmentDetector, SteadyOptions, detect_segments,
};
use pmtemp_tables::recording::{AuxChannel, Recording};

/// Holds of (id, iq, rpm, seconds) at `rate_hz`; currents follow their reference with a
/// 5 ms lag; an auxiliary channel carries 10 × the row's hold index.
fn holds(spec: &[(f64, f64, f64, f64)], rate_hz: f64) -> Recording {
    let mut r = Recording::default();
    let (mut id, mut iq) = (spec[0].0, spec[0].1);
    let mut t = 0.0;
    let mut aux = Vec::new();
    let mut mag = Vec::new();
    for (k, &(d, q, rpm, secs)) in spec.iter().enumerate() {
        for _ in 0..(secs * rate_hz).round() as usize {
            let a = (1.0 / rate_hz / 5e-3).min(1.0);
            id += (d - id) * a;
            iq += (q - iq) * a;
            r.t_s.push(t);
            r.id_a.push(id);
            r.iq_a.push(iq);
            r.vd_ref_v.push(1.0);
            r.vq_ref_v.push(50.0 + 0.1 * q);
            r.omega_e_rad_s
                .push(rpm * 4.0 * std::f64::consts::TAU / 60.0);
            aux.push(10.0 * k as f64);
            mag.push(30.0 + t);
            t += 1.0 / rate_hz;
        }
    }
    r.aux.push(AuxChannel {
        name: "hold".into(),
        values: aux,
    });
    r.t_magnet_c = Some(mag);
    r
}

fn mean(
    report: &pmtemp_tables::calibration::segments::SegmentReport,
    seg: usize,
    name: &str,
) -> f64 {
    report.segments[seg].means[report.channel_index(name).unwrap()]
}

#[test]
fn holds_are_found_trimmed_and_averaged() {
    let spec = [
        (0.0, 50.0, 1800.0, 0.5),
        (0.0, 100.0, 1800.0, 0.5),
        (-50.0, 100.0, 1800.0, 0.5),
    ];
    let r = holds(&spec, 2000.0);
    let rep = detect_segments(&r, SteadyOptions::default(), 4);
    assert_eq!(rep.segments.len(), 3, "{:?}", rep.discarded);
    for (k, &(d, q, _, _)) in spec.iter().enumerate() {
        assert!((mean(&rep, k, "id_a") - d).abs() < 1e-6);
        assert!(
            (mean(&rep, k, "iq_a") - q).abs() < 1e-6,
            "{}",
            mean(&rep, k, "iq_a")
        );
        // Every channel is averaged, auxiliary ones included.
        assert_eq!(mean(&rep, k, "hold"), 10.0 * k as f64);
        let s = &rep.segments[k];
        // The transient after the step is dropped.
        assert!(s.t_start_s >= 0.5 * k as f64 + 0.1 - 1e-9, "{s:?}");
        assert!(s.t_end_s < 0.5 * (k + 1) as f64);
    }
    let mask = rep.steady_mask();
    assert_eq!(mask.len(), r.len());
    assert_eq!(
        mask.iter().filter(|m| **m).count(),
        rep.segments.iter().map(|s| s.rows()).sum::<usize>()
    );
    assert!(
        !mask[1000] && !mask[1010],
        "rows right after the step at 0.5 s are not steady"
    );
}

#[test]
fn speed_changes_and_short_holds_are_discarded_as_too_short() {
    let spec = [
        (0.0, 50.0, 1200.0, 0.6),
        (0.0, 50.0, 2400.0, 0.05),
        (0.0, 50.0, 1200.0, 0.6),
    ];
    let rep = detect_segments(&holds(&spec, 2000.0), SteadyOptions::default(), 4);
    assert_eq!(rep.segments.len(), 2);
    assert!(
        rep.discard_counts()
            .iter()
            .any(|(r, n)| *r == DiscardReason::TooShort && *n >= 1)
    );
}

#[test]
fn gaps_non_finite_values_and_backward_time_split_runs() {
    let mut r = holds(&[(0.0, 50.0, 1800.0, 1.2)], 1000.0);
    // A gap of 1 s after row 600.
    for t in &mut r.t_s[600..] {
        *t += 1.0;
    }
    let rep = detect_segments(&r, SteadyOptions::default(), 4);
    assert_eq!(rep.segments.len(), 2, "{:?}", rep.segments);
    assert!(rep.segments[0].end_row <= 600 && rep.segments[1].first_row >= 600);

    let mut r = holds(&[(0.0, 50.0, 1800.0, 1.2)], 1000.0);
    r.vq_ref_v[600] = f64::NAN;
    let rep = detect_segments(&r, SteadyOptions::default(), 4);
    assert_eq!(rep.segments.len(), 2);
    assert!(
        rep.discard_counts()
            .contains(&(DiscardReason::NonFinite, 1))
    );
    assert!(
        rep.segments
            .iter()
            .all(|s| s.means.iter().all(|v| v.is_finite()))
    );

    let mut r = holds(&[(0.0, 50.0, 1800.0, 1.2)], 1000.0);
    r.t_s[600] = r.t_s[599];
    let rep = detect_segments(&r, SteadyOptions::default(), 4);
    assert_eq!(rep.segments.len(), 2);
    assert!(
        rep.discard_counts()
            .contains(&(DiscardReason::TimeNotIncreasing, 1))
    );
}

#[test]
fn long_holds_are_cut_so_a_drifting_temperature_is_resolved() {
    let r = holds(&[(0.0, 0.0, 1800.0, 9.0)], 500.0);
    let opts = SteadyOptions {
        max_segment_s: 2.0,
        ..SteadyOptions::default()
    };
    let rep = detect_segments(&r, opts, 4);
    assert_eq!(rep.runs_used, 1);
    assert_eq!(rep.segments.len(), 5);
    let temps: Vec<f64> = (0..5).map(|k| mean(&rep, k, "t_magnet_c")).collect();
    assert!(temps.windows(2).all(|w| w[1] > w[0] + 1.5), "{temps:?}");
    for s in &rep.segments {
        assert!(s.t_magnet_max_c - s.t_magnet_min_c <= 2.0);
    }
}

#[test]
fn streaming_in_chunks_equals_one_pass() {
    let spec = [
        (0.0, 50.0, 1800.0, 0.5),
        (-30.0, 50.0, 1800.0, 0.7),
        (-30.0, 0.0, 2400.0, 0.9),
        (0.0, 0.0, 2400.0, 0.4),
    ];
    let r = holds(&spec, 3000.0);
    let whole = detect_segments(&r, SteadyOptions::default(), 4);
    for chunk in [1usize, 7, 100, 1024, 5000] {
        let mut d = SegmentDetector::new(&r, SteadyOptions::default(), 4);
        let mut start = 0;
        while start < r.len() {
            let end = (start + chunk).min(r.len());
            d.push(&slice(&r, start, end));
            start = end;
        }
        let rep = d.finish();
        assert_eq!(rep.segments.len(), whole.segments.len(), "chunk {chunk}");
        for (a, b) in rep.segments.iter().zip(&whole.segments) {
            assert_eq!(
                (a.first_row, a.end_row),
                (b.first_row, b.end_row),
                "chunk {chunk}"
            );
            for (x, y) in a.means.iter().zip(&b.means) {
                assert!((x - y).abs() <= 1e-9 * (1.0 + y.abs()), "chunk {chunk}");
            }
        }
        assert_eq!(
            rep.discard_counts(),
            whole.discard_counts(),
            "chunk {chunk}"
        );
    }
}

fn slice(r: &Recording, a: usize, b: usize) -> Recording {
    Recording {
        t_s: r.t_s[a..b].to_vec(),
        id_a: r.id_a[a..b].to_vec(),
        iq_a: r.iq_a[a..b].to_vec(),
        vd_ref_v: r.vd_ref_v[a..b].to_vec(),
        vq_ref_v: r.vq_ref_v[a..b].to_vec(),
        omega_e_rad_s: r.omega_e_rad_s[a..b].to_vec(),
        t_magnet_c: r.t_magnet_c.as_ref().map(|v| v[a..b].to_vec()),
        aux: r
            .aux
            .iter()
            .map(|c| AuxChannel {
                name: c.name.clone(),
                values: c.values[a..b].to_vec(),
            })
            .collect(),
        ..Recording::default()
    }
}

#[test]
fn option_errors_name_the_key() {
    let e = SteadyOptions {
        settle_s: -1.0,
        ..SteadyOptions::default()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.key, "settle_s");
    let e = SteadyOptions {
        max_segment_s: 0.05,
        ..SteadyOptions::default()
    }
    .validate()
    .unwrap_err();
    assert_eq!(e.key, "max_segment_s");
    assert!(SteadyOptions::default().validate().is_ok());
}
