//! Settings that would switch a check off are refused, by the real binary: `pmtemp serve
//! --check` and `pmtemp serve` refuse the same configurations with the same message (one
//! code path, `Config::load` + `load_drives`), and `pmtemp produce` refuses numbers out
//! of range before it publishes anything.

use std::time::Duration;

use pmtemp_tests::{Proc, unique_namespace};

fn config(dir: &std::path::Path, ns: &str, top: &str, estimator: &str) -> std::path::PathBuf {
    let text = format!(
        "namespace = \"{ns}\"\n{top}\n[[drives]]\nid = 0\ntables = \"builtin\"\n\
         [drives.estimator]\n{estimator}\n"
    );
    let path = dir.join("pmtemp.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run(dir: &std::path::Path, name: &str, args: &[&str]) -> (i32, String) {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let mut p = Proc::pmtemp(name, dir, &args);
    let status = p.wait_exit(Duration::from_secs(20));
    (status.code().unwrap_or(-1), p.stderr())
}

/// The error from the config file's path on, all lines (serve puts its own context, with
/// the same path, in front).
fn error_text(stderr: &str) -> String {
    let at = stderr
        .find("error:")
        .unwrap_or_else(|| panic!("no error in:\n{stderr}"));
    let rest = &stderr[at..];
    let first_line = rest.lines().next().unwrap_or_default();
    let from = first_line.rfind("/pmtemp.toml").expect("names the file");
    rest[from..].to_string()
}

#[test]
fn serve_and_check_refuse_the_same_settings_with_the_same_message() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("cfg");
    let cases = [
        ("log_level = \"warnig\"", "", "unknown variant `warnig`"),
        (
            "publish_decimation = 100000",
            "",
            "publish_decimation = 100000",
        ),
        (
            "",
            "max_abs_current_a = inf",
            "drives[0].estimator.max_abs_current_a = inf",
        ),
        (
            "",
            "max_plausible_temp_c = 1e6",
            "drives[0].estimator.max_plausible_temp_c = 1000000",
        ),
    ];
    for (top, estimator, needle) in cases {
        let path = config(dir.path(), &ns, top, estimator);
        let path = path.to_str().unwrap();
        let (check_code, check_err) =
            run(dir.path(), "check", &["serve", "--check", "--config", path]);
        let (serve_code, serve_err) = run(dir.path(), "serve", &["serve", "--config", path]);
        println!("{top}{estimator}: {}", check_err.trim());
        assert_ne!(check_code, 0, "--check accepted `{top}{estimator}`");
        assert_ne!(
            serve_code, 0,
            "serve accepted `{top}{estimator}`\n{serve_err}"
        );
        assert!(
            check_err.contains(needle),
            "`{needle}` missing:\n{check_err}"
        );
        assert_eq!(error_text(&check_err), error_text(&serve_err));
    }
    // The shipped example passes both ways (serve is not started: it would run).
    let example = concat!(env!("CARGO_MANIFEST_DIR"), "/../service/assets/pmtemp.toml");
    let (code, err) = run(
        dir.path(),
        "check-example",
        &["serve", "--check", "--config", example],
    );
    assert_eq!(code, 0, "{err}");
}

#[test]
fn produce_refuses_numbers_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("cli");
    let cases: [(&str, &str); 3] = [
        ("--rate-hz=1e-9", "--rate-hz"),
        ("--rate-hz=-5", "--rate-hz"),
        ("--duration=-1", "--duration"),
    ];
    for (arg, option) in cases {
        let (code, err) = run(
            dir.path(),
            "produce",
            &[
                "produce",
                "--namespace",
                &ns,
                "--scenario",
                "demo-heatup",
                arg,
            ],
        );
        println!("{arg}: {}", err.trim());
        // clap's usage error, before any iceoryx2 resource exists.
        assert_eq!(code, 2, "{arg}: {err}");
        assert!(
            err.contains(option) && err.contains("must be between"),
            "{arg}: {err}"
        );
    }
}
