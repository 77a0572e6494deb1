//! No import circles: within each crate of the workspace, the graph of which source file uses
//! which (every `use` item and every `crate::`/`super::`/`self::` path in code, tests included)
//! must have no cycle, and no file outside `transport/` may name iceoryx2. Run
//! `scripts/import-circles` to print the circles and the layers.
//!
//! A file's use of its own ancestor modules (`super::X` in a child, a parent's `mod` and
//! `pub use child::X`) is the module tree itself, not an import, and is not counted. Paths into
//! other crates are not counted either: Cargo already forbids circles between crates.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The source folders of the workspace's crates (`members` of the root `Cargo.toml`).
fn crate_sources(root: &Path) -> Vec<String> {
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).expect("the root Cargo.toml");
    let line = manifest
        .lines()
        .find(|l| l.trim_start().starts_with("members"))
        .expect("a members line in the root Cargo.toml");
    line.split('"')
        .skip(1)
        .step_by(2)
        .map(|member| format!("{member}/src"))
        .collect()
}

/// A module path inside one crate (`[]` is the crate root).
type ModPath = Vec<String>;

/// One source file: its module path and its text with comments, strings and chars blanked.
struct SourceFile {
    path: PathBuf,
    module: ModPath,
    code: String,
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the services package has a parent folder")
        .to_path_buf()
}

/// The module path of a file under `src` (`lib.rs`/`main.rs` are the root, `a/mod.rs` is `a`).
fn module_of(src: &Path, file: &Path) -> ModPath {
    let rel = file.strip_prefix(src).expect("file under src");
    let mut parts: ModPath = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().expect("a file name");
    let stem = last.trim_end_matches(".rs");
    let at_root = parts.is_empty() && (stem == "lib" || stem == "main");
    if stem != "mod" && !at_root {
        parts.push(stem.to_string());
    }
    parts
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .map(|e| e.expect("a folder entry").path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
}

/// Blanks comments, string literals and char literals (keeping line breaks), so that braces and
/// paths inside them count for nothing.
fn blank_non_code(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    let blank = |out: &mut Vec<u8>, c: u8| out.push(if c == b'\n' { b'\n' } else { b' ' });
    while i < b.len() {
        let c = b[i];
        if c == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                blank(&mut out, b[i]);
                i += 1;
            }
        } else if c == b'/' && b.get(i + 1) == Some(&b'*') {
            let mut depth = 0;
            while i < b.len() {
                if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
                    depth += 1;
                    out.extend_from_slice(b"  ");
                    i += 2;
                } else if b[i] == b'*' && b.get(i + 1) == Some(&b'/') {
                    depth -= 1;
                    out.extend_from_slice(b"  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
        } else if c == b'r'
            && (b.get(i + 1) == Some(&b'"') || b.get(i + 1) == Some(&b'#'))
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'))
        {
            // A raw string r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while b.get(j) == Some(&b'#') {
                hashes += 1;
                j += 1;
            }
            if b.get(j) != Some(&b'"') {
                out.push(c);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= b.len() {
                    break;
                }
                if b[j] == b'"' && (0..hashes).all(|h| b.get(j + 1 + h) == Some(&b'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            for &x in &b[i..j.min(b.len())] {
                blank(&mut out, x);
            }
            i = j;
        } else if c == b'"' {
            blank(&mut out, c);
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    blank(&mut out, b[i]);
                    i += 1;
                }
                if i < b.len() {
                    blank(&mut out, b[i]);
                    i += 1;
                }
            }
            if i < b.len() {
                blank(&mut out, b[i]);
                i += 1;
            }
        } else if c == b'\'' {
            // A char literal ('x', '\n', '\u{..}'), or else a lifetime or label.
            let end = if b.get(i + 1) == Some(&b'\\') {
                (i + 2..b.len().min(i + 12)).find(|&j| b[j] == b'\'')
            } else {
                let ch_len = text[i + 1..].chars().next().map_or(1, char::len_utf8);
                (b.get(i + 1 + ch_len) == Some(&b'\'')).then_some(i + 1 + ch_len)
            };
            match end {
                Some(end) => {
                    for &x in &b[i..=end] {
                        blank(&mut out, x);
                    }
                    i = end + 1;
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
    String::from_utf8_lossy(&out).into_owned()
}

fn is_ident_byte(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// Expands a use tree (`a::{b, c::{d, self}}`) into its paths, each as segments.
fn expand_use_tree(tree: &str) -> Vec<Vec<String>> {
    fn split_top(s: &str) -> Vec<&str> {
        let mut parts = Vec::new();
        let mut depth = 0;
        let mut start = 0;
        for (i, c) in s.char_indices() {
            match c {
                '{' => depth += 1,
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    parts.push(&s[start..i]);
                    start = i + 1;
                }
                _ => {}
            }
        }
        parts.push(&s[start..]);
        parts
    }
    fn walk(prefix: &[String], tree: &str, out: &mut Vec<Vec<String>>) {
        let tree = tree.trim();
        if tree.is_empty() {
            return;
        }
        if let Some(open) = tree.find('{') {
            let head = tree[..open].trim().trim_end_matches("::");
            let mut base = prefix.to_vec();
            base.extend(
                head.split("::")
                    .map(str::trim)
                    .filter(|s| !s.is_empty())
                    .map(String::from),
            );
            let close = tree.rfind('}').unwrap_or(tree.len());
            for part in split_top(&tree[open + 1..close]) {
                walk(&base, part, out);
            }
        } else {
            let tree = tree.split(" as ").next().unwrap_or(tree);
            let mut path = prefix.to_vec();
            for seg in tree.split("::").map(str::trim) {
                if seg == "self" && !path.is_empty() {
                    continue;
                }
                if seg != "*" && !seg.is_empty() {
                    path.push(seg.to_string());
                }
            }
            out.push(path);
        }
    }
    let mut out = Vec::new();
    walk(&[], tree, &mut out);
    out
}

/// What a file's code names: every path in use trees and every `crate::`, `super::` or `self::`
/// path in code, each with the inline module (`mod m { ... }`) it appears in, relative to the
/// file; and the child modules it declares test-only (`#[cfg(test)] mod tests;`). Paths in
/// test-only code (`#[cfg(test)]` items) are left out: tests may use what they check against.
struct Named {
    paths: Vec<(ModPath, Vec<String>)>,
    test_children: BTreeSet<String>,
}

fn named_paths(code: &str) -> Named {
    let b = code.as_bytes();
    let mut named = Named {
        paths: Vec::new(),
        test_children: BTreeSet::new(),
    };
    // Inline modules open at a brace depth; the stack holds (name, depth inside, test-only).
    let mut inline: Vec<(String, usize, bool)> = Vec::new();
    let mut depth = 0usize;
    let mut pending_mod: Option<String> = None;
    // Set by `#[cfg(test)]`, for the item that follows; a test-only item's braces are skipped.
    let mut pending_test = false;
    let mut skip_to_depth: Option<usize> = None;
    let mut i = 0;
    let word_at = |i: usize, w: &str| {
        code[i..].starts_with(w)
            && (i == 0 || !is_ident_byte(b[i - 1]))
            && b.get(i + w.len()).is_none_or(|&c| !is_ident_byte(c))
    };
    let current = |inline: &[(String, usize, bool)]| -> ModPath {
        inline.iter().map(|(n, _, _)| n.clone()).collect()
    };
    while i < b.len() {
        let c = b[i];
        if let Some(d) = skip_to_depth {
            // Inside a test-only item: count braces only.
            if c == b'{' {
                depth += 1;
            } else if c == b'}' {
                depth -= 1;
                if depth == d {
                    skip_to_depth = None;
                }
            } else if c == b';' && depth == d {
                skip_to_depth = None;
            }
            i += 1;
            continue;
        }
        if code[i..].starts_with("#[cfg(test)]") {
            pending_test = true;
            i += "#[cfg(test)]".len();
            continue;
        }
        if c == b'#' {
            // Another attribute: skip it whole, keeping any pending `cfg(test)`.
            let mut d = 0;
            while i < b.len() {
                match b[i] {
                    b'[' => d += 1,
                    b']' => {
                        d -= 1;
                        if d == 0 {
                            i += 1;
                            break;
                        }
                    }
                    _ => {}
                }
                i += 1;
            }
            continue;
        }
        if c == b'{' {
            depth += 1;
            if let Some(name) = pending_mod.take() {
                inline.push((name, depth, false));
            }
            i += 1;
        } else if c == b'}' {
            if inline.last().is_some_and(|(_, d, _)| *d == depth) {
                inline.pop();
            }
            depth = depth.saturating_sub(1);
            i += 1;
        } else if c == b';' {
            pending_mod = None;
            i += 1;
        } else if pending_test && is_ident_byte(c) {
            // The test-only item: a declared file module is remembered, anything else skipped.
            pending_test = false;
            let rest = &code[i..];
            let mut words = rest.split(|ch: char| !(ch.is_alphanumeric() || ch == '_'));
            let first = words.find(|w| !w.is_empty()).unwrap_or("");
            if first == "mod" || (first == "pub" && rest.contains("mod")) {
                let after_mod = &rest[rest.find("mod").map_or(0, |m| m + 3)..];
                let name: String = after_mod
                    .trim_start()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                let end = after_mod.find(['{', ';']).unwrap_or(0);
                if after_mod.as_bytes().get(end) == Some(&b';') {
                    named.test_children.insert(name);
                }
            }
            skip_to_depth = Some(depth);
        } else if word_at(i, "mod") {
            let rest = &code[i + 3..];
            let name: String = rest
                .trim_start()
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            pending_mod = Some(name);
            i += 3;
        } else if word_at(i, "use") {
            let end = code[i..].find(';').map_or(b.len(), |e| i + e);
            let here = current(&inline);
            for path in expand_use_tree(&code[i + 3..end]) {
                named.paths.push((here.clone(), path));
            }
            i = end;
        } else if word_at(i, "crate") || word_at(i, "super") || word_at(i, "self") {
            let mut j = i;
            let mut segs = Vec::new();
            loop {
                let start = j;
                while j < b.len() && is_ident_byte(b[j]) {
                    j += 1;
                }
                if start == j {
                    break;
                }
                segs.push(code[start..j].to_string());
                if code[j..].starts_with("::") && b.get(j + 2).is_some_and(|&c| is_ident_byte(c)) {
                    j += 2;
                } else {
                    break;
                }
            }
            if segs.len() > 1 {
                named.paths.push((current(&inline), segs));
            }
            i = j.max(i + 1);
        } else if is_ident_byte(c) {
            while i < b.len() && is_ident_byte(b[i]) {
                i += 1;
            }
        } else {
            i += 1;
        }
    }
    named
}

/// The absolute module path a named path starts from, or `None` for another crate.
fn resolve(
    from: &ModPath,
    path: &[String],
    children: &BTreeMap<ModPath, BTreeSet<String>>,
) -> Option<Vec<String>> {
    let mut base: ModPath = match path.first().map(String::as_str) {
        Some("crate") => Vec::new(),
        Some("super") | Some("self") => from.clone(),
        Some(first) => {
            // A 2018 relative path: a child module of the current module, or another crate.
            let kids = children.get(from)?;
            if !kids.contains(first) {
                return None;
            }
            from.clone()
        }
        None => return None,
    };
    let mut rest = path;
    if path.first().is_some_and(|s| s == "crate" || s == "self") {
        rest = &path[1..];
    } else if path.first().is_some_and(|s| s == "super") {
        let mut r = path;
        while r.first().is_some_and(|s| s == "super") {
            base.pop();
            r = &r[1..];
        }
        rest = r;
    }
    base.extend(rest.iter().cloned());
    Some(base)
}

/// The longest prefix of `path` that is a module with its own file.
fn file_module(path: &[String], modules: &BTreeSet<ModPath>) -> Option<ModPath> {
    (0..=path.len())
        .rev()
        .map(|n| path[..n].to_vec())
        .find(|p| modules.contains(p))
}

/// The file-to-file use graph of one crate: for each file, the files it uses.
fn crate_graph(src: &Path) -> (Vec<SourceFile>, BTreeMap<usize, BTreeSet<usize>>) {
    let mut paths = Vec::new();
    rust_files(src, &mut paths);
    let files: Vec<SourceFile> = paths
        .into_iter()
        .filter(|p| !(p.ends_with("main.rs") && src.join("lib.rs").exists()))
        .map(|path| {
            let text = std::fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
            SourceFile {
                module: module_of(src, &path),
                code: blank_non_code(&text),
                path,
            }
        })
        .collect();
    let named: Vec<Named> = files.iter().map(|f| named_paths(&f.code)).collect();
    // Files declared `#[cfg(test)] mod x;` (and everything under them) are test code.
    let test_modules: Vec<ModPath> = files
        .iter()
        .zip(&named)
        .flat_map(|(f, n)| {
            n.test_children.iter().map(|c| {
                let mut m = f.module.clone();
                m.push(c.clone());
                m
            })
        })
        .collect();
    let (files, named): (Vec<SourceFile>, Vec<Named>) = files
        .into_iter()
        .zip(named)
        .filter(|(f, _)| !test_modules.iter().any(|t| f.module.starts_with(t)))
        .unzip();
    let modules: BTreeSet<ModPath> = files.iter().map(|f| f.module.clone()).collect();
    let mut children: BTreeMap<ModPath, BTreeSet<String>> = BTreeMap::new();
    for m in &modules {
        if let Some((last, parent)) = m.split_last() {
            children
                .entry(parent.to_vec())
                .or_default()
                .insert(last.clone());
        }
    }
    let index: BTreeMap<ModPath, usize> = files
        .iter()
        .enumerate()
        .map(|(i, f)| (f.module.clone(), i))
        .collect();
    let mut edges: BTreeMap<usize, BTreeSet<usize>> = BTreeMap::new();
    for (i, (f, n)) in files.iter().zip(&named).enumerate() {
        for (inline, path) in n.paths.iter().cloned() {
            let mut from = f.module.clone();
            from.extend(inline);
            let Some(abs) = resolve(&from, &path, &children) else {
                continue;
            };
            let Some(target) = file_module(&abs, &modules) else {
                continue;
            };
            // A module and its ancestors are one tree, not an import.
            if target.starts_with(&f.module) || f.module.starts_with(&target) {
                continue;
            }
            edges.entry(i).or_default().insert(index[&target]);
        }
    }
    (files, edges)
}

/// The strongly connected components with more than one file (Tarjan's algorithm).
fn circles(n: usize, edges: &BTreeMap<usize, BTreeSet<usize>>) -> Vec<Vec<usize>> {
    struct State<'a> {
        edges: &'a BTreeMap<usize, BTreeSet<usize>>,
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        on_stack: Vec<bool>,
        stack: Vec<usize>,
        next: usize,
        out: Vec<Vec<usize>>,
    }
    fn visit(s: &mut State, v: usize) {
        s.index[v] = Some(s.next);
        s.low[v] = s.next;
        s.next += 1;
        s.stack.push(v);
        s.on_stack[v] = true;
        let targets: Vec<usize> = s.edges.get(&v).into_iter().flatten().copied().collect();
        for w in targets {
            match s.index[w] {
                None => {
                    visit(s, w);
                    s.low[v] = s.low[v].min(s.low[w]);
                }
                Some(iw) if s.on_stack[w] => s.low[v] = s.low[v].min(iw),
                Some(_) => {}
            }
        }
        if Some(s.low[v]) == s.index[v] {
            let mut component = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on_stack[w] = false;
                component.push(w);
                if w == v {
                    break;
                }
            }
            if component.len() > 1 {
                component.sort();
                s.out.push(component);
            }
        }
    }
    let mut s = State {
        edges,
        index: vec![None; n],
        low: vec![0; n],
        on_stack: vec![false; n],
        stack: Vec::new(),
        next: 0,
        out: Vec::new(),
    };
    for v in 0..n {
        if s.index[v].is_none() {
            visit(&mut s, v);
        }
    }
    s.out
}

/// The layer of each file: 0 for a file that uses no other file, else one above its highest use.
fn layers(n: usize, edges: &BTreeMap<usize, BTreeSet<usize>>) -> Vec<usize> {
    fn layer(v: usize, e: &BTreeMap<usize, BTreeSet<usize>>, memo: &mut [Option<usize>]) -> usize {
        if let Some(l) = memo[v] {
            return l;
        }
        memo[v] = Some(0);
        let l = e
            .get(&v)
            .into_iter()
            .flatten()
            .map(|&w| layer(w, e, memo) + 1)
            .max()
            .unwrap_or(0);
        memo[v] = Some(l);
        l
    }
    let mut memo = vec![None; n];
    (0..n).map(|v| layer(v, edges, &mut memo)).collect()
}

#[test]
fn no_import_circles_in_any_crate() {
    let root = repo_root();
    let verbose = std::env::var_os("IMSL_IMPORT_LAYERS").is_some();
    let mut report = String::new();
    for krate in crate_sources(&root) {
        let src = root.join(&krate);
        let (files, edges) = crate_graph(&src);
        let name = |i: usize| {
            files[i]
                .path
                .strip_prefix(&root)
                .unwrap_or(&files[i].path)
                .display()
                .to_string()
        };
        let found = circles(files.len(), &edges);
        let clean = found.is_empty();
        for component in found {
            report.push_str(&format!("circle in {krate}:\n"));
            for &v in &component {
                let uses: Vec<String> = edges[&v]
                    .iter()
                    .filter(|w| component.contains(w))
                    .map(|&w| name(w))
                    .collect();
                report.push_str(&format!("  {} uses {}\n", name(v), uses.join(", ")));
            }
        }
        if verbose && clean {
            let layer = layers(files.len(), &edges);
            let mut order: Vec<usize> = (0..files.len()).collect();
            order.sort_by_key(|&v| (layer[v], name(v)));
            println!(
                "{krate}: {} files, {} uses",
                files.len(),
                edges.values().map(BTreeSet::len).sum::<usize>()
            );
            for v in order {
                println!("  layer {:2}  {}", layer[v], name(v));
            }
        }
    }
    assert!(report.is_empty(), "import circles found:\n{report}");
}

#[test]
fn the_checker_finds_a_circle_and_resolves_paths() {
    let tree = expand_use_tree(" crate::{a::{b, self}, c::D as E, g::*}");
    assert_eq!(
        tree,
        vec![
            vec!["crate", "a", "b"],
            vec!["crate", "a"],
            vec!["crate", "c", "D"],
            vec!["crate", "g"],
        ]
    );
    let code = blank_non_code(
        "let s = \"crate::x::y {\"; // crate::z\nmod inner { use super::q; }\n\
         #[cfg(test)]\nmod tests { use crate::r; }\n#[cfg(test)]\nmod more;\nfn f() { crate::t::u(); }",
    );
    let named = named_paths(&code);
    let paths: Vec<(ModPath, Vec<&str>)> = named
        .paths
        .iter()
        .map(|(m, p)| (m.clone(), p.iter().map(String::as_str).collect()))
        .collect();
    assert_eq!(
        paths,
        vec![
            (vec!["inner".to_string()], vec!["super", "q"]),
            (vec![], vec!["crate", "t", "u"]),
        ]
    );
    assert_eq!(named.test_children, BTreeSet::from(["more".to_string()]));
    let mut edges = BTreeMap::new();
    edges.insert(0, BTreeSet::from([1]));
    edges.insert(1, BTreeSet::from([2]));
    edges.insert(2, BTreeSet::from([0]));
    edges.insert(3, BTreeSet::from([0]));
    assert_eq!(circles(4, &edges), vec![vec![0, 1, 2]]);
    assert_eq!(
        layers(
            3,
            &BTreeMap::from([(0, BTreeSet::from([1])), (1, BTreeSet::from([2]))])
        ),
        vec![2, 1, 0]
    );
}

#[test]
fn iceoryx2_is_named_only_in_the_transport() {
    // Cargo keeps iceoryx2 out of every other crate's [dependencies]; `services` has it as a
    // dev-dependency for the benches that measure raw iceoryx2, so its sources and tests are
    // checked here. The transport bench (which the pipeline bench includes) is the only file
    // outside transport/ allowed to name it.
    let root = repo_root();
    let allowed = [root.join("benches/transport.rs")];
    let mut files = Vec::new();
    for dir in crate_sources(&root)
        .into_iter()
        .filter(|src| !src.starts_with("transport/"))
        .chain(["tests".to_string(), "benches".to_string()])
    {
        rust_files(&root.join(dir), &mut files);
    }
    let offenders: Vec<String> = files
        .iter()
        .filter(|f| !allowed.contains(f))
        .filter(|f| {
            let code = blank_non_code(&std::fs::read_to_string(f).expect("a source file"));
            code.contains("iceoryx2::") || code.contains("iceoryx2_bb")
        })
        .map(|f| f.strip_prefix(&root).unwrap_or(f).display().to_string())
        .collect();
    assert!(
        offenders.is_empty(),
        "files outside transport/ name iceoryx2: {offenders:?}"
    );
}

#[test]
fn zenoh_is_named_only_in_the_bridge() {
    // Only bridge/ depends on zenoh (Cargo enforces it for [dependencies]); this keeps the
    // other crates' sources, the end-to-end tests and the benches free of it too.
    let root = repo_root();
    let mut files = Vec::new();
    for dir in crate_sources(&root)
        .into_iter()
        .filter(|src| !src.starts_with("bridge/"))
        .chain(["tests".to_string(), "benches".to_string()])
    {
        rust_files(&root.join(dir), &mut files);
    }
    let offenders: Vec<String> = files
        .iter()
        .filter(|f| {
            let code = blank_non_code(&std::fs::read_to_string(f).expect("a source file"));
            code.contains("zenoh::")
        })
        .map(|f| f.strip_prefix(&root).unwrap_or(f).display().to_string())
        .collect();
    assert!(
        offenders.is_empty(),
        "files outside bridge/ name zenoh: {offenders:?}"
    );
}
