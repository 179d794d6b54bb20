//! The crate's file-level module graph (from the `crate::…` and `super::…` paths each source file
//! names, comments and `#[cfg(test)] mod tests` left out): no cycles, `error.rs` depends on
//! nothing, and no command imports another command (docs/contributing.md "The map").

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Module path of each source file (`commands/eval.rs` → ["commands", "eval"]; `mod.rs`, `lib.rs`
/// and `main.rs` name their directory).
fn modules(src: &Path) -> BTreeMap<Vec<String>, PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).expect("read_dir").flatten() {
            let p = entry.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|e| e == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(src, &mut files);
    files
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(src).expect("under src").with_extension("");
            let mut parts: Vec<String> =
                rel.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
            if matches!(parts.last().map(String::as_str), Some("mod" | "lib" | "main")) {
                parts.pop();
            }
            (parts, p)
        })
        .collect()
}

/// The source without comments and without its unit-test module.
fn code(path: &Path) -> String {
    let text = std::fs::read_to_string(path).expect("read");
    // The unit-test module: `#[cfg(test)]`, maybe more attributes, then `mod tests {`.
    let text = match text.find("\nmod tests {") {
        Some(j) => &text[..text[..j].rfind("#[cfg(test)]").unwrap_or(j)],
        None => &text[..],
    };
    text.lines().map(|l| l.split("//").next().unwrap_or("")).collect::<Vec<_>>().join("\n")
}

/// Path segments after each `crate::` / `super::` (with `{a, b}` groups expanded one level).
fn paths(code: &str, this: &[String]) -> Vec<Vec<String>> {
    let mut parent = this.to_vec();
    parent.pop();
    let mut out = Vec::new();
    for (key, base) in [("crate::", Vec::new()), ("super::", parent)] {
        let mut rest = code;
        while let Some(i) = rest.find(key) {
            let before = rest[..i].chars().last();
            rest = &rest[i + key.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            let end = rest
                .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':'))
                .unwrap_or(rest.len());
            let segs: Vec<String> =
                rest[..end].split("::").filter(|s| !s.is_empty()).map(String::from).collect();
            let mut full = base.clone();
            full.extend(segs.iter().cloned());
            if rest[end..].starts_with('{') {
                let group = &rest[end + 1..rest[end..].find('}').map_or(rest.len(), |j| end + j)];
                for item in group.split(',') {
                    let name = item.trim().split("::").next().unwrap_or("").trim();
                    if !name.is_empty() && name != "self" {
                        let mut p = full.clone();
                        p.push(name.to_string());
                        out.push(p);
                    }
                }
            }
            out.push(full);
        }
    }
    out
}

fn graph() -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mods = modules(&src);
    let resolve = |p: &[String]| -> Option<Vec<String>> {
        (1..=p.len()).rev().map(|n| p[..n].to_vec()).find(|m| mods.contains_key(m))
    };
    let mut g = BTreeMap::new();
    for (m, file) in &mods {
        let deps: BTreeSet<Vec<String>> = paths(&code(file), m)
            .iter()
            .filter_map(|p| resolve(p))
            .filter(|t| t != m && !t.is_empty())
            .collect();
        g.insert(m.clone(), deps);
    }
    g
}

fn name(m: &[String]) -> String {
    m.join("/")
}

#[test]
fn the_module_graph_has_no_cycles() {
    let g = graph();
    // Depth-first search with colours; a grey target closes a cycle.
    fn visit(
        v: &Vec<String>,
        g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        colour: &mut BTreeMap<Vec<String>, u8>,
        stack: &mut Vec<Vec<String>>,
        cycles: &mut Vec<String>,
    ) {
        colour.insert(v.clone(), 1);
        stack.push(v.clone());
        for w in g.get(v).into_iter().flatten() {
            match colour.get(w).copied().unwrap_or(0) {
                0 => visit(w, g, colour, stack, cycles),
                1 => {
                    let from = stack.iter().position(|s| s == w).unwrap_or(0);
                    let ring: Vec<String> = stack[from..].iter().map(|s| name(s)).collect();
                    cycles.push(format!("{} -> {}", ring.join(" -> "), name(w)));
                }
                _ => {}
            }
        }
        stack.pop();
        colour.insert(v.clone(), 2);
    }
    let (mut colour, mut cycles) = (BTreeMap::new(), Vec::new());
    for v in g.keys() {
        if !colour.contains_key(v) {
            visit(v, &g, &mut colour, &mut Vec::new(), &mut cycles);
        }
    }
    assert!(cycles.is_empty(), "module cycles:\n{}", cycles.join("\n"));
    // The graph is read at all: runner.rs uses the curriculum and the backend.
    let runner = &g[&vec!["runner".to_string()]];
    assert!(runner.contains(&vec!["curriculum".to_string()]), "{runner:?}");
}

#[test]
fn error_depends_on_nothing_and_commands_not_on_each_other() {
    let g = graph();
    let error = &g[&vec!["error".to_string()]];
    assert!(
        error.is_empty(),
        "error.rs uses {:?}",
        error.iter().map(|m| name(m)).collect::<Vec<_>>()
    );
    for (m, deps) in &g {
        if m.len() == 2 && m[0] == "commands" {
            let other: Vec<String> = deps
                .iter()
                .filter(|d| d.first().is_some_and(|s| s == "commands"))
                .map(|d| name(d))
                .collect();
            assert!(other.is_empty(), "{} imports {other:?}", name(m));
        }
    }
}
