//! The daemon's node name (`node = "..."`): how the other daemons on the network and the
//! clients tell it apart. By default the host's name, made into a key chunk.

use ergodic_protocol::check_node;

use super::error::{ConfigError, bad};

/// `node` as written, or the host's name: checked as a key chunk (1-64 of `[A-Za-z0-9_-]`).
pub(super) fn node(raw: Option<String>) -> Result<String, ConfigError> {
    match raw {
        Some(n) => check_node(&n).map(|_| n.clone()).map_err(|e| {
            bad(
                "node",
                n,
                format!("{e}; each daemon on one network needs its own name"),
            )
        }),
        None => Ok(host_node()),
    }
}

/// The host's name (`/proc/sys/kernel/hostname`) up to its first dot, each character outside
/// `[A-Za-z0-9_-]` made `-`, at most 64 of them; `ergodicd` if there is none.
fn host_node() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    chunk_of_host(&host)
}

fn chunk_of_host(host: &str) -> String {
    let short = host.trim().split('.').next().unwrap_or("");
    let name: String = short
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '-'
            }
        })
        .take(64)
        .collect();
    if name.is_empty() {
        "ergodicd".into()
    } else {
        name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_host_name_becomes_a_key_chunk_and_a_bad_node_is_refused() {
        assert_eq!(chunk_of_host("cell-a.lab.example\n"), "cell-a");
        assert_eq!(chunk_of_host("my host"), "my-host");
        assert_eq!(chunk_of_host(""), "ergodicd");
        assert_eq!(chunk_of_host(&"x".repeat(80)).len(), 64);
        assert!(check_node(&host_node()).is_ok());
        assert_eq!(node(Some("arm-7".into())).unwrap(), "arm-7");
        let e = node(Some("a/b".into())).unwrap_err().to_string();
        assert!(e.contains("node") && e.contains("a/b"), "{e}");
    }
}
