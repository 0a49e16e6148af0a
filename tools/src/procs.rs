//! Starting the workspace's other binaries: found beside this one, killed when dropped.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use anyhow::{Context, Result, anyhow, bail};

/// A TCP port on loopback that was free a moment ago.
pub fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A child process killed on drop.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The binary `name` of this workspace, beside the running one.
pub fn sibling(name: &str) -> Result<PathBuf> {
    let me = std::env::current_exe()?;
    let p = me
        .parent()
        .map(|d| d.join(name))
        .ok_or_else(|| anyhow!("no directory for {}", me.display()))?;
    if !p.exists() {
        bail!(
            "{} not found beside {}: build the workspace (cargo build --release --workspace)",
            p.display(),
            me.display()
        );
    }
    Ok(p)
}

/// `ergodicd --config CONFIG`, its standard output dropped (its log goes to standard error).
pub fn daemon(config: &Path) -> Result<Proc> {
    Ok(Proc(
        Command::new(sibling("ergodicd")?)
            .arg("--config")
            .arg(config)
            .stdout(Stdio::null())
            .spawn()
            .context("cannot start ergodicd")?,
    ))
}
