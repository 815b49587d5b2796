//! The layer rule of `docs/architecture.md`, checked against the sources: the
//! document's table says which layer each top-level module of `edge`, `station` and
//! `sim` is in, bottom first; every `crate::` path outside a test module is an
//! arrow, and none may point up, close a circle, or leave a module unplaced. The
//! edge's core must not reach for sockets, files, threads or Zenoh.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// crate → layers bottom first, each with its modules, from the document's table.
fn layers_from_doc() -> BTreeMap<String, Vec<(String, Vec<String>)>> {
    let doc =
        std::fs::read_to_string(root().join("docs/architecture.md")).expect("docs/architecture.md");
    let mut out: BTreeMap<String, Vec<(String, Vec<String>)>> = BTreeMap::new();
    for line in doc.lines() {
        let cells: Vec<&str> = line
            .trim()
            .trim_matches('|')
            .split('|')
            .map(str::trim)
            .collect();
        if cells.len() < 3 || !["edge", "station", "sim"].contains(&cells[0]) {
            continue;
        }
        let modules = cells[2]
            .split(',')
            .map(|m| m.trim().trim_matches('`').to_owned())
            .filter(|m| !m.is_empty())
            .collect();
        out.entry(cells[0].to_owned())
            .or_default()
            .push((cells[1].to_owned(), modules));
    }
    out
}

/// One source file: its module path below `src/` and its text without test modules.
struct Source {
    file: PathBuf,
    path: Vec<String>,
    text: String,
}

fn sources(crate_dir: &Path) -> Vec<Source> {
    let src = crate_dir.join("src");
    let mut out = Vec::new();
    let mut stack = vec![src.clone()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("a source folder") {
            let p = entry.expect("a folder entry").path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = p.strip_prefix(&src).expect("under src");
            let mut path: Vec<String> = rel
                .with_extension("")
                .iter()
                .map(|c| c.to_string_lossy().into_owned())
                .collect();
            if matches!(
                path.last().map(String::as_str),
                Some("mod" | "lib" | "main")
            ) {
                path.pop();
            }
            // Test-only modules (`tests.rs`, `testing.rs`) see everything by design.
            if path.iter().any(|c| c == "tests" || c == "testing") {
                continue;
            }
            let text = std::fs::read_to_string(&p).expect("a source file");
            let text = match text.find("#[cfg(test)]\nmod tests") {
                Some(cut) => text[..cut].to_owned(),
                None => text,
            };
            out.push(Source {
                file: p,
                path,
                text,
            });
        }
    }
    out
}

/// The module paths a text names as `crate::a::b…`, including `use crate::{a, b::c}`.
fn crate_paths(text: &str) -> Vec<Vec<String>> {
    let ident = |s: &str| -> Vec<String> {
        s.split("::")
            .map(|c| c.trim().to_owned())
            .take_while(|c| {
                !c.is_empty() && c.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
            })
            .collect()
    };
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().next_back();
        rest = &rest[i + "crate::".len()..];
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                let p = ident(item);
                if !p.is_empty() {
                    out.push(p);
                }
            }
        } else {
            let end = rest
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_' || c == ':'))
                .unwrap_or(rest.len());
            let p = ident(&rest[..end]);
            if !p.is_empty() {
                out.push(p);
            }
        }
    }
    out
}

fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    let reach: BTreeMap<&String, BTreeSet<&String>> = graph
        .keys()
        .map(|start| {
            let mut seen = BTreeSet::new();
            let mut stack: Vec<&String> = graph[start].iter().collect();
            while let Some(m) = stack.pop() {
                if seen.insert(m) {
                    stack.extend(graph.get(m).into_iter().flatten());
                }
            }
            (start, seen)
        })
        .collect();
    // A circle is the set of modules that reach each other; each is reported once.
    let mut placed: BTreeSet<String> = BTreeSet::new();
    let mut out = Vec::new();
    for (start, from_start) in &reach {
        if !from_start.contains(start) || placed.contains(*start) {
            continue;
        }
        let members: Vec<String> = from_start
            .iter()
            .filter(|m| reach.get(*m).is_some_and(|r| r.contains(start)))
            .map(|m| (*m).clone())
            .collect();
        placed.extend(members.iter().cloned());
        out.push(members);
    }
    out
}

#[test]
fn arrows_point_down_and_nothing_imports_in_a_circle() {
    let table = layers_from_doc();
    assert_eq!(
        table.keys().map(String::as_str).collect::<Vec<_>>(),
        ["edge", "sim", "station"],
        "docs/architecture.md has a layer table for each binary crate"
    );
    let mut faults = Vec::new();
    for (krate, layers) in &table {
        let rank: BTreeMap<&str, (usize, &str)> = layers
            .iter()
            .enumerate()
            .flat_map(|(i, (layer, mods))| {
                mods.iter().map(move |m| (m.as_str(), (i, layer.as_str())))
            })
            .collect();
        let srcs = sources(&root().join(krate));
        let mut top: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        let mut inner: BTreeMap<String, BTreeMap<String, BTreeSet<String>>> = BTreeMap::new();
        for s in &srcs {
            let Some(from) = s.path.first() else { continue };
            let Some(&(from_rank, from_layer)) = rank.get(from.as_str()) else {
                faults.push(format!(
                    "{krate}: module `{from}` ({}) is in no layer of docs/architecture.md",
                    s.file.display()
                ));
                continue;
            };
            top.entry(from.clone()).or_default();
            for p in crate_paths(&s.text) {
                let to = &p[0];
                if to == from {
                    // Within one top-level module: an arrow between its own children.
                    if let (Some(a), Some(b)) = (s.path.get(1), p.get(1))
                        && a != b
                    {
                        inner
                            .entry(from.clone())
                            .or_default()
                            .entry(a.clone())
                            .or_default()
                            .insert(b.clone());
                    }
                    continue;
                }
                match rank.get(to.as_str()) {
                    Some(&(to_rank, to_layer)) if to_rank > from_rank => faults.push(format!(
                        "{}: `{from}` ({from_layer}) uses `crate::{}` ({to_layer}), a layer above it",
                        s.file.display(),
                        p.join("::")
                    )),
                    Some(_) => {
                        top.entry(from.clone()).or_default().insert(to.clone());
                    }
                    None => {}
                }
            }
        }
        for c in circles(&top) {
            faults.push(format!(
                "{krate}: modules import in a circle: {}",
                c.join(" <-> ")
            ));
        }
        for (parent, graph) in &inner {
            for c in circles(graph) {
                faults.push(format!(
                    "{krate}: modules of `{parent}` import in a circle: {}",
                    c.join(" <-> ")
                ));
            }
        }
    }
    assert!(faults.is_empty(), "{}", faults.join("\n"));
}

#[test]
fn the_edge_core_touches_no_sockets_files_threads_or_zenoh() {
    let forbidden = ["std::net", "std::fs", "std::thread", "zenoh", "tokio"];
    let hits: Vec<String> = sources(&root().join("edge"))
        .iter()
        .filter(|s| s.path.first().is_some_and(|m| m == "core"))
        .flat_map(|s| {
            forbidden
                .iter()
                .filter(|f| s.text.contains(**f))
                .map(move |f| format!("{}: {f}", s.file.display()))
        })
        .collect();
    assert!(hits.is_empty(), "{}", hits.join("\n"));
}

#[test]
fn the_reader_sees_upward_arrows_and_circles() {
    let text = "use crate::{model::mirror::EdgeMirror, ui};\nlet x = crate::link::session::lock(&m);\n// $crate::no\n";
    assert_eq!(
        crate_paths(text),
        [
            vec!["model".to_owned(), "mirror".into(), "EdgeMirror".into()],
            vec!["ui".to_owned()],
            vec!["link".to_owned(), "session".into(), "lock".into()],
        ]
    );
    let graph: BTreeMap<String, BTreeSet<String>> = [
        ("a", vec!["b"]),
        ("b", vec!["c"]),
        ("c", vec!["a"]),
        ("d", vec!["a"]),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v.into_iter().map(str::to_owned).collect()))
    .collect();
    assert_eq!(
        circles(&graph),
        [vec!["a".to_owned(), "b".into(), "c".into()]]
    );
}
