//! Scenario files: parsing, errors that name the key, the built-ins, determinism and
//! the recording `simulate` makes.

use pmtemp_sim::{AUX_NAMES, Scenario, ScenarioError, Simulator, simulate};
use std::path::Path;

const MINIMAL: &str = "[[steps]]\nspeed_rpm = 1800\nhold_s = 0.1\n";

fn err(text: &str) -> ScenarioError {
    Scenario::from_toml_str(text).expect_err("should not parse")
}

#[test]
fn a_minimal_scenario_is_the_default_motor() {
    let s = Scenario::from_toml_str(MINIMAL).unwrap();
    assert_eq!(s.motor, pmtemp_sim::MotorConfig::default());
    assert_eq!(s.sample_rate_hz(), 10_000.0);
    assert!((s.duration_s() - 0.1).abs() < 1e-12);
    assert_eq!(Simulator::new(&s).unwrap().len(), 1000);
}

#[test]
fn unknown_keys_are_named_with_their_table_and_line() {
    let e = err(&format!("[motor]\npole_pairs = 4\nld_hh = 1e-4\n{MINIMAL}"));
    let msg = e.to_string();
    assert_eq!(e.key(), Some("motor.ld_hh"), "{msg}");
    assert!(msg.contains("line 3") && msg.contains("ld_hh"), "{msg}");

    let e = err(&format!("sample_rate = 1000\n{MINIMAL}"));
    assert_eq!(e.key(), Some("sample_rate"), "{e}");

    let e = err(&format!(
        "{MINIMAL}[[steps]]\nspeed_rpm = 1\nhold_s = 1\nhols_s = 2\n"
    ));
    assert_eq!(e.key(), Some("steps[1].hols_s"), "{e}");
    assert!(e.to_string().contains("line 7"), "{e}");

    // Inside a signal table.
    let e = err(&format!(
        "[inverter]\nvdc_v = {{ value = 300, amplitude = 5 }}\n{MINIMAL}"
    ));
    assert!(e.key().unwrap().starts_with("inverter.vdc_v"), "{e}");
    assert!(e.to_string().contains("amplitude"), "{e}");
}

#[test]
fn wrong_types_and_syntax_errors_name_the_key() {
    let e = err(&format!("[inverter]\ndead_time_s = \"1us\"\n{MINIMAL}"));
    assert_eq!(e.key(), Some("inverter.dead_time_s"), "{e}");
    assert!(e.to_string().contains("line 2"), "{e}");

    let e = err("[[steps]]\nspeed_rpm = [1200, \"fast\"]\nhold_s = 1\n");
    assert_eq!(e.key(), Some("steps[0].speed_rpm"), "{e}");

    let e = err("[[steps]]\nspeed_rpm = 1200\n");
    assert_eq!(e.key(), Some("steps[0]"), "{e}");
    assert!(
        e.to_string().contains("hold_s"),
        "missing field is named: {e}"
    );

    let e = err("[thermal]\ntime_scale = = 2\n");
    assert!(e.to_string().contains("line 2"), "{e}");
}

#[test]
fn out_of_range_values_name_the_key() {
    let cases = [
        ("sample_rate_hz = 0\n", "sample_rate_hz"),
        ("[motor]\nld_h = -1e-4\n", "motor.ld_h"),
        ("[motor]\npole_pairs = 0\n", "motor.pole_pairs"),
        ("[motor]\nlq_saturation = 1.5\n", "motor.lq_saturation"),
        ("[control]\ncurrent_tau_s = 0\n", "control.current_tau_s"),
        ("[thermal]\ntime_scale = 1e6\n", "thermal.time_scale"),
        (
            "[thermal]\nmagnet_c = { points = [[0, 20], [0, 30]] }\n",
            "thermal.magnet_c.points[1]",
        ),
        (
            "[inverter]\nvdc_v = { sine_amplitude = 5 }\n",
            "inverter.vdc_v.sine_period_s",
        ),
        (
            "[sensors]\ncurrent_noise_a = -1\n",
            "sensors.current_noise_a",
        ),
        ("[effects]\nsensor_noise = -1\n", "effects.sensor_noise"),
    ];
    for (prefix, key) in cases {
        let e = err(&format!("{prefix}{MINIMAL}"));
        assert_eq!(e.key(), Some(key), "{prefix}: {e}");
        assert!(e.to_string().contains(key), "{e}");
    }
    let e = err("[[steps]]\nspeed_rpm = 100\nhold_s = -1\n");
    assert_eq!(e.key(), Some("steps[0].hold_s"), "{e}");
    let e = err("[[steps]]\nspeed_rpm = []\nhold_s = 1\n");
    assert_eq!(e.key(), Some("steps[0].speed_rpm"), "{e}");
    let e = err("seed = 3\n");
    assert_eq!(e.key(), Some("steps"), "{e}");
}

#[test]
fn base_inherits_a_builtin_and_overrides_merge() {
    let s = Scenario::from_toml_str(
        "base = \"grid-30\"\nname = \"mine\"\nseed = 99\n[effects]\nvdc_dead_time = 0\n[inverter.vdc_v]\nsine_amplitude = 10\nsine_period_s = 2\n",
    )
    .unwrap();
    let grid = Scenario::builtin("grid-30").unwrap();
    assert_eq!(s.name, "mine");
    assert_eq!(s.seed, 99);
    assert_eq!(s.steps, grid.steps);
    assert_eq!(s.effects.vdc_dead_time, 0.0);
    assert_eq!(s.effects.ra_winding, grid.effects.ra_winding);
    // The signal table merged key by key: the base's level stays.
    assert_eq!(s.inverter.vdc_v.value, grid.inverter.vdc_v.value);
    assert_eq!(s.inverter.vdc_v.sine_amplitude, 10.0);

    let e = err("base = \"nope\"\n");
    assert!(matches!(e, ScenarioError::UnknownBase { .. }));
    assert!(
        e.to_string().contains("grid-30"),
        "lists the built-ins: {e}"
    );

    let e = err("base = \"grid-30\"\n[motor]\nflux = 1\n");
    assert_eq!(e.key(), Some("motor.flux"), "{e}");

    let o = grid
        .with_overrides("effects.ra_winding = 0.5\nseed = 7")
        .unwrap();
    assert_eq!((o.effects.ra_winding, o.seed), (0.5, 7));
    let e = grid.with_overrides("effects.ra_windin = 0.5").unwrap_err();
    assert_eq!(e.key(), Some("effects.ra_windin"), "{e}");
    let e = grid
        .with_overrides("[[steps]]\nspeed_rpm = 1\nhold_s = -2\n")
        .unwrap_err();
    assert_eq!(e.key(), Some("steps[0].hold_s"), "{e}");
}

#[test]
fn every_builtin_parses_round_trips_and_has_its_file() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    files.sort();
    let mut names: Vec<String> = Scenario::builtin_names()
        .iter()
        .map(|n| n.to_string())
        .collect();
    names.sort();
    assert_eq!(
        files, names,
        "sim/scenarios/*.toml and the built-ins are the same set"
    );
    for name in Scenario::builtin_names() {
        let text = std::fs::read_to_string(dir.join(format!("{name}.toml"))).unwrap();
        let from_file = Scenario::from_toml_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        let builtin = Scenario::builtin(name).unwrap();
        assert_eq!(from_file, builtin, "{name}: file and built-in differ");
        assert_eq!(builtin.name, *name, "the name key matches the file name");
        assert!(
            !builtin.description.is_empty(),
            "{name} says what it is for"
        );
        assert_eq!(
            builtin.with_overrides("").unwrap(),
            builtin,
            "{name} round-trips"
        );
        Simulator::new(&builtin).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    assert!(Scenario::builtin("no-such").is_none());
}

#[test]
fn builtins_hold_steps_long_enough_and_stay_in_range() {
    for name in Scenario::builtin_names() {
        let s = Scenario::builtin(name).unwrap();
        let tau = s.control.current_tau_s;
        for st in s.expand_steps() {
            assert!(
                st.hold_s >= 100.0 * tau,
                "{name}: {st:?} too short to settle"
            );
        }
        // Long recordings are the point of a few scenarios; every other one stays quick.
        let (max_s, max_rows) = match *name {
            "thermal-id" | "second-motor-thermal-id" => (2400.0, 2.5e6),
            "drive-cycle-2k" | "drive-cycle-10k" | "drive-cycle-gaps" | "second-motor-cycle"
            | "standstill" => (180.0, 1.6e6),
            _ => (120.0, 1.0e6),
        };
        assert!(s.duration_s() <= max_s, "{name}: {} s", s.duration_s());
        let rows = s.duration_s() * s.sample_rate_hz();
        assert!(rows <= max_rows, "{name}: {rows} rows");
    }
    // Stage 1 really is at zero current over a temperature sweep.
    let b = Scenario::builtin("backemf").unwrap();
    assert!(
        b.expand_steps()
            .iter()
            .all(|s| s.id_a == 0.0 && s.iq_a == 0.0)
    );
    // Staircases: the three sign conditions at four speeds.
    let st = Scenario::builtin("staircase-30").unwrap().expand_steps();
    assert!(st.iter().any(|s| s.id_a < 0.0 && s.iq_a == 0.0));
    assert!(st.iter().any(|s| s.id_a == 0.0 && s.iq_a > 0.0));
    assert!(st.iter().any(|s| s.id_a == 0.0 && s.iq_a < 0.0));
    assert!(st.iter().all(|s| s.id_a == 0.0 || s.iq_a == 0.0));
    // Grids include id != 0 and iq != 0.
    let g = Scenario::builtin("grid-70").unwrap().expand_steps();
    assert!(g.iter().filter(|s| s.id_a != 0.0 && s.iq_a != 0.0).count() > 100);
}

#[test]
fn validation_and_demo_temperatures_go_where_their_docs_say() {
    let peak = |name: &str| {
        let sim = Simulator::new(&Scenario::builtin(name).unwrap()).unwrap();
        let mut first = None;
        let mut max = f64::NEG_INFINITY;
        let mut t_past_110 = None;
        for x in sim {
            first.get_or_insert(x.truth.t_magnet_c);
            max = max.max(x.truth.t_magnet_c);
            if x.truth.t_magnet_c > 110.0 && t_past_110.is_none() {
                t_past_110 = Some(x.t_s);
            }
        }
        (first.unwrap(), max, t_past_110)
    };
    let (start, max, _) = peak("validate-varying");
    assert!(
        (start - 30.0).abs() < 1.0 && (80.0..100.0).contains(&max),
        "{start} -> {max}"
    );
    let (start, _, past) = peak("demo-heatup");
    eprintln!("demo-heatup passes 110 degC at {past:?} s");
    assert!((start - 85.0).abs() < 1.0);
    assert!(
        past.is_some_and(|t| (25.0..44.0).contains(&t)),
        "demo passes 110 degC in time, not at once: {past:?}"
    );
}

#[test]
fn same_seed_same_data_other_seed_other_noise_same_truth() {
    let s = Scenario::builtin("staircase-30").unwrap();
    let a: Vec<_> = Simulator::new(&s).unwrap().take(20_000).collect();
    let b: Vec<_> = Simulator::new(&s).unwrap().take(20_000).collect();
    assert_eq!(a, b);
    let s2 = s.with_overrides("seed = 1234").unwrap();
    let c: Vec<_> = Simulator::new(&s2).unwrap().take(20_000).collect();
    assert_ne!(a[100].sample.iq_a, c[100].sample.iq_a);
    // The scripted magnet temperature wanders by seed; the currents do not.
    assert!(a.iter().zip(&c).all(|(x, y)| x.truth.iq_a == y.truth.iq_a));
}

#[test]
fn shuffled_steps_depend_on_the_seed_only() {
    let s = Scenario::builtin("validate-varying").unwrap();
    let a = s.expand_steps();
    assert_eq!(a, s.expand_steps());
    let b = s.with_overrides("seed = 5").unwrap().expand_steps();
    assert_ne!(a, b);
    let key = |v: &[pmtemp_sim::Step]| {
        let mut k: Vec<(i64, i64, i64)> = v
            .iter()
            .map(|s| (s.speed_rpm as i64, s.id_a as i64, s.iq_a as i64))
            .collect();
        k.sort();
        k
    };
    assert_eq!(key(&a), key(&b), "same set of operating points");
}

#[test]
fn simulate_fills_every_channel_and_the_metadata() {
    let s = Scenario::from_toml_str(
        "name = \"tiny\"\nseed = 5\nsample_rate_hz = 2000\n[effects]\nra_winding = 0\n[[steps]]\nspeed_rpm = [1200, 2400]\niq_a = 50\nhold_s = 0.2\nspeed_ramp_s = 0.1\n",
    )
    .unwrap();
    let r = simulate(&s).unwrap();
    assert_eq!(r.len(), 1000);
    r.check_lengths().unwrap();
    for name in [
        "id_ref_a",
        "iq_ref_a",
        "theta_e_rad",
        "vdc_v",
        "t_magnet_c",
        "t_winding_c",
        "t_coolant_c",
    ] {
        assert!(r.channel(name).is_some(), "{name}");
    }
    for name in AUX_NAMES {
        assert_eq!(r.channel(name).unwrap().len(), 1000, "{name}");
    }
    assert_eq!(r.metadata("scenario"), Some("tiny"));
    assert_eq!(r.metadata("seed"), Some("5"));
    assert_eq!(r.metadata("pole_pairs"), Some("4"));
    assert_eq!(r.metadata("sample_rate_hz"), Some("2000"));
    let effects = r.metadata("effects").unwrap();
    assert!(
        effects.contains("vdc_dead_time:1") && !effects.contains("ra_winding"),
        "{effects}"
    );
    assert!((r.t_s[1] - r.t_s[0] - 0.0005).abs() < 1e-12);
    let w_last = *r.omega_e_rad_s.last().unwrap();
    assert!((w_last - 2400.0 * 4.0 * std::f64::consts::TAU / 60.0).abs() < 1.0);
}

#[test]
fn validate_wide_is_validate_varying_at_four_speeds() {
    let wide = Scenario::builtin("validate-wide").unwrap();
    let varying = Scenario::builtin("validate-varying").unwrap();
    let speeds = |s: &Scenario| {
        let mut v: Vec<u64> = s
            .expand_steps()
            .iter()
            .map(|st| st.speed_rpm.round() as u64)
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    assert_eq!(speeds(&wide), vec![1200, 2400, 3000, 3600]);
    assert_eq!(speeds(&varying), vec![1800, 3000]);
    // Same bench, same thermal run: only the steps (and the seed) differ.
    assert_eq!(wide.thermal, varying.thermal);
    assert_eq!(wide.effects, varying.effects);
    assert_eq!(wide.sample_rate_hz(), varying.sample_rate_hz());
    assert_ne!(wide.seed, varying.seed);
}

#[test]
fn rows_streamed_sample_by_sample_are_the_recording() {
    let s = Scenario::from_toml_str(MINIMAL).unwrap();
    let rec = simulate(&s).unwrap();
    let names: Vec<String> = rec.channels().iter().map(|(n, _)| n.to_string()).collect();
    assert_eq!(pmtemp_sim::channel_names(), names);
    assert_eq!(names.len(), pmtemp_sim::ROW_LEN);
    assert_eq!(
        pmtemp_sim::recording_metadata(&s, s.duration_s()),
        rec.metadata
    );
    let mut rows = 0;
    for (i, x) in Simulator::new(&s).unwrap().enumerate() {
        let row = pmtemp_sim::sample_row(&x);
        for (c, (name, values)) in rec.channels().iter().enumerate() {
            assert_eq!(row[c].to_bits(), values[i].to_bits(), "row {i}, {name}");
        }
        rows += 1;
    }
    assert_eq!(rows, rec.len());
}

#[test]
fn spans_parse_as_number_list_or_range_and_errors_name_the_key() {
    use pmtemp_sim::Span;
    let s = Scenario::from_toml_str(
        "[[steps]]\nspeed_rpm = 1000\niq_a = [0, 10, 20]\nhold_s = { min = 0.2, max = 0.4 }\nramp_s = [0, 0.1]\n",
    )
    .unwrap();
    assert_eq!(s.steps[0].hold_s, Span::Range { min: 0.2, max: 0.4 });
    assert_eq!(s.steps[0].ramp_s, Span::Choice(vec![0.0, 0.1]));
    assert_eq!(s.with_overrides("").unwrap(), s, "spans round-trip");
    let steps = s.expand_steps();
    assert!(steps.iter().all(|st| (0.2..=0.4).contains(&st.hold_s)));
    assert!(
        steps[1..]
            .iter()
            .all(|st| st.transition_s == 0.0 || st.transition_s == 0.1)
    );

    let cases = [
        ("hold_s = { min = 0.5, max = 0.2 }", "steps[0].hold_s.max"),
        ("hold_s = { min = -1, max = 0.2 }", "steps[0].hold_s.min"),
        ("hold_s = []", "steps[0].hold_s"),
        ("hold_s = 1\nramp_s = [0, -0.1]", "steps[0].ramp_s[1]"),
        ("hold_s = 1\nduration_s = 0", "steps[0].duration_s"),
        (
            "hold_s = 1\nduration_s = 5\nrepeat = 2",
            "steps[0].duration_s",
        ),
        ("hold_s = [0, 1]\nduration_s = 5", "steps[0].hold_s"),
    ];
    for (text, key) in cases {
        let e = err(&format!("[[steps]]\nspeed_rpm = 100\n{text}\n"));
        assert_eq!(e.key(), Some(key), "{text}: {e}");
    }
    let e = err("[[steps]]\nspeed_rpm = 100\nhold_s = { min = 1, longest = 2 }\n");
    assert!(e.key().unwrap().starts_with("steps[0].hold_s"), "{e}");
    assert!(e.to_string().contains("longest"), "{e}");
}

#[test]
fn random_blocks_fill_their_duration_with_seeded_draws() {
    let text = "seed = 4\n[[steps]]\nduration_s = 3\nhold_s = 1\nspeed_rpm = 1200\n\
                [[steps]]\nduration_s = 40\nspeed_rpm = [1000, 2000]\nid_a = [0, -30]\n\
                iq_a = [-50, 0, 50, 100]\nhold_s = { min = 0.1, max = 2 }\n\
                ramp_s = [0, 0.5]\nspeed_ramp_s = 0.8\n";
    let s = Scenario::from_toml_str(text).unwrap();
    assert!((s.duration_s() - 43.0).abs() < 1e-9, "{}", s.duration_s());
    let steps = s.expand_steps();
    let block: Vec<_> = steps.iter().skip(3).collect();
    assert_eq!(
        steps.len() - block.len(),
        3,
        "the fixed block: three 1 s holds"
    );
    assert!(block.len() > 20, "{} steps drawn", block.len());
    assert!(block.iter().all(|st| st.hold_s >= 0.1 - 1e-12));
    // The remainder lengthens the last step, by less than the shortest hold.
    assert!(block[..block.len() - 1].iter().all(|st| st.hold_s <= 2.0));
    assert!(block.last().unwrap().hold_s < 2.1);
    let speeds: std::collections::BTreeSet<i64> =
        block.iter().map(|st| st.speed_rpm as i64).collect();
    assert_eq!(speeds, [1000, 2000].into());
    // Steps and ramps both occur; a speed change takes at least speed_ramp_s.
    assert!(block.iter().any(|st| st.transition_s == 0.0));
    assert!(block.iter().any(|st| st.transition_s == 0.5));
    for w in steps.windows(2) {
        if w[0].speed_rpm != w[1].speed_rpm {
            assert!(w[1].transition_s >= 0.8, "{:?}", w[1]);
        }
    }
    assert_eq!(steps, s.expand_steps(), "reproducible");
    let other = s.with_overrides("seed = 5").unwrap();
    assert_ne!(steps, other.expand_steps(), "another seed, other draws");
    assert!((other.duration_s() - 43.0).abs() < 1e-9);
}

#[test]
fn a_speed_profile_drives_the_speed_and_steps_may_not_give_one() {
    let s = Scenario::from_toml_str(
        "sample_rate_hz = 1000\nspeed_profile_rpm = { points = [[0, 0], [1, 0], [3, 1200], [6, 1200]] }\n\
         [[steps]]\niq_a = [0, 50]\nhold_s = 3\n",
    )
    .unwrap();
    let xs: Vec<_> = Simulator::new(&s).unwrap().collect();
    assert_eq!(xs.len(), 6000);
    let at = |t: f64| xs[(t * 1000.0) as usize].truth;
    assert_eq!(at(0.5).speed_rpm, 0.0);
    assert!((at(2.0).speed_rpm - 600.0).abs() < 1e-6);
    assert!((at(4.0).speed_rpm - 1200.0).abs() < 1e-6);
    // Accelerating is not settled even within a current hold; cruising is.
    assert!(at(0.5).settled && !at(2.0).settled && at(4.0).settled);
    assert!(at(3.005).speed_rpm == 1200.0 && !at(3.005).settled);
    assert_eq!((at(2.9).iq_ref_a, at(3.5).iq_ref_a), (0.0, 50.0));

    let e = err("speed_profile_rpm = 100\n[[steps]]\nspeed_rpm = 100\nhold_s = 1\n");
    assert_eq!(e.key(), Some("steps[0].speed_rpm"), "{e}");
    let e = err("[[steps]]\nhold_s = 1\n");
    assert_eq!(e.key(), Some("steps[0].speed_rpm"), "{e}");
    let e = err("speed_profile_rpm = { points = [[0, 1], [1, 2e5]] }\n[[steps]]\nhold_s = 1\n");
    assert_eq!(e.key(), Some("speed_profile_rpm.points"), "{e}");
}

/// The continuous-operation scenarios: thermal network (nothing scripted),
/// real time, coolant recorded.
const CONTINUOUS: &[&str] = &[
    "thermal-id",
    "drive-cycle-2k",
    "drive-cycle-10k",
    "drive-cycle-gaps",
    "standstill",
    "steps-2k",
    "steps-2k-400ms",
    "second-motor",
    "second-motor-cycle",
];

#[test]
fn continuous_scenarios_run_in_real_time_on_the_thermal_network() {
    for name in CONTINUOUS {
        let s = Scenario::builtin(name).unwrap();
        let th = &s.thermal;
        assert_eq!(th.time_scale, 1.0, "{name}");
        assert!(
            th.magnet_c.is_none() && th.winding_c.is_none(),
            "{name}: computed, not scripted"
        );
        let m0 = th.initial_magnet_c.unwrap();
        assert!((40.0..=90.0).contains(&m0), "{name}: magnet starts at {m0}");
    }
    let d2 = Scenario::builtin("drive-cycle-2k").unwrap();
    let d10 = Scenario::builtin("drive-cycle-10k").unwrap();
    assert_eq!(
        (d2.sample_rate_hz(), d10.sample_rate_hz()),
        (2000.0, 10_000.0)
    );
    assert_eq!(d2.expand_steps().len(), d10.expand_steps().len());
    assert!(
        d2.expand_steps()
            .iter()
            .zip(d10.expand_steps())
            .all(|(a, b)| (a.id_a, a.iq_a, a.hold_s) == (b.id_a, b.iq_a, b.hold_s)),
        "same cycle at both rates"
    );
    assert_eq!(d2.speed_profile_rpm, d10.speed_profile_rpm);
    assert!(
        (120.0..=180.0).contains(&d2.duration_s()),
        "{}",
        d2.duration_s()
    );
    let holds: Vec<f64> = d2.expand_steps().iter().map(|s| s.hold_s).collect();
    assert!(holds.iter().all(|h| (0.1..=2.5).contains(h)), "{holds:?}");
    assert!(
        d2.expand_steps()
            .iter()
            .filter(|s| s.transition_s > 0.0)
            .count()
            > 20
    );
    assert!(
        d2.expand_steps()
            .iter()
            .filter(|s| s.transition_s == 0.0)
            .count()
            > 20
    );

    let base = Scenario::builtin("second-motor").unwrap();
    assert_ne!(base.motor, pmtemp_sim::MotorConfig::default());
    for cal in [
        "backemf",
        "staircase-30",
        "staircase-70",
        "grid-30",
        "grid-70",
        "heat-run",
        "thermal-id",
    ] {
        let s = Scenario::builtin(&format!("second-motor-{cal}")).unwrap();
        let orig = Scenario::builtin(cal).unwrap();
        assert_eq!(s.motor, base.motor, "{cal}: the same second motor");
        assert_eq!(s.steps, orig.steps, "{cal}: the same steps");
        assert_eq!(s.thermal, orig.thermal, "{cal}: the same temperatures");
    }
    let cycle = Scenario::builtin("second-motor-cycle").unwrap();
    assert_eq!(
        cycle.motor, base.motor,
        "second-motor-cycle: the same motor"
    );
    assert_eq!(cycle.speed_profile_rpm, d2.speed_profile_rpm);
}

#[test]
fn recording_gaps_drop_samples_while_the_plant_runs_on() {
    let gapped = Scenario::builtin("drive-cycle-gaps").unwrap();
    let rate_hz = gapped.sample_rate_hz();
    let lost_s: f64 = gapped.recording_gaps_s.iter().map(|g| g[1]).sum();
    let sim = Simulator::new(&gapped).unwrap();
    assert_eq!(
        sim.len(),
        gapped.sample_count() - (lost_s * rate_hz).round() as u64
    );
    // The same plant without the gaps: every sample written is the same sample.
    let whole = Scenario {
        recording_gaps_s: Vec::new(),
        ..gapped.clone()
    };
    let mut whole = Simulator::new(&whole).unwrap().peekable();
    let mut written = 0u64;
    for x in sim {
        assert!(
            !gapped
                .recording_gaps_s
                .iter()
                .any(|&[a, l]| x.t_s >= a && x.t_s < a + l),
            "sample at {} s lies in a gap",
            x.t_s
        );
        let y = loop {
            let y = whole.next().expect("the whole run is longer");
            if y.t_s == x.t_s {
                break y;
            }
        };
        assert_eq!(x.truth.t_magnet_c, y.truth.t_magnet_c, "at {} s", x.t_s);
        written += 1;
    }
    assert_eq!(
        written as f64,
        gapped.sample_count() as f64 - lost_s * rate_hz
    );
    let overlapping = Scenario {
        recording_gaps_s: vec![[1.0, 2.0], [2.5, 1.0]],
        ..gapped.clone()
    };
    let e = overlapping.validate().unwrap_err();
    assert_eq!(e.key(), Some("recording_gaps_s[1]"), "{e}");
    let empty = Scenario {
        recording_gaps_s: vec![[1.0, 0.0]],
        ..gapped
    };
    assert_eq!(
        empty.validate().unwrap_err().key(),
        Some("recording_gaps_s[0]")
    );
}

#[test]
fn drive_cycle_and_standstill_do_what_their_docs_say() {
    let run = |name: &str| Simulator::new(&Scenario::builtin(name).unwrap()).unwrap();
    // Drive cycle: standstill, both directions of acceleration, regeneration; the
    // magnet heats from its losses.
    let (mut standstill_s, mut regen_s, mut max_rpm) = (0.0, 0.0, 0.0f64);
    let (mut first, mut last) = (None, 0.0);
    let mut accel = [false; 2];
    let mut prev_rpm = 0.0;
    for x in run("drive-cycle-2k") {
        let t = x.truth;
        let dt = 1.0 / 2000.0;
        if t.speed_rpm == 0.0 {
            standstill_s += dt;
        }
        if t.iq_ref_a < -50.0 && t.speed_rpm > 100.0 {
            regen_s += dt;
        }
        let dn = t.speed_rpm - prev_rpm;
        accel[usize::from(dn < 0.0)] |= dn.abs() > 0.05;
        prev_rpm = t.speed_rpm;
        max_rpm = max_rpm.max(t.speed_rpm);
        first.get_or_insert(t.t_magnet_c);
        last = t.t_magnet_c;
    }
    assert!(standstill_s > 15.0, "{standstill_s} s at standstill");
    assert!(regen_s > 10.0, "{regen_s} s regenerating");
    assert!(accel == [true, true] && max_rpm > 3000.0);
    let first = first.unwrap();
    eprintln!("drive-cycle-2k magnet {first:.1} -> {last:.1} degC");
    assert!(last > first + 1.0 && last < 90.0, "{first} -> {last}");

    // Standstill: 60 s at zero speed holding 150 A, a low-speed section at 100..300.
    let (mut zero_holding_s, mut low_s, mut moving_s) = (0.0, 0.0, 0.0);
    for x in run("standstill") {
        let t = x.truth;
        let dt = 1.0 / 2000.0;
        if t.speed_rpm == 0.0 && (t.iq_ref_a - 150.0).abs() < 1e-9 {
            zero_holding_s += dt;
        }
        if (100.0..=300.0).contains(&t.speed_rpm) {
            low_s += dt;
        }
        if (1200.0..=1800.0).contains(&t.speed_rpm) {
            moving_s += dt;
        }
    }
    assert!((59.0..=60.5).contains(&zero_holding_s), "{zero_holding_s}");
    assert!(low_s > 18.0, "{low_s}");
    assert!(moving_s > 38.0, "{moving_s}");
}

#[test]
fn thermal_id_moves_the_magnet_over_tens_of_kelvin() {
    let s = Scenario::builtin("thermal-id").unwrap();
    assert!((s.duration_s() - 2400.0).abs() < 1e-6);
    let holds: Vec<f64> = s.expand_steps().iter().map(|st| st.hold_s).collect();
    assert!(
        holds.iter().all(|h| (20.0..=140.0).contains(h)),
        "{holds:?}"
    );
    let steps = s.expand_steps();
    assert!(steps.iter().any(|st| st.speed_rpm == 0.0));
    assert!(steps.iter().any(|st| st.id_a < 0.0));
    assert!(steps.iter().any(|st| st.iq_a < 0.0) && steps.iter().any(|st| st.iq_a > 0.0));
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut c_first, mut c_last) = (None, 0.0);
    for x in Simulator::new(&s).unwrap().step_by(100) {
        lo = lo.min(x.truth.t_magnet_c);
        hi = hi.max(x.truth.t_magnet_c);
        c_first.get_or_insert(x.truth.t_coolant_c);
        c_last = x.truth.t_coolant_c;
    }
    eprintln!("thermal-id magnet {lo:.1}..{hi:.1} degC, coolant {c_first:?} -> {c_last:.1}");
    assert!(hi - lo > 20.0, "{lo}..{hi}");
    assert!(lo > 35.0 && hi < 95.0, "{lo}..{hi}");
    assert!(c_last - c_first.unwrap() > 15.0);
}
