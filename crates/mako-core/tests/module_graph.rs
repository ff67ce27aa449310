//! The crate's module graph has no cycle, and every top-level module uses only modules of
//! its own layer or below. The layers, bottom up (the same list is in `src/lib.rs`):
//!
//! 1. `error`, `rng`, `linalg`, `dims`: errors, the seeded RNG, the dense kernels, the named
//!    problem dimensions;
//! 2. `plant`, `scenario`, `dataset`: the plants, their disturbance scenarios, the
//!    meta-training data;
//! 3. `adapt`, `rls`, `mpc`: the adaptation laws and the condensed MPC (each knows nothing
//!    of the controller's options);
//! 4. `options`, `system`, `model`: the one table of controller options, a plant as the
//!    controller sees it, the Koopman model (with the spec it carries);
//! 5. `guard`, `excite`, `control`: the safeguards against harmful updates, the excitation
//!    for identification, the controller;
//! 6. `replay`, `closed_loop`: the adaptation law along logged data, closed-loop runs.
//!
//! Reads `src/**/*.rs`, takes every module-level dependency of a file (`use crate::a::…`,
//! `crate::a::…` paths, `super::…` resolved, a directory module's `use child::…` /
//! `pub use child::…`), and checks two graphs: the top-level modules (submodules folded into
//! their top module) and, inside each directory module in `SUBMODULE_GRAPHS`, its files
//! (`mod.rs` as the directory's node). Comments and `#[cfg(test)]` modules are skipped: a
//! test may use anything.
//!
//! `model/` is not in the list: `format.rs` is the loader half of `KoopmanModel` (an `impl`
//! of the parent's type split over two files), one concept, not two layers.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const SUBMODULE_GRAPHS: [&str; 2] = ["mpc", "plant"];

/// The layers of the top-level modules, bottom up (module docs).
const LAYERS: &[&[&str]] = &[
    &["error", "rng", "linalg", "dims"],
    &["plant", "scenario", "dataset"],
    &["adapt", "rls", "mpc", "estimator"],
    &["options", "system", "model"],
    &["guard", "excite", "control"],
    &["replay", "closed_loop"],
];

/// A module's path from `src`: `control`, `mpc`, `mpc::config`.
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap();
    let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
    let last = parts.pop().unwrap();
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    parts
}

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The source without comments, string literals and `#[cfg(test)]` items.
fn code_of(text: &str) -> String {
    let b: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == '/' && b.get(i + 1) == Some(&'/') {
            while i < b.len() && b[i] != '\n' {
                i += 1;
            }
        } else if b[i] == '/' && b.get(i + 1) == Some(&'*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == '*' && b[i + 1] == '/') {
                i += 1;
            }
            i += 2;
        } else if b[i] == '"' {
            i += 1;
            while i < b.len() && b[i] != '"' {
                i += if b[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
            out.push_str("\"\"");
        } else if b[i] == '\'' && b.get(i + 2) == Some(&'\'') {
            i += 3; // a char literal such as '{'
        } else if b[i] == '\'' && b.get(i + 1) == Some(&'\\') {
            i += 2;
            while i < b.len() && b[i] != '\'' {
                i += 1;
            }
            i += 1;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    strip_test_items(&out)
}

/// Drop each item that follows `#[cfg(test)]` (up to its matching closing brace, or `;`).
fn strip_test_items(code: &str) -> String {
    let mut out = String::new();
    let mut rest = code;
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let after = &rest[at..];
        let (mut depth, mut end) = (0usize, after.len());
        for (k, c) in after.char_indices() {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = k + 1;
                        break;
                    }
                }
                ';' if depth == 0 => {
                    end = k + 1;
                    break;
                }
                _ => {}
            }
        }
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The paths that start at `prefix` (`crate::`, `super::`, `child::`): for each
/// occurrence, the identifiers that follow, expanding one level of `{a::x, b}`.
fn paths_after(code: &str, prefix: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(pos) = code[from..].find(prefix) {
        let at = from + pos;
        from = at + prefix.len();
        if code[..at].chars().next_back().is_some_and(|c| is_ident(c) || c == ':') {
            continue; // part of a longer path (`a::super::`) or identifier (`xcrate::`)
        }
        let rest = &code[from..];
        if let Some(group) = rest.strip_prefix('{') {
            let close = group.find('}').unwrap_or(group.len());
            for item in group[..close].split(',') {
                let segs: Vec<String> = item.trim().split("::").map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect();
                if !segs.is_empty() {
                    out.push(segs);
                }
            }
        } else {
            let path: String = rest.chars().take_while(|&c| is_ident(c) || c == ':').collect();
            let segs: Vec<String> = path.split("::").filter(|s| !s.is_empty()).map(str::to_string).collect();
            if !segs.is_empty() {
                out.push(segs);
            }
        }
    }
    out
}

/// The longest known module that `path` (absolute, from the crate root) names.
fn resolve(modules: &BTreeSet<Vec<String>>, path: &[String]) -> Option<Vec<String>> {
    (1..=path.len()).rev().map(|k| path[..k].to_vec()).find(|p| modules.contains(p))
}

/// Every file-level dependency, module → modules it uses.
fn dependencies() -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rs_files(&src, &mut files);
    let modules: BTreeSet<Vec<String>> = files.iter().map(|f| module_of(&src, f)).collect();
    let mut deps = BTreeMap::new();
    for f in &files {
        let me = module_of(&src, f);
        if me.is_empty() {
            continue; // lib.rs: the crate root re-exports, it is no layer
        }
        let code = code_of(&std::fs::read_to_string(f).unwrap());
        let mut used = BTreeSet::new();
        for p in paths_after(&code, "crate::") {
            used.extend(resolve(&modules, &p));
        }
        for p in paths_after(&code, "super::") {
            let mut abs = me[..me.len() - 1].to_vec();
            let mut p = &p[..];
            while p.first().is_some_and(|s| s == "super") {
                abs.pop();
                p = &p[1..];
            }
            abs.extend(p.iter().cloned());
            used.extend(resolve(&modules, &abs));
        }
        // A directory module's own children, named relative to it.
        for child in modules.iter().filter(|m| m.len() == me.len() + 1 && m.starts_with(&me)) {
            let name = child.last().unwrap();
            if !paths_after(&code, &format!("{name}::")).is_empty() {
                used.insert(child.clone());
            }
        }
        used.remove(&me);
        deps.insert(me, used);
    }
    deps
}

/// A cycle of `graph`, if it has one (depth-first search), as the list of its nodes.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(node.to_string(), 1);
        stack.push(node.to_string());
        for next in graph.get(node).into_iter().flatten() {
            match state.get(next.as_str()).copied().unwrap_or(0) {
                1 => {
                    let start = stack.iter().position(|s| s == next).unwrap();
                    let mut cycle = stack[start..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(next, graph, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(node.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for node in graph.keys() {
        if state.get(node.as_str()).copied().unwrap_or(0) == 0 {
            let mut stack = Vec::new();
            if let Some(c) = visit(node, graph, &mut state, &mut stack) {
                return Some(c);
            }
        }
    }
    None
}

fn show(graph: &BTreeMap<String, BTreeSet<String>>) -> String {
    graph.iter().map(|(k, v)| format!("  {k} -> {}\n", v.iter().cloned().collect::<Vec<_>>().join(", "))).collect()
}

fn assert_acyclic(what: &str, graph: &BTreeMap<String, BTreeSet<String>>) {
    println!("{what}:\n{}", show(graph));
    if let Some(cycle) = find_cycle(graph) {
        panic!("{what} has a cycle: {}\n(the full graph:\n{})", cycle.join(" -> "), show(graph));
    }
}

#[test]
fn top_level_modules_form_a_dag() {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (from, to) in dependencies() {
        let entry = graph.entry(from[0].clone()).or_default();
        entry.extend(to.iter().map(|t| t[0].clone()).filter(|t| *t != from[0]));
    }
    assert!(graph.contains_key("control") && graph.contains_key("options"), "the scan found the modules");
    assert_acyclic("top-level modules", &graph);
}

#[test]
fn top_level_modules_use_only_their_layer_and_below() {
    let layer = |m: &str| LAYERS.iter().position(|l| l.contains(&m));
    let mut bad = Vec::new();
    for (from, to) in dependencies() {
        let Some(lf) = layer(&from[0]) else {
            bad.push(format!("{} is in no layer", from[0]));
            continue;
        };
        for t in to.iter().map(|t| &t[0]).filter(|t| **t != from[0]) {
            match layer(t) {
                Some(lt) if lt <= lf => {}
                Some(lt) => bad.push(format!("{} (layer {}) uses {t} (layer {})", from[0], lf + 1, lt + 1)),
                None => bad.push(format!("{t} is in no layer")),
            }
        }
    }
    bad.sort();
    bad.dedup();
    assert!(bad.is_empty(), "layer order broken:\n  {}", bad.join("\n  "));
}

#[test]
fn submodules_form_a_dag() {
    for dir in SUBMODULE_GRAPHS {
        let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (from, to) in dependencies().into_iter().filter(|(f, _)| f[0] == dir) {
            let inside = to.into_iter().filter(|t| t[0] == dir).map(|t| t.join("::")).collect();
            graph.insert(from.join("::"), inside);
        }
        assert!(graph.len() > 1, "{dir} has submodules");
        assert_acyclic(&format!("modules of {dir}"), &graph);
    }
}

#[test]
fn the_scan_sees_a_cycle() {
    let g = |edges: &[(&str, &str)]| {
        let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (a, b) in edges {
            graph.entry(a.to_string()).or_default().insert(b.to_string());
            graph.entry(b.to_string()).or_default();
        }
        graph
    };
    assert_eq!(
        find_cycle(&g(&[("a", "b"), ("b", "c"), ("c", "a")])),
        Some(vec!["a", "b", "c", "a"].into_iter().map(String::from).collect())
    );
    assert_eq!(find_cycle(&g(&[("a", "b"), ("b", "c"), ("a", "c")])), None);
    let code = code_of(
        "use crate::{a::X, b};\n// crate::c::Y\nfn f() { crate::d::g(); super::e::h(); }\n#[cfg(test)]\nmod tests { use crate::z; }\n",
    );
    let found: Vec<Vec<String>> = paths_after(&code, "crate::");
    assert_eq!(found, vec![vec!["a".to_string(), "X".into()], vec!["b".into()], vec!["d".into(), "g".into()]]);
    assert_eq!(paths_after(&code, "super::"), vec![vec!["e".to_string(), "h".into()]]);
}
