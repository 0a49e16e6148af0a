//! No circle between files (docs/ARCHITECTURE.md, "The crates"): within a crate, no two
//! source files import each other, directly or round a longer loop. A file is read for the
//! modules it names (`use crate::a::..`, `crate::a::` paths, `super::` and `self::` resolved
//! to module paths, and a child module named bare); each name goes to the file that defines
//! the longest module prefix of it. A file and its inline modules (`mod tests { .. }`) are one
//! file; declaring a child (`mod x;`) and re-exporting from it (`pub use x::..`) are not uses,
//! so a child using its parent is a circle only when the parent also uses the child.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::facts::{FileFacts, facts};

/// The files of one crate tree: each module path, the file that defines it.
struct Tree {
    /// Module path (inline modules included) to the file that holds it.
    modules: BTreeMap<Vec<String>, PathBuf>,
    /// File to its own module path and what it says.
    files: BTreeMap<PathBuf, (Vec<String>, FileFacts)>,
}

/// Walks the crate tree from `root` through its `mod x;` declarations. `sources` holds
/// every file by its path (relative to anything, as long as it is consistent).
fn tree(sources: &BTreeMap<PathBuf, String>, root: &Path) -> Tree {
    let mut tree = Tree {
        modules: BTreeMap::new(),
        files: BTreeMap::new(),
    };
    let mut todo = vec![(root.to_path_buf(), Vec::<String>::new(), true)];
    while let Some((file, module, owns_dir)) = todo.pop() {
        let Some(src) = sources.get(&file) else {
            continue;
        };
        if tree.files.contains_key(&file) {
            continue;
        }
        let here = file.parent().unwrap_or(Path::new("")).to_path_buf();
        // Where children live: beside a root or mod.rs; in a folder named for any other file.
        let child_dir = if owns_dir {
            here.clone()
        } else {
            here.join(file.file_stem().unwrap_or_default())
        };
        let f = facts(src);
        tree.modules.insert(module.clone(), file.clone());
        for inner in &f.inline {
            tree.modules
                .insert([module.clone(), inner.clone()].concat(), file.clone());
        }
        for (scope, name, path) in &f.decls {
            let child = [module.clone(), scope.clone(), vec![name.clone()]].concat();
            let dir = scope.iter().fold(child_dir.clone(), |d, s| d.join(s));
            match path {
                Some(p) if scope.is_empty() => {
                    let is_mod_rs = p.ends_with("mod.rs");
                    todo.push((here.join(p), child, is_mod_rs));
                }
                Some(p) => todo.push((dir.join(p), child, p.ends_with("mod.rs"))),
                None => {
                    let flat = dir.join(format!("{name}.rs"));
                    if sources.contains_key(&flat) {
                        todo.push((flat, child, false));
                    } else {
                        todo.push((dir.join(name).join("mod.rs"), child, true));
                    }
                }
            }
        }
        tree.files.insert(file, (module, f));
    }
    tree
}

/// The absolute module path a use names, or None when it is outside the crate (std, another
/// crate) or above its root.
fn resolve(tree: &Tree, here: &[String], path: &[String]) -> Option<Vec<String>> {
    let (mut at, rest) = match path.first().map(String::as_str) {
        Some("crate") => (Vec::new(), &path[1..]),
        Some("self") => (here.to_vec(), &path[1..]),
        Some("super") => {
            let mut at = here.to_vec();
            let mut k = 0;
            while path.get(k).map(String::as_str) == Some("super") {
                at.pop()?;
                k += 1;
            }
            (at, &path[k..])
        }
        Some(first) => {
            let child = [here.to_vec(), vec![first.to_string()]].concat();
            if !tree.modules.contains_key(&child) {
                return None;
            }
            (here.to_vec(), path)
        }
        None => return None,
    };
    at.extend(rest.iter().cloned());
    Some(at)
}

/// The file that defines the longest module prefix of `path`.
fn file_of<'a>(tree: &'a Tree, path: &[String]) -> Option<&'a PathBuf> {
    (0..=path.len())
        .rev()
        .find_map(|n| tree.modules.get(&path[..n]))
}

/// Every use of one file by another in the tree: (user, used) to the first line of the use.
fn edges(tree: &Tree) -> BTreeMap<(PathBuf, PathBuf), usize> {
    let mut out = BTreeMap::new();
    for (file, (module, f)) in &tree.files {
        for u in &f.uses {
            let here = [module.clone(), u.scope.clone()].concat();
            let Some(target) = resolve(tree, &here, &u.path) else {
                continue;
            };
            if u.reexport && target.starts_with(module) {
                continue;
            }
            let Some(to) = file_of(tree, &target) else {
                continue;
            };
            if to != file {
                out.entry((file.clone(), to.clone())).or_insert(u.line);
            }
        }
    }
    out
}

/// The circles: each group of files that reach one another through uses, described with
/// the uses inside it as `a.rs:12 uses b.rs`.
fn circles(edges: &BTreeMap<(PathBuf, PathBuf), usize>) -> Vec<String> {
    let mut next: BTreeMap<&PathBuf, Vec<&PathBuf>> = BTreeMap::new();
    for (a, b) in edges.keys() {
        next.entry(a).or_default().push(b);
    }
    let reach = |from: &PathBuf| -> BTreeSet<&PathBuf> {
        let mut seen = BTreeSet::new();
        let mut todo: Vec<&PathBuf> = next.get(from).cloned().unwrap_or_default();
        while let Some(f) = todo.pop() {
            if seen.insert(f) {
                todo.extend(next.get(f).cloned().unwrap_or_default());
            }
        }
        seen
    };
    let reaches: BTreeMap<&PathBuf, BTreeSet<&PathBuf>> =
        next.keys().map(|f| (*f, reach(f))).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for (f, r) in &reaches {
        if done.contains(f) || !r.contains(f) {
            continue;
        }
        let group: BTreeSet<&PathBuf> = r
            .iter()
            .filter(|g| reaches.get(*g).is_some_and(|rg| rg.contains(f)))
            .copied()
            .collect();
        done.extend(group.iter().copied());
        let inside: Vec<String> = edges
            .iter()
            .filter(|((a, b), _)| group.contains(a) && group.contains(b))
            .map(|((a, b), line)| format!("{}:{line} uses {}", a.display(), b.display()))
            .collect();
        out.push(inside.join(", "));
    }
    out
}

/// The crate roots under `src`: lib.rs, main.rs, and each binary in bin/.
fn roots(sources: &BTreeMap<PathBuf, String>, src: &Path) -> Vec<PathBuf> {
    sources
        .keys()
        .filter(|p| {
            p == &&src.join("lib.rs")
                || p == &&src.join("main.rs")
                || p.parent() == Some(&src.join("bin"))
                || (p.ends_with("main.rs")
                    && p.parent().and_then(Path::parent) == Some(&src.join("bin")))
        })
        .cloned()
        .collect()
}

/// The circles among the files under `src` (a crate's src/ folder), every crate tree in it
/// (library and binaries) on its own.
pub fn in_crate(src: &Path, root: &Path) -> Vec<String> {
    let mut sources = BTreeMap::new();
    let mut todo = vec![src.to_path_buf()];
    while let Some(dir) = todo.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p.strip_prefix(root).unwrap_or(&p).to_path_buf();
                sources.insert(rel, std::fs::read_to_string(&p).unwrap());
            }
        }
    }
    let src = src.strip_prefix(root).unwrap_or(src).to_path_buf();
    roots(&sources, &src)
        .iter()
        .flat_map(|r| circles(&edges(&tree(&sources, r))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crate_of(files: &[(&str, &str)]) -> Vec<String> {
        let sources: BTreeMap<PathBuf, String> = files
            .iter()
            .map(|(p, s)| (PathBuf::from(p), s.to_string()))
            .collect();
        roots(&sources, Path::new("src"))
            .iter()
            .flat_map(|r| circles(&edges(&tree(&sources, r))))
            .collect()
    }

    #[test]
    fn two_files_using_each_other_are_named() {
        let found = crate_of(&[
            ("src/lib.rs", "mod a;\nmod b;"),
            ("src/a.rs", "use crate::b::B;\npub struct A;"),
            (
                "src/b.rs",
                "pub struct B;\nfn f() -> crate::a::A { todo!() }",
            ),
        ]);
        assert_eq!(
            found,
            ["src/a.rs:1 uses src/b.rs, src/b.rs:2 uses src/a.rs"]
        );
    }

    #[test]
    fn a_longer_loop_is_one_circle() {
        let found = crate_of(&[
            ("src/main.rs", "mod a;\nmod b;\nmod c;"),
            ("src/a.rs", "use crate::b::B;"),
            ("src/b.rs", "use crate::c::C;"),
            ("src/c.rs", "use crate::a::A;"),
        ]);
        assert_eq!(found.len(), 1, "{found:?}");
        for f in ["src/a.rs:1 uses src/b.rs", "src/c.rs:1 uses src/a.rs"] {
            assert!(found[0].contains(f), "{found:?}");
        }
    }

    #[test]
    fn parents_children_and_tests_are_no_circle() {
        // A parent that declares and re-exports its children; children that use their
        // parent and siblings through super; a test child file using its parent; an inline
        // test module using its own file.
        let found = crate_of(&[
            (
                "src/lib.rs",
                "pub mod study;\npub mod codec;\npub use codec::Encoding;\npub struct Top;\n\
                 #[cfg(test)] mod tests { use super::*; }",
            ),
            ("src/codec.rs", "use crate::Top;\n#[cfg(test)]\nmod tests;"),
            (
                "src/codec/tests.rs",
                "use super::*;\nuse crate::study::sim::Run;",
            ),
            (
                "src/study/mod.rs",
                "pub mod sim;\npub mod detect;\nuse sim::Run;",
            ),
            ("src/study/sim.rs", "use super::detect::Ball;"),
            ("src/study/detect.rs", "pub struct Ball;"),
        ]);
        assert!(found.is_empty(), "{found:?}");
    }

    #[test]
    fn a_child_and_a_parent_using_each_other_are_a_circle() {
        // study/mod.rs uses sim's Run by a bare child path; sim uses a helper of its parent.
        let found = crate_of(&[
            ("src/main.rs", "mod study;"),
            (
                "src/study/mod.rs",
                "mod sim;\nfn helper() {}\nfn run() { sim::Run::go(); }",
            ),
            (
                "src/study/sim.rs",
                "pub struct Run;\nfn f() { super::helper(); }",
            ),
        ]);
        assert_eq!(
            found,
            ["src/study/mod.rs:3 uses src/study/sim.rs, src/study/sim.rs:2 uses src/study/mod.rs"]
        );
    }

    #[test]
    fn a_path_attribute_is_followed_and_its_super_is_its_declarer() {
        let found = crate_of(&[
            ("src/lib.rs", "mod store;"),
            (
                "src/store.rs",
                "pub fn read() {}\n#[cfg(test)]\n#[path = \"store_fuzz.rs\"]\nmod fuzz;",
            ),
            (
                "src/store_fuzz.rs",
                "use super::read;\nuse crate::store::read as r;",
            ),
        ]);
        assert!(found.is_empty(), "{found:?}");
        let found = crate_of(&[
            ("src/lib.rs", "mod store;"),
            (
                "src/store.rs",
                "#[path = \"store_fuzz.rs\"]\nmod fuzz;\nuse fuzz::gen;\npub fn read() {}",
            ),
            ("src/store_fuzz.rs", "use super::read;\npub fn gen() {}"),
        ]);
        assert_eq!(found.len(), 1, "{found:?}");
    }
}
