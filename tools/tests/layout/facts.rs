//! What one Rust file says about modules: the children it declares (`mod x;`, with a
//! `#[path]`), its inline modules, and every module path it names, in `use` trees or in
//! code (docs/ARCHITECTURE.md, "The crates": no circle between files).

use super::lex::{Tok, Token, ident, is, is_sep, lex};

/// What one file says about modules.
#[derive(Debug, Default)]
pub struct FileFacts {
    /// `mod x;`: the inline modules around it, its name, its `#[path]` if any.
    pub decls: Vec<(Vec<String>, String, Option<String>)>,
    /// `mod x { .. }`: the inline modules around it and its name.
    pub inline: Vec<Vec<String>>,
    /// The paths it names, each with the inline modules around it.
    pub uses: Vec<Use>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Use {
    pub scope: Vec<String>,
    pub path: Vec<String>,
    pub line: usize,
    /// A `pub use`: a re-export, which is no use when it names a descendant.
    pub reexport: bool,
}

/// Reads the module declarations, inline modules and named paths of one file.
pub fn facts(src: &str) -> FileFacts {
    let t = lex(src);
    let mut f = FileFacts::default();
    // One entry per open brace: the inline module it opens, if any.
    let mut braces: Vec<Option<String>> = Vec::new();
    let scope = |b: &[Option<String>]| -> Vec<String> { b.iter().flatten().cloned().collect() };
    let mut i = 0;
    while i < t.len() {
        match &t[i].tok {
            Tok::Punct('{') => braces.push(None),
            Tok::Punct('}') => {
                braces.pop();
            }
            Tok::Ident(w) if w == "mod" => {
                if let Some(name) = ident(t.get(i + 1)) {
                    if is(t.get(i + 2), ';') {
                        f.decls
                            .push((scope(&braces), name.to_string(), path_attr(&t, i)));
                        i += 3;
                        continue;
                    }
                    if is(t.get(i + 2), '{') {
                        braces.push(Some(name.to_string()));
                        f.inline.push(scope(&braces));
                        i += 3;
                        continue;
                    }
                }
            }
            Tok::Ident(w) if w == "use" && !is(t.get(i + 1), '<') => {
                let reexport = visibility_before(&t, i);
                let line = t[i].line;
                let mut paths = Vec::new();
                let mut j = i + 1;
                use_tree(&t, &mut j, Vec::new(), &mut paths);
                while j < t.len() && !is(t.get(j), ';') {
                    j += 1;
                }
                for path in paths {
                    f.uses.push(Use {
                        scope: scope(&braces),
                        path,
                        line,
                        reexport,
                    });
                }
                i = j + 1;
                continue;
            }
            Tok::Ident(first) if is_sep(t.get(i + 1)) => {
                // Not the middle of a path, not `$crate`, not `pub(in crate::a)`.
                let prev = t.get(i.wrapping_sub(1));
                let in_visibility = ident(prev) == Some("in") && is(t.get(i.wrapping_sub(2)), '(');
                let starts = !is_sep(prev) && !is(prev, '$') && !in_visibility;
                if starts {
                    let line = t[i].line;
                    let mut path = vec![first.clone()];
                    let mut j = i + 1;
                    while is_sep(t.get(j)) {
                        match ident(t.get(j + 1)) {
                            Some(s) => path.push(s.to_string()),
                            None => break,
                        }
                        j += 2;
                    }
                    f.uses.push(Use {
                        scope: scope(&braces),
                        path,
                        line,
                        reexport: false,
                    });
                    i = j;
                    continue;
                }
            }
            _ => {}
        }
        i += 1;
    }
    f
}

/// Whether the `use` at `i` is `pub` or `pub(..)`.
fn visibility_before(t: &[Token], i: usize) -> bool {
    if i == 0 {
        return false;
    }
    if ident(t.get(i - 1)) == Some("pub") {
        return true;
    }
    if is(t.get(i - 1), ')') {
        let mut j = i - 1;
        while j > 0 && !is(t.get(j), '(') {
            j -= 1;
        }
        return j > 0 && ident(t.get(j - 1)) == Some("pub");
    }
    false
}

/// The `#[path = ".."]` among the attributes before the `mod` at `i`.
fn path_attr(t: &[Token], i: usize) -> Option<String> {
    let mut j = i;
    // Skip a visibility: pub, pub(crate), pub(super), pub(in a::b).
    if j > 0 && is(t.get(j - 1), ')') {
        while j > 0 && !is(t.get(j - 1), '(') {
            j -= 1;
        }
        j = j.saturating_sub(1);
    }
    if j > 0 && ident(t.get(j - 1)) == Some("pub") {
        j -= 1;
    }
    // Each attribute, last first: `# [ .. ]`.
    while j > 0 && is(t.get(j - 1), ']') {
        let end = j - 1;
        let mut depth = 0;
        let mut k = end;
        loop {
            if is(t.get(k), ']') {
                depth += 1;
            } else if is(t.get(k), '[') {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            if k == 0 {
                return None;
            }
            k -= 1;
        }
        if ident(t.get(k + 1)) == Some("path")
            && is(t.get(k + 2), '=')
            && let Some(Tok::Str(s)) = t.get(k + 3).map(|t| &t.tok)
        {
            return Some(s.clone());
        }
        if k == 0 || !is(t.get(k - 1), '#') {
            return None;
        }
        j = k - 1;
    }
    None
}

/// One use tree from `i`: every path it names, with `self` in a group meaning the group's
/// prefix, `*` the prefix itself, and `as` renames dropped.
fn use_tree(t: &[Token], i: &mut usize, prefix: Vec<String>, out: &mut Vec<Vec<String>>) {
    let mut path = prefix;
    loop {
        match t.get(*i).map(|t| &t.tok) {
            Some(Tok::Sep) => *i += 1,
            Some(Tok::Ident(s)) => {
                if s != "self" || path.is_empty() {
                    path.push(s.clone());
                }
                *i += 1;
                if is_sep(t.get(*i)) {
                    *i += 1;
                    continue;
                }
                if ident(t.get(*i)) == Some("as") {
                    *i += 2;
                }
                out.push(path);
                return;
            }
            Some(Tok::Punct('*')) => {
                *i += 1;
                out.push(path);
                return;
            }
            Some(Tok::Punct('{')) => {
                *i += 1;
                while *i < t.len() && !is(t.get(*i), '}') {
                    use_tree(t, i, path.clone(), out);
                    if is(t.get(*i), ',') {
                        *i += 1;
                    } else if !is(t.get(*i), '}') {
                        break;
                    }
                }
                *i += 1;
                return;
            }
            _ => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(src: &str) -> Vec<String> {
        facts(src).uses.iter().map(|u| u.path.join("::")).collect()
    }

    #[test]
    fn use_trees_expand_to_each_path() {
        let src = "use crate::{a::{self, B}, b::*, c as d};\nuse super::super::x::Y;\n\
                   pub use self::z::W;\nuse std::io::Write;";
        assert_eq!(
            paths(src),
            [
                "crate::a",
                "crate::a::B",
                "crate::b",
                "crate::c",
                "super::super::x::Y",
                "self::z::W",
                "std::io::Write"
            ]
        );
        let f = facts(src);
        assert!(f.uses[5].reexport && !f.uses[0].reexport);
        assert!(facts("pub(crate) use a::B;").uses[0].reexport);
    }

    #[test]
    fn macro_crate_paths_and_visibilities_are_not_uses() {
        assert!(paths("macro_rules! m { () => { $crate::x::y() } }").is_empty());
        assert!(paths("pub(in crate::a) fn f() {}").is_empty());
        assert!(paths("pub(crate) fn f() {}").is_empty());
    }

    #[test]
    fn declarations_inline_modules_and_path_attributes() {
        let f = facts(
            "mod a;\npub mod b;\n#[cfg(test)]\n#[path = \"x_tests.rs\"]\nmod t;\n\
             #[cfg(test)] mod tests { use super::*; mod deep; }",
        );
        let decls: Vec<String> = f
            .decls
            .iter()
            .map(|(s, n, p)| format!("{}|{n}|{p:?}", s.join("::")))
            .collect();
        assert_eq!(
            decls,
            [
                "|a|None",
                "|b|None",
                "|t|Some(\"x_tests.rs\")",
                "tests|deep|None"
            ]
        );
        assert_eq!(f.inline, [vec!["tests".to_string()]]);
        assert_eq!(f.uses[0].scope, ["tests"]);
    }
}
