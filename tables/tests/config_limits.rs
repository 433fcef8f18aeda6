//! `EstimatorConfig::validate` refuses plausibility limits and range margins that would
//! switch a check off (non-finite, or beyond what a drive can physically reach), for
//! library users as for the daemon, and names the field in the error.

mod common;

use common::one_table_model;
use pmtemp_tables::{ConfigError, Estimator, EstimatorConfig};
use proptest::prelude::*;

fn with(field: &str, value: f64) -> EstimatorConfig {
    let mut c = EstimatorConfig::default();
    let slot = match field {
        "max_abs_current_a" => &mut c.max_abs_current_a,
        "max_abs_voltage_v" => &mut c.max_abs_voltage_v,
        "max_abs_speed_rad_s" => &mut c.max_abs_speed_rad_s,
        "speed_range_margin_rad_s" => &mut c.speed_range_margin_rad_s,
        "current_range_margin_a" => &mut c.current_range_margin_a,
        "min_plausible_temp_c" => &mut c.min_plausible_temp_c,
        "max_plausible_temp_c" => &mut c.max_plausible_temp_c,
        other => panic!("no such limit {other}"),
    };
    *slot = value;
    c
}

fn refused_for(field: &str, value: f64) -> bool {
    match with(field, value).validate() {
        Err(ConfigError::OutOfRange {
            field: f, value: v, ..
        }) => f == field && (v.to_bits() == value.to_bits() || (v.is_nan() && value.is_nan())),
        _ => false,
    }
}

#[test]
fn every_limit_has_a_bound_and_the_defaults_are_within() {
    let fields: Vec<_> = EstimatorConfig::PHYSICAL_LIMITS
        .iter()
        .map(|l| l.field)
        .collect();
    for f in [
        "max_abs_current_a",
        "max_abs_voltage_v",
        "max_abs_speed_rad_s",
        "speed_range_margin_rad_s",
        "current_range_margin_a",
        "min_plausible_temp_c",
        "max_plausible_temp_c",
    ] {
        assert!(fields.contains(&f), "{f} has no physical bound");
    }
    EstimatorConfig::default().validate().unwrap();
}

#[test]
fn table_cases_are_refused_naming_the_field() {
    let cases: &[(&str, f64)] = &[
        ("max_abs_current_a", f64::INFINITY),
        ("max_abs_current_a", f64::NAN),
        ("max_abs_current_a", 1e9),
        ("max_abs_current_a", 0.0),
        ("max_abs_current_a", -600.0),
        ("max_abs_voltage_v", f64::INFINITY),
        ("max_abs_voltage_v", 1e6),
        ("max_abs_speed_rad_s", f64::INFINITY),
        ("max_abs_speed_rad_s", 1e7),
        ("speed_range_margin_rad_s", f64::INFINITY),
        ("speed_range_margin_rad_s", -1.0),
        ("current_range_margin_a", f64::INFINITY),
        ("current_range_margin_a", f64::NAN),
        ("min_plausible_temp_c", f64::NEG_INFINITY),
        ("min_plausible_temp_c", -300.0),
        ("max_plausible_temp_c", f64::INFINITY),
        ("max_plausible_temp_c", 5000.0),
    ];
    for &(field, value) in cases {
        let err = with(field, value).validate().unwrap_err();
        let text = err.to_string();
        assert!(refused_for(field, value), "{field} = {value}: {err:?}");
        assert!(
            text.contains(field) && text.contains("between"),
            "{field} = {value}: {text}"
        );
        // The estimator refuses to be built with it, too.
        assert!(Estimator::new(one_table_model(), with(field, value)).is_err());
    }
}

proptest! {
    #[test]
    fn any_value_outside_the_bounds_is_refused(
        k in 0..EstimatorConfig::PHYSICAL_LIMITS.len(),
        bits in any::<u64>(),
    ) {
        let limit = EstimatorConfig::PHYSICAL_LIMITS[k];
        let value = f64::from_bits(bits);
        let inside = value.is_finite() && (limit.min..=limit.max).contains(&value);
        if inside {
            // May still be refused for another reason (min above max), never as out of
            // its own physical range.
            prop_assert!(!refused_for(limit.field, value));
        } else {
            prop_assert!(refused_for(limit.field, value), "{} = {}", limit.field, value);
        }
    }

    #[test]
    fn values_within_the_bounds_pass_when_consistent(
        k in 0..EstimatorConfig::PHYSICAL_LIMITS.len(),
        t in 0.0f64..=1.0,
    ) {
        let limit = EstimatorConfig::PHYSICAL_LIMITS[k];
        let value = limit.min + t * (limit.max - limit.min);
        let c = with(limit.field, value);
        let consistent = c.max_abs_speed_rad_s > c.min_speed_rad_s
            && c.min_plausible_temp_c < c.max_plausible_temp_c;
        prop_assert_eq!(c.validate().is_ok(), consistent, "{} = {}", limit.field, value);
    }
}
