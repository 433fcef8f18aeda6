//! The repository speaks of itself only. Every git-tracked text file (`git ls-files`) is
//! scanned for words that belong to a work log or to one machine, not to the project:
//!
//! - a numbered work session ("session" or "sessions" followed by a number, and the
//!   phrase made of "this" and "session");
//! - a numbered issue ("issue" or "issues" followed by a number, with or without `#`)
//!   on a line without a URL: a reference such as `owner/repo#123` or an `https://`
//!   link says where the issue lives and is fine;
//! - the phrase made of "this" and "VM" (say which machine, as `docs/RESULTS.md` does);
//! - absolute paths of the machine the tree is built on: the checkout's own path, its
//!   parent directory (unless that is a system directory such as `/tmp`, which the
//!   documentation names for its own sake), and the home and work directories of a
//!   typical build machine (a slash, one of `work`, `root` or `home`, a slash).
//!
//! Each failure names file:line. History belongs in `CHANGELOG.md`, figures with their
//! date and machine in `docs/RESULTS.md`. The patterns are assembled at run time so that
//! this file does not match itself.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root: the parent of this crate's directory.
fn repo_root() -> PathBuf {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let root = manifest.join("..");
    root.canonicalize().unwrap_or(root)
}

/// `git ls-files` of the repository, as paths relative to its root.
fn tracked_files(root: &Path) -> Vec<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(["ls-files", "-z"])
        .output()
        .expect("git must be installed to run this test");
    assert!(
        out.status.success(),
        "git ls-files failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
        .split(|&b| b == 0)
        .filter(|name| !name.is_empty())
        .map(|name| String::from_utf8_lossy(name).into_owned())
        .collect()
}

fn is_word_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Byte offsets where `word` (lower case) starts as a whole word in `lower`.
fn word_starts<'a>(lower: &'a str, word: &'a str) -> impl Iterator<Item = usize> + 'a {
    lower.match_indices(word).filter_map(move |(at, _)| {
        let before_ok = lower[..at]
            .chars()
            .next_back()
            .is_none_or(|c| !is_word_char(c));
        before_ok.then_some(at)
    })
}

/// `word` or its plural, then an optional space or hyphen, an optional `#`, and a digit.
fn numbered(lower: &str, word: &str) -> bool {
    word_starts(lower, word).any(|at| {
        let mut rest = &lower[at + word.len()..];
        rest = rest.strip_prefix('s').unwrap_or(rest);
        rest = rest
            .strip_prefix(' ')
            .or_else(|| rest.strip_prefix('-'))
            .unwrap_or(rest);
        rest = rest.strip_prefix('#').unwrap_or(rest);
        rest.chars().next().is_some_and(|c| c.is_ascii_digit())
    })
}

/// `first second` as a phrase of whole words (lower case).
fn phrase(lower: &str, first: &str, second: &str) -> bool {
    let needle = format!("{first} {second}");
    word_starts(lower, &needle).any(|at| {
        lower[at + needle.len()..]
            .chars()
            .next()
            .is_none_or(|c| !is_word_char(c))
    })
}

/// A URL, or a GitHub reference `owner/repo#123`, somewhere on the line.
fn has_issue_location(line: &str) -> bool {
    if line.contains("http://") || line.contains("https://") {
        return true;
    }
    line.match_indices('#').any(|(at, _)| {
        let digit_after = line[at + 1..]
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_digit());
        let repo: String = line[..at]
            .chars()
            .rev()
            .take_while(|&c| is_word_char(c) || c == '-' || c == '.' || c == '/')
            .collect();
        digit_after && repo.contains('/') && !repo.starts_with('/') && !repo.ends_with('/')
    })
}

/// Absolute path prefixes that must not appear: the root's parent and the usual
/// home and work directories.
fn forbidden_paths(root: &Path) -> Vec<String> {
    let mut paths: Vec<String> = ["work", "root", "home"]
        .iter()
        .map(|dir| format!("/{dir}/"))
        .collect();
    // The checkout itself, wherever it is.
    let own = root.to_string_lossy().trim_end_matches('/').to_string();
    if !own.is_empty() {
        paths.push(format!("{own}/"));
    }
    // Its parent, unless that is a system directory the documentation names for its own
    // sake (`/tmp/iceoryx2`, `/dev/shm`): a checkout in /tmp must not fail on those.
    const SYSTEM_DIRS: [&str; 10] = [
        "", "/tmp", "/var/tmp", "/dev/shm", "/run", "/usr", "/opt", "/srv", "/etc", "/var",
    ];
    if let Some(parent) = root.parent() {
        let parent = parent.to_string_lossy().trim_end_matches('/').to_string();
        if !SYSTEM_DIRS.contains(&parent.as_str()) {
            paths.push(format!("{parent}/"));
        }
    }
    paths.sort();
    paths.dedup();
    paths
}

/// What is wrong with one line, if anything.
fn problems(line: &str, paths: &[String]) -> Vec<String> {
    let lower = line.to_lowercase();
    let mut found = Vec::new();
    let session = ["ses", "sion"].concat();
    if numbered(&lower, &session) || phrase(&lower, "this", &session) {
        found.push(format!("a work {session}"));
    }
    let issue = ["iss", "ue"].concat();
    if numbered(&lower, &issue) && !has_issue_location(line) {
        found.push(format!("an {issue} number without a URL"));
    }
    if phrase(&lower, "this", &["v", "m"].concat()) {
        found.push("an unnamed virtual machine".to_string());
    }
    for path in paths {
        // Absolute: not the tail of a URL or of a relative path (`example.com/home/`,
        // `a/home/b`, `~/home/`).
        let absolute = line.match_indices(path.as_str()).any(|(at, _)| {
            line[..at]
                .chars()
                .next_back()
                .is_none_or(|c| !(is_word_char(c) || matches!(c, '.' | '-' | '~' | '/')))
        });
        if absolute {
            found.push(format!("the absolute path {path}"));
        }
    }
    found
}

#[test]
fn tracked_files_speak_of_the_project_only() {
    let root = repo_root();
    let paths = forbidden_paths(&root);
    let mut hits = Vec::new();
    let mut scanned = 0;
    for name in tracked_files(&root) {
        // A file deleted in the work tree but still tracked has nothing to scan.
        let Ok(bytes) = std::fs::read(root.join(&name)) else {
            continue;
        };
        if bytes.contains(&0) {
            continue;
        }
        let Ok(text) = String::from_utf8(bytes) else {
            continue;
        };
        scanned += 1;
        for (i, line) in text.lines().enumerate() {
            for problem in problems(line, &paths) {
                let excerpt: String = line.trim().chars().take(100).collect();
                hits.push(format!("{name}:{}: {problem}: {excerpt}", i + 1));
            }
        }
    }
    assert!(scanned > 100, "only {scanned} text files scanned");
    assert!(
        hits.is_empty(),
        "{} lines speak of a work log or a machine (move history to CHANGELOG.md, \
         give figures a date and machine in docs/RESULTS.md, make paths relative):\n{}",
        hits.len(),
        hits.join("\n")
    );
}

#[test]
fn the_matcher_finds_what_it_should_and_nothing_else() {
    let paths = vec!["/w/".to_string()];
    let session = ["ses", "sion"].concat();
    let issue = ["iss", "ue"].concat();
    let vm = ["V", "M"].concat();
    let bad = [
        format!("measured in {session} 12"),
        format!("{session}-8 figures"),
        format!("{session}s 8 and 11"),
        format!("as this {session} showed"),
        format!("see {issue} 12"),
        format!("{} #14", issue.to_uppercase()),
        format!("{issue}s 12 and 18"),
        format!("on this {vm} (2 cores)"),
        "a log in /w/notes".to_string(),
    ];
    for line in &bad {
        assert!(!problems(line, &paths).is_empty(), "not found: {line}");
    }
    let good = [
        "Zenoh sessions without a config file".to_string(),
        format!("a {session} of Zenoh"),
        format!("{issue}s with quotes"),
        format!("upstream {issue} 1533, https://github.com/eclipse-iceoryx/iceoryx2"),
        format!("the header length ({issue} eclipse-iceoryx/iceoryx2#1533)"),
        format!("a KVM guest, not this {vm}s list"),
        "relative/w/path, ~/w/x, https://example.com/w/ and /tmp/x".to_string(),
        "tissue 12".to_string(),
    ];
    for line in &good {
        assert!(problems(line, &paths).is_empty(), "false hit: {line}");
    }
}

#[test]
fn the_checkout_and_its_parent_are_among_the_forbidden_paths() {
    let root = repo_root();
    let paths = forbidden_paths(&root);
    let own = format!("{}/", root.to_string_lossy().trim_end_matches('/'));
    assert!(paths.contains(&own), "{paths:?} lacks {own}");
    if let Some(parent) = root.parent().filter(|p| p.parent().is_some()) {
        let parent = parent.to_string_lossy().trim_end_matches('/').to_string();
        let expected = format!("{parent}/");
        let system = ["/tmp", "/var/tmp"].contains(&parent.as_str());
        assert!(
            system || paths.contains(&expected),
            "{paths:?} lacks {expected}"
        );
    }
}
