//! Properties of the trilinear table lookup: exact at the nodes, bounded by the cell's
//! eight corners, Lipschitz-continuous, clamped at the edges with the out-of-range flag.

use pmtemp_tables::{Axis, InverterModel, VoltageErrorTable};
use proptest::prelude::*;

/// Strictly increasing nodes with spacings of at least 0.5.
fn axis_nodes(max_len: usize) -> impl Strategy<Value = Vec<f64>> {
    (
        -500.0f64..500.0,
        prop::collection::vec(0.5f64..200.0, 0..max_len),
    )
        .prop_map(|(start, steps)| {
            let mut nodes = vec![start];
            for s in steps {
                let next = nodes.last().unwrap() + s;
                nodes.push(next);
            }
            nodes
        })
}

fn table_strategy() -> impl Strategy<Value = VoltageErrorTable> {
    (axis_nodes(4), axis_nodes(5), axis_nodes(6)).prop_flat_map(|(s, d, q)| {
        let n = s.len() * d.len() * q.len();
        prop::collection::vec(-10.0f64..10.0, n).prop_map(move |values| {
            VoltageErrorTable::new(
                45.0,
                Axis::new(s.clone()).unwrap(),
                Axis::new(d.clone()).unwrap(),
                Axis::new(q.clone()).unwrap(),
                InverterModel::zero(),
                values,
            )
            .unwrap()
        })
    })
}

/// Relative position in [-0.3, 1.3] of an axis' span (so a part lies outside).
fn coordinate(axis: &Axis, u: f64) -> f64 {
    let span = (axis.last() - axis.first()).max(1.0);
    axis.first() + u * span
}

/// Lower and upper corner indices of the cell holding `x` (clamped), independently
/// of the implementation.
fn cell(axis: &Axis, x: f64) -> (usize, usize) {
    let nodes = axis.nodes();
    let n = nodes.len();
    if n == 1 || x <= nodes[0] {
        return (0, 0);
    }
    if x >= nodes[n - 1] {
        return (n - 1, n - 1);
    }
    let lower = (0..n - 1).rev().find(|&i| nodes[i] <= x).unwrap();
    (lower, lower + 1)
}

fn clamp_to(axis: &Axis, x: f64) -> f64 {
    x.clamp(axis.first(), axis.last())
}

fn value_range(t: &VoltageErrorTable) -> f64 {
    let max = t.residual_v.iter().cloned().fold(f64::MIN, f64::max);
    let min = t.residual_v.iter().cloned().fold(f64::MAX, f64::min);
    max - min
}

fn min_spacing(a: &Axis) -> f64 {
    a.nodes()
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn exact_at_every_node(t in table_strategy()) {
        for (is, &w) in t.speed_axis_rad_s.nodes().iter().enumerate() {
            for (id, &d) in t.id_axis_a.nodes().iter().enumerate() {
                for (iq, &q) in t.iq_axis_a.nodes().iter().enumerate() {
                    let look = t.lookup(w, d, q);
                    prop_assert_eq!(look.dvq_v, t.residual_v[t.index(is, id, iq)]);
                    prop_assert!(!look.out_of_range);
                }
            }
        }
    }

    #[test]
    fn bounded_by_the_eight_corners(t in table_strategy(), u in (-0.3f64..1.3, -0.3f64..1.3, -0.3f64..1.3)) {
        let (w, d, q) = (coordinate(&t.speed_axis_rad_s, u.0), coordinate(&t.id_axis_a, u.1), coordinate(&t.iq_axis_a, u.2));
        let (s0, s1) = cell(&t.speed_axis_rad_s, w);
        let (d0, d1) = cell(&t.id_axis_a, d);
        let (q0, q1) = cell(&t.iq_axis_a, q);
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for is in [s0, s1] {
            for id in [d0, d1] {
                for iq in [q0, q1] {
                    let v = t.residual_v[t.index(is, id, iq)];
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
        }
        let v = t.lookup(w, d, q).dvq_v;
        prop_assert!(v >= lo - 1e-12 && v <= hi + 1e-12, "{v} not in [{lo}, {hi}]");
    }

    #[test]
    fn continuous(
        t in table_strategy(),
        u in (-0.3f64..1.3, -0.3f64..1.3, -0.3f64..1.3),
        delta in (-1e-3f64..1e-3, -1e-3f64..1e-3, -1e-3f64..1e-3),
    ) {
        let (w, d, q) = (coordinate(&t.speed_axis_rad_s, u.0), coordinate(&t.id_axis_a, u.1), coordinate(&t.iq_axis_a, u.2));
        let a = t.lookup(w, d, q).dvq_v;
        let b = t.lookup(w + delta.0, d + delta.1, q + delta.2).dvq_v;
        // Each partial derivative of a trilinear cell is bounded by the value range
        // over the smallest node spacing of its axis.
        let range = value_range(&t);
        let bound = range * (delta.0.abs() / min_spacing(&t.speed_axis_rad_s)
            + delta.1.abs() / min_spacing(&t.id_axis_a)
            + delta.2.abs() / min_spacing(&t.iq_axis_a));
        let bound = if bound.is_nan() { 0.0 } else { bound };
        prop_assert!((a - b).abs() <= bound + 1e-12, "|{a} - {b}| > {bound}");
    }

    #[test]
    fn clamped_outside_with_flag(t in table_strategy(), u in (-2.0f64..3.0, -2.0f64..3.0, -2.0f64..3.0)) {
        let (w, d, q) = (coordinate(&t.speed_axis_rad_s, u.0), coordinate(&t.id_axis_a, u.1), coordinate(&t.iq_axis_a, u.2));
        let look = t.lookup(w, d, q);
        let (cw, cd, cq) = (clamp_to(&t.speed_axis_rad_s, w), clamp_to(&t.id_axis_a, d), clamp_to(&t.iq_axis_a, q));
        let inside = t.lookup(cw, cd, cq);
        prop_assert_eq!(look.dvq_v, inside.dvq_v);
        prop_assert!(!inside.out_of_range);
        // A one-node axis carries no range: it is never out of range.
        let out = |a: &Axis, x: f64, c: f64| a.len() > 1 && x != c;
        let expected = out(&t.speed_axis_rad_s, w, cw) || out(&t.id_axis_a, d, cd) || out(&t.iq_axis_a, q, cq);
        prop_assert_eq!(look.out_of_range, expected);
        let speed_excess = if t.speed_axis_rad_s.len() > 1 { (w - cw).abs() } else { 0.0 };
        prop_assert_eq!(look.speed_excess_rad_s, speed_excess);
    }

    #[test]
    fn never_panics_on_any_coordinate(t in table_strategy(), w in any::<f64>(), d in any::<f64>(), q in any::<f64>()) {
        let look = t.lookup(w, d, q);
        if w.is_finite() && d.is_finite() && q.is_finite() {
            prop_assert!(look.dvq_v.is_finite());
        }
    }
}

#[test]
fn inverter_part_is_added_at_the_query_point() {
    let axis = |v: Vec<f64>| Axis::new(v).unwrap();
    let inverter = InverterModel {
        v_sat_v: 4.0,
        i_knee_a: 5.0,
        r_device_ohm: 1e-3,
    };
    let t = VoltageErrorTable::new(
        30.0,
        axis(vec![500.0, 1000.0]),
        axis(vec![-100.0, 0.0]),
        axis(vec![-50.0, 50.0]),
        inverter,
        vec![0.5; 8],
    )
    .unwrap();
    for (d, q) in [(-50.0, 2.0), (0.0, -1.0), (-300.0, 400.0)] {
        let look = t.lookup(700.0, d, q);
        assert!((look.dvq_v - (0.5 + inverter.dvq_v(d, q))).abs() < 1e-12);
    }
}
