//! The README states defaults of the daemon's configuration in prose (`` `settle_time_s`,
//! 1 s by default ``, `` (`max_abs_current_a` 600 A ``); `service/assets/pmtemp.toml`
//! lists every key with its default. This test reads both and fails on any README
//! statement whose number differs from the file's (the README once said `settle_time_s`
//! 3 s while the code said 1 s). That `pmtemp.toml` itself parses is checked by the
//! daemon's `shipped_example_config_is_valid`, that its values are the built-in defaults
//! by `shipped_example_config_states_the_built_in_defaults` (`service/src/daemon/config.rs`).

use std::path::PathBuf;

/// `key → numeric default` of every `key = number` line of pmtemp.toml (comments and
/// inline tables skipped; the file has one value per line).
fn toml_defaults(text: &str) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('#') || line.starts_with('[') {
            continue;
        }
        let Some((key, value)) = line.split_once('=') else {
            continue;
        };
        let value = value.split('#').next().unwrap().trim();
        if let Ok(v) = value.parse::<f64>() {
            out.push((key.trim().to_string(), v));
        }
    }
    out
}

/// The number (and its unit word) a README statement gives right after `` `key` ``:
/// `` `key` 600 A``, `` `key`, 1 s by default``, `` `key` = 1.0``, `` `key` (100 ms)``.
/// `None` when the text goes on otherwise (`` `key` above 1000 `` is not a default).
fn stated_value(after: &str) -> Option<(f64, String)> {
    let rest = after
        .trim_start_matches([',', ' ', '='])
        .trim_start_matches(['(', ' ']);
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-'))
        .unwrap_or(rest.len());
    let number: f64 = rest[..end].parse().ok()?;
    let unit = rest[end..]
        .trim_start()
        .split(|c: char| c.is_whitespace() || c == ',' || c == ')' || c == ';')
        .next()
        .unwrap_or("")
        .to_string();
    Some((number, unit))
}

/// The README's number converted to the key's unit (its suffix), when the unit words
/// differ (`staleness_timeout_ms` … 0.05 s).
fn in_key_unit(key: &str, number: f64, unit: &str) -> f64 {
    match (key.rsplit('_').next(), unit) {
        (Some("ms"), "s") => number * 1000.0,
        (Some("s"), "ms") => number / 1000.0,
        _ => number,
    }
}

#[test]
fn readme_defaults_agree_with_pmtemp_toml() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let toml = std::fs::read_to_string(root.join("service/assets/pmtemp.toml")).unwrap();
    let defaults = toml_defaults(&toml);
    assert!(
        defaults
            .iter()
            .any(|(k, v)| k == "settle_time_s" && *v == 1.0),
        "pmtemp.toml parse: {defaults:?}"
    );
    let mut checked = 0;
    let mut wrong = Vec::new();
    for doc in ["README.md", "client/README.md", "deploy/INSTALL.md"] {
        let Ok(text) = std::fs::read_to_string(root.join(doc)) else {
            continue;
        };
        for (key, default) in &defaults {
            let needle = format!("`{key}`");
            for (at, _) in text.match_indices(&needle) {
                let after = &text[at + needle.len()..];
                let window: String = after.chars().take(40).collect();
                let Some((number, unit)) = stated_value(&window) else {
                    continue;
                };
                checked += 1;
                let stated = in_key_unit(key, number, &unit);
                if (stated - default).abs() > 1e-9 * default.abs().max(1.0) {
                    let line = text[..at].lines().count();
                    wrong.push(format!(
                        "{doc}:{line}: `{key}` {number} {unit} but pmtemp.toml says {default}"
                    ));
                }
            }
        }
    }
    println!("{checked} README statements of a default checked against pmtemp.toml");
    assert!(wrong.is_empty(), "defaults disagree:\n{}", wrong.join("\n"));
    // The README states several defaults this way; none found means the matcher broke.
    assert!(
        checked >= 3,
        "only {checked} README statements of a default found"
    );
}

#[test]
fn the_matcher_sees_the_forms_the_readme_uses() {
    assert_eq!(stated_value(" 600 A) |"), Some((600.0, "A".into())));
    assert_eq!(stated_value(", 1 s by default"), Some((1.0, "s".into())));
    assert_eq!(stated_value(" = 1.0\n"), Some((1.0, "".into())));
    assert_eq!(stated_value(" above 1000"), None);
    assert_eq!(in_key_unit("settle_time_s", 3000.0, "ms"), 3.0);
    assert_eq!(in_key_unit("staleness_timeout_ms", 0.05, "s"), 50.0);
}
