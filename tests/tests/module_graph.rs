//! The import graph of every crate's `src/`: no circle between top-level modules, and in
//! `service` no `cmd` module uses another one (commands stay thin; what two commands
//! share belongs in the library below them).
//!
//! The graph is read from the source text: every `crate::…`, `super::…` and `self::…`
//! path outside comments and string literals, resolved against the module the path
//! stands in (files and inline `mod x { … }` blocks). A path names the module of its
//! first segment below the crate root; uses inside one top-level module are not edges.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Crates of the workspace whose `src/` is checked.
const CRATES: [&str; 8] = [
    "shared",
    "tables",
    "recording",
    "sim",
    "service",
    "client",
    "tests",
    "bridge",
];

/// Module path → modules its code refers to (full paths, crate root = empty).
type Refs = BTreeMap<Vec<String>, BTreeSet<Vec<String>>>;

/// Source text with comments, string and char literals blanked out (lengths kept, so
/// that braces inside them do not count).
fn code_only(src: &str) -> String {
    let b: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                out.push(' ');
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == '/' && b.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if b[i] == '*' && b.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    out.push(if b[i] == '\n' { '\n' } else { ' ' });
                    i += 1;
                }
            }
        } else if c == 'r'
            && (next == Some('"') || next == Some('#'))
            && !b
                .get(i.wrapping_sub(1))
                .is_some_and(|p| p.is_alphanumeric() || *p == '_')
        {
            // Raw string r"…" or r#"…"#.
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= b.len() {
                    break;
                }
                if b[j] == '"' && (0..hashes).all(|k| b.get(j + 1 + k) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            for _ in i..j.min(b.len()) {
                out.push(' ');
            }
            i = j;
        } else if c == '"' {
            out.push(' ');
            i += 1;
            while i < b.len() && b[i] != '"' {
                if b[i] == '\\' {
                    out.push(' ');
                    i += 1;
                }
                out.push(' ');
                i += 1;
            }
            out.push(' ');
            i += 1;
        } else if c == '\'' {
            // A char literal ('x', '\n', '\u{7b}'), or else a lifetime.
            let end = if next == Some('\\') {
                (i + 2..b.len().min(i + 12)).find(|&k| b[k] == '\'')
            } else if b.get(i + 2) == Some(&'\'') {
                Some(i + 2)
            } else {
                None
            };
            match end {
                Some(e) => {
                    for _ in i..=e {
                        out.push(' ');
                    }
                    i = e + 1;
                }
                None => {
                    out.push(c);
                    i += 1;
                }
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// The identifier starting at `i`, if any.
fn ident_at(b: &[char], i: usize) -> Option<String> {
    let s: String = b[i..].iter().take_while(|c| is_ident(**c)).collect();
    (!s.is_empty()).then_some(s)
}

fn skip_ws(b: &[char], mut i: usize) -> usize {
    while i < b.len() && b[i].is_whitespace() {
        i += 1;
    }
    i
}

/// The first segments of the paths a `{ a::b, c, d::{e} }` group starts at `i` (the
/// `{`) names, and the index after its `}`.
fn group_heads(b: &[char], i: usize) -> (Vec<String>, usize) {
    let mut heads = Vec::new();
    let mut depth = 0;
    let mut j = i;
    let mut at_item_start = true;
    while j < b.len() {
        match b[j] {
            '{' => {
                depth += 1;
                at_item_start = depth == 1;
                j += 1;
            }
            '}' => {
                depth -= 1;
                j += 1;
                if depth == 0 {
                    break;
                }
            }
            ',' if depth == 1 => {
                at_item_start = true;
                j += 1;
            }
            c if c.is_whitespace() => j += 1,
            _ => {
                if at_item_start
                    && depth == 1
                    && let Some(id) = ident_at(b, j)
                {
                    j += id.len();
                    heads.push(id);
                    at_item_start = false;
                    continue;
                }
                at_item_start = false;
                j += 1;
            }
        }
    }
    (heads, j)
}

/// The paths that start at `i`: `a::b::c` is one, `a::{b::c, d}` is `a::b` and `a::d`
/// (a group adds the first segment of each item); the index after them.
fn path_tails(b: &[char], i: usize) -> (Vec<Vec<String>>, usize) {
    let mut prefix = Vec::new();
    let mut j = skip_ws(b, i);
    loop {
        if b.get(j) == Some(&'{') {
            let (heads, end) = group_heads(b, j);
            let tails = heads
                .into_iter()
                .map(|h| {
                    let mut t = prefix.clone();
                    t.push(h);
                    t
                })
                .collect();
            return (tails, end);
        }
        let Some(id) = ident_at(b, j) else { break };
        j += id.len();
        prefix.push(id);
        if b.get(j) == Some(&':') && b.get(j + 1) == Some(&':') {
            j = skip_ws(b, j + 2);
        } else {
            break;
        }
    }
    let tails = if prefix.is_empty() {
        Vec::new()
    } else {
        vec![prefix]
    };
    (tails, j)
}

/// Every module path (from the crate root) that code of module `module` refers to.
fn references(module: &[String], src: &str) -> Refs {
    let code = code_only(src);
    let b: Vec<char> = code.chars().collect();
    let mut refs = Refs::new();
    // Inline modules open at a brace depth: (depth inside, name).
    let mut inline: Vec<(usize, String)> = Vec::new();
    let mut depth = 0usize;
    let mut i = 0;
    let current = |inline: &[(usize, String)]| -> Vec<String> {
        let mut m = module.to_vec();
        m.extend(inline.iter().map(|(_, n)| n.clone()));
        m
    };
    while i < b.len() {
        let c = b[i];
        if c == '{' {
            depth += 1;
            i += 1;
            continue;
        }
        if c == '}' {
            if inline.last().is_some_and(|(d, _)| *d == depth) {
                inline.pop();
            }
            depth = depth.saturating_sub(1);
            i += 1;
            continue;
        }
        let boundary = i == 0 || !is_ident(b[i - 1]) && b[i - 1] != ':';
        if !boundary || !is_ident(c) {
            i += 1;
            continue;
        }
        let Some(word) = ident_at(&b, i) else {
            i += 1;
            continue;
        };
        let after = i + word.len();
        if word == "mod" {
            let j = skip_ws(&b, after);
            if let Some(name) = ident_at(&b, j) {
                let k = skip_ws(&b, j + name.len());
                if b.get(k) == Some(&'{') {
                    inline.push((depth + 1, name));
                }
            }
            i = after;
            continue;
        }
        if !matches!(word.as_str(), "crate" | "super" | "self")
            || b.get(after) != Some(&':')
            || b.get(after + 1) != Some(&':')
        {
            i = after;
            continue;
        }
        // Resolve the leading crate/super/self segments to a base module.
        let here = current(&inline);
        let mut base: Vec<String> = match word.as_str() {
            "crate" => Vec::new(),
            "self" => here.clone(),
            _ => here[..here.len().saturating_sub(1)].to_vec(),
        };
        let mut j = after + 2;
        while b[j..].starts_with(&['s', 'u', 'p', 'e', 'r', ':', ':']) {
            base.pop();
            j += 7;
        }
        let (tails, end) = path_tails(&b, j);
        i = end;
        for mut tail in tails {
            if tail.last().is_some_and(|h| h == "self") {
                tail.pop();
            }
            if tail.is_empty()
                || tail
                    .iter()
                    .any(|h| h == "self" || h == "super" || h == "crate")
            {
                continue;
            }
            let mut target = base.clone();
            target.extend(tail);
            refs.entry(here.clone()).or_default().insert(target);
        }
    }
    refs
}

/// The module path of a file under `src/` (`lib.rs`/`main.rs` are the root).
fn module_of(src_dir: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src_dir).expect("file under src");
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().expect("a file name");
    let stem = last.trim_end_matches(".rs").to_string();
    if parts.is_empty() && (stem == "lib" || stem == "main") {
        return Vec::new();
    }
    if stem != "mod" {
        parts.push(stem);
    }
    parts
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            // src/bin/* are crates of their own.
            if p.file_name().is_some_and(|n| n == "bin") && p.parent() == Some(dir) {
                continue;
            }
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Every reference in one crate's `src/`.
fn crate_refs(src_dir: &Path) -> Refs {
    let mut files = Vec::new();
    rust_files(src_dir, &mut files);
    files.retain(|f| !f.starts_with(src_dir.join("bin")));
    let mut refs = Refs::new();
    for f in files {
        let text = std::fs::read_to_string(&f).expect("readable source");
        for (m, targets) in references(&module_of(src_dir, &f), &text) {
            refs.entry(m).or_default().extend(targets);
        }
    }
    refs
}

/// Edges between top-level modules (a reference from the root, or to a name that is no
/// module, such as an item of `lib.rs`, is no edge).
fn top_level_graph(refs: &Refs) -> BTreeMap<String, BTreeSet<String>> {
    let modules: BTreeSet<String> = refs.keys().filter_map(|m| m.first().cloned()).collect();
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (from, targets) in refs {
        let Some(f) = from.first() else { continue };
        for t in targets {
            if let Some(t) = t.first()
                && t != f
                && modules.contains(t)
            {
                g.entry(f.clone()).or_default().insert(t.clone());
            }
        }
    }
    g
}

/// A circle of `g`, as the modules along it (first = last), if there is one.
fn find_cycle(g: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(
        n: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        mark: &mut BTreeMap<String, Mark>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        mark.insert(n.to_string(), Mark::Open);
        stack.push(n.to_string());
        for m in g.get(n).into_iter().flatten() {
            match mark.get(m).copied().unwrap_or(Mark::New) {
                Mark::Open => {
                    let at = stack
                        .iter()
                        .position(|s| s == m)
                        .expect("open is on the stack");
                    let mut cycle = stack[at..].to_vec();
                    cycle.push(m.clone());
                    return Some(cycle);
                }
                Mark::New => {
                    if let Some(c) = visit(m, g, mark, stack) {
                        return Some(c);
                    }
                }
                Mark::Done => {}
            }
        }
        stack.pop();
        mark.insert(n.to_string(), Mark::Done);
        None
    }
    let mut mark = BTreeMap::new();
    for n in g.keys() {
        if mark.get(n).copied().unwrap_or(Mark::New) == Mark::New {
            let mut stack = Vec::new();
            if let Some(c) = visit(n, g, &mut mark, &mut stack) {
                return Some(c);
            }
        }
    }
    None
}

/// `cmd::x` code that refers to `cmd::y` (y ≠ x), as "from -> to" lines.
fn cmd_to_cmd(refs: &Refs) -> Vec<String> {
    let mut bad = BTreeSet::new();
    for (from, targets) in refs {
        if from.len() < 2 || from[0] != "cmd" {
            continue;
        }
        for t in targets {
            if t.len() >= 2 && t[0] == "cmd" && t[1] != from[1] {
                bad.insert(format!("{} -> {}", from[..2].join("::"), t[..2].join("::")));
            }
        }
    }
    bad.into_iter().collect()
}

/// Library code (neither the root nor `cmd`) that refers to `cmd`.
fn library_to_cmd(refs: &Refs) -> Vec<String> {
    let mut bad = BTreeSet::new();
    for (from, targets) in refs {
        if from.is_empty() || from[0] == "cmd" {
            continue;
        }
        for t in targets {
            if t.first().is_some_and(|t| t == "cmd") {
                let to = &t[..t.len().min(2)];
                bad.insert(format!("{} -> {}", from.join("::"), to.join("::")));
            }
        }
    }
    bad.into_iter().collect()
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace holds the tests crate")
        .to_path_buf()
}

#[test]
fn no_crate_has_a_circle_of_imports_between_its_top_level_modules() {
    let mut circles = Vec::new();
    for name in CRATES {
        let src = workspace().join(name).join("src");
        assert!(src.is_dir(), "{} is missing", src.display());
        let refs = crate_refs(&src);
        if let Some(c) = find_cycle(&top_level_graph(&refs)) {
            circles.push(format!("{name}: {}", c.join(" -> ")));
        }
    }
    assert!(
        circles.is_empty(),
        "import circles:\n{}",
        circles.join("\n")
    );
}

#[test]
fn service_commands_use_no_other_command_and_the_library_no_command() {
    let refs = crate_refs(&workspace().join("service").join("src"));
    let bad = cmd_to_cmd(&refs);
    assert!(
        bad.is_empty(),
        "cmd modules importing each other:\n{}",
        bad.join("\n")
    );
    let bad = library_to_cmd(&refs);
    assert!(
        bad.is_empty(),
        "library modules importing cmd:\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_service_graph_is_not_empty() {
    // Guards the parser: if it stopped seeing paths, the tests above would pass vacuously.
    let g = top_level_graph(&crate_refs(&workspace().join("service").join("src")));
    assert!(
        g.get("cmd").is_some_and(|t| t.contains("workflow")),
        "cmd -> workflow not seen: {g:?}"
    );
    assert!(
        g.get("daemon").is_some_and(|t| t.contains("ipc")),
        "daemon -> ipc not seen: {g:?}"
    );
}

// The checker on small made-up crates: it must fail where it should.

fn synthetic(files: &[(&[&str], &str)]) -> Refs {
    let mut refs = Refs::new();
    for (module, text) in files {
        let m: Vec<String> = module.iter().map(|s| s.to_string()).collect();
        for (from, targets) in references(&m, text) {
            refs.entry(from).or_default().extend(targets);
        }
    }
    refs
}

#[test]
fn a_circle_through_three_modules_is_found() {
    let refs = synthetic(&[
        (&["a"], "use crate::b::Thing;"),
        (&["b"], "fn f() { crate::c::g(); }"),
        (&["c", "inner"], "use super::super::{a::X, d};"),
        (&["d"], ""),
    ]);
    let cycle = find_cycle(&top_level_graph(&refs)).expect("a -> b -> c -> a");
    assert_eq!(cycle.first(), cycle.last());
    assert_eq!(cycle.len(), 4, "{cycle:?}");
    for m in ["a", "b", "c"] {
        assert!(cycle.iter().any(|x| x == m), "{cycle:?}");
    }
}

#[test]
fn a_one_way_graph_passes() {
    let refs = synthetic(&[
        (
            &["cmd", "x"],
            "use crate::workflow::run; use crate::report;",
        ),
        (&["report"], "use crate::workflow::Outcome;"),
        (&["workflow"], "use self::inner::y; use crate::ipc;"),
        (&["ipc"], ""),
    ]);
    assert_eq!(find_cycle(&top_level_graph(&refs)), None);
    assert!(cmd_to_cmd(&refs).is_empty());
    assert!(library_to_cmd(&refs).is_empty());
}

#[test]
fn a_command_using_another_command_is_found() {
    let refs = synthetic(&[
        (
            &["cmd", "estimate"],
            "let a = super::diagnose::aux_names(m, s);",
        ),
        (
            &["cmd", "diagnose"],
            "use crate::cmd::diagnose::Args; use super::*;",
        ),
        (&["cmd", "watch"], "use crate::cmd::demo::{self, Args};"),
        (
            &["report"],
            "use crate::cmd::estimate::{self, EstimatorSetup};",
        ),
    ]);
    assert_eq!(
        cmd_to_cmd(&refs),
        vec![
            "cmd::estimate -> cmd::diagnose".to_string(),
            "cmd::watch -> cmd::demo".to_string()
        ]
    );
    assert_eq!(
        library_to_cmd(&refs),
        vec!["report -> cmd::estimate".to_string()]
    );
}

#[test]
fn comments_strings_and_inline_test_modules_are_read_right() {
    let text = r##"
        // use crate::commented::Out;
        /* crate::block::Out */
        const S: &str = "crate::quoted::Out { not a brace";
        const R: &str = r#"crate::raw::Out }"#;
        const C: char = '{';
        fn f<'a>(x: &'a str) -> &'a str { x }
        #[cfg(test)]
        mod tests {
            use super::*;
            use super::super::sibling::Y;
        }
        use crate::real::Z;
    "##;
    let refs = references(&["m".to_string()], text);
    let all: BTreeSet<String> = refs.values().flatten().map(|t| t.join("::")).collect();
    let want: BTreeSet<String> = ["real::Z", "sibling::Y"].map(String::from).into();
    // `super::*` inside `m::tests` is `m` itself: a glob, so no named head.
    assert_eq!(all, want);
    assert!(refs.contains_key(&vec!["m".to_string(), "tests".to_string()]));
}
