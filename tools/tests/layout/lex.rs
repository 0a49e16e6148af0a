//! A lexer of Rust source just good enough to find module paths: comments dropped,
//! literals kept whole, `::` one token (docs/ARCHITECTURE.md, "The crates": no circle
//! between files).

/// One token of Rust source; comments are dropped, literals kept whole.
#[derive(Debug, Clone, PartialEq)]
pub enum Tok {
    Ident(String),
    Str(String),
    /// `::`
    Sep,
    Punct(char),
    /// A lifetime, a label, or a number: nothing a path is made of.
    Other,
}

#[derive(Debug, Clone)]
pub struct Token {
    pub tok: Tok,
    pub line: usize,
}

/// Splits Rust source into tokens, dropping comments (nested block comments too) and keeping
/// string, raw-string and char literals as single tokens, so a `crate::` inside one is not
/// read as a path.
pub fn lex(src: &str) -> Vec<Token> {
    let c: Vec<char> = src.chars().collect();
    let (mut i, mut line, mut out) = (0, 1, Vec::new());
    let at = |j: usize| c.get(j).copied().unwrap_or('\0');
    while i < c.len() {
        let ch = c[i];
        let start_line = line;
        let mut push = |tok: Tok| {
            out.push(Token {
                tok,
                line: start_line,
            })
        };
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch == '/' && at(i + 1) == '/' {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '/' && at(i + 1) == '*' {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && at(i + 1) == '*' {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && at(i + 1) == '/' {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if c[i] == '\n' {
                        line += 1;
                    }
                    i += 1;
                }
            }
        } else if ch == '"' {
            let (s, next, lines) = quoted(&c, i + 1);
            push(Tok::Str(s));
            i = next;
            line += lines;
        } else if ch == '\'' {
            // 'x', '\n', '\u{1F600}' are chars; 'a (a lifetime or label) is not.
            if at(i + 1) == '\\' {
                let mut j = i + 3;
                while j < c.len() && c[j] != '\'' {
                    j += 1;
                }
                i = j + 1;
            } else if at(i + 2) == '\'' {
                i += 3;
            } else {
                i += 1;
                while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                    i += 1;
                }
            }
            push(Tok::Other);
        } else if ch.is_alphabetic() || ch == '_' {
            let s0 = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            let word: String = c[s0..i].iter().collect();
            let raw = matches!(word.as_str(), "r" | "br" | "cr");
            if raw && (at(i) == '"' || (at(i) == '#' && matches!(at(i + 1), '#' | '"'))) {
                let mut hashes = 0;
                while at(i) == '#' {
                    hashes += 1;
                    i += 1;
                }
                i += 1; // the opening quote
                let s1 = i;
                loop {
                    if i >= c.len() {
                        break;
                    }
                    if c[i] == '"' && (1..=hashes).all(|h| at(i + h) == '#') {
                        break;
                    }
                    if c[i] == '\n' {
                        line += 1;
                    }
                    i += 1;
                }
                push(Tok::Str(c[s1..i.min(c.len())].iter().collect()));
                i += 1 + hashes;
            } else if word == "r" && at(i) == '#' {
                // A raw identifier, r#type.
                let s1 = i + 1;
                i += 1;
                while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                    i += 1;
                }
                push(Tok::Ident(c[s1..i].iter().collect()));
            } else if matches!(word.as_str(), "b" | "c") && at(i) == '"' {
                let (s, next, lines) = quoted(&c, i + 1);
                push(Tok::Str(s));
                i = next;
                line += lines;
            } else if word == "b" && at(i) == '\'' {
                i += if at(i + 1) == '\\' { 4 } else { 3 };
                while i < c.len() && c[i - 1] != '\'' {
                    i += 1;
                }
                push(Tok::Other);
            } else {
                push(Tok::Ident(word));
            }
        } else if ch.is_ascii_digit() {
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            push(Tok::Other);
        } else if ch == ':' && at(i + 1) == ':' {
            push(Tok::Sep);
            i += 2;
        } else {
            push(Tok::Punct(ch));
            i += 1;
        }
    }
    out
}

/// A string literal's body from just after its opening quote: the text, the index after
/// the closing quote, and the newlines inside.
fn quoted(c: &[char], mut i: usize) -> (String, usize, usize) {
    let (mut s, mut lines) = (String::new(), 0);
    while i < c.len() && c[i] != '"' {
        if c[i] == '\\' && i + 1 < c.len() {
            i += 1;
        }
        if c[i] == '\n' {
            lines += 1;
        }
        s.push(c[i]);
        i += 1;
    }
    (s, i + 1, lines)
}

pub fn ident(t: Option<&Token>) -> Option<&str> {
    match t.map(|t| &t.tok) {
        Some(Tok::Ident(s)) => Some(s),
        _ => None,
    }
}

pub fn is(t: Option<&Token>, p: char) -> bool {
    matches!(t.map(|t| &t.tok), Some(Tok::Punct(q)) if *q == p)
}

pub fn is_sep(t: Option<&Token>) -> bool {
    matches!(t.map(|t| &t.tok), Some(Tok::Sep))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn idents(src: &str) -> Vec<String> {
        lex(src)
            .into_iter()
            .filter_map(|t| match t.tok {
                Tok::Ident(s) => Some(s),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn comments_strings_and_chars_hide_what_is_inside() {
        let src = r##"
            // hidden0
            /* hidden1 /* nested hidden2 */ hidden3 */
            /// doc hidden4
            let s = "hidden5"; let r = r#"hidden6 " still"#; let b = b"hidden7";
            let c = '"'; let q = '\''; let u = '\u{1F600}'; fn f<'a>(x: &'a str) {}
            let by = b'\''; crate::real::thing();
        "##;
        let words = idents(src);
        assert!(!words.iter().any(|w| w.starts_with("hidden")), "{words:?}");
        assert!(
            words.ends_with(&["crate".into(), "real".into(), "thing".into()]),
            "{words:?}"
        );
        assert_eq!(lex(src).last().unwrap().line, 7);
        let strs: Vec<Tok> = lex(src)
            .into_iter()
            .filter(|t| matches!(t.tok, Tok::Str(_)))
            .map(|t| t.tok)
            .collect();
        assert_eq!(strs[1], Tok::Str("hidden6 \" still".into()));
    }
}
