//! Hosts made of Linux network namespaces: a router host holding a bridge, and each other host
//! joined to it by a veth pair, on 10.201.0.0/24, addresses inside the namespaces only (nothing
//! here can reach the machine's own network or beyond). Every namespace and every process in
//! it goes when the [`Lab`] is dropped.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{bin, ok, scratch, workspace};

/// The router host's address, the one its certificate names.
pub const ROUTER_IP: &str = "10.201.0.1";

/// The router's endpoint, as every other host connects to it.
pub fn router_endpoint() -> String {
    format!("quic/{ROUTER_IP}:7447")
}

/// The key prefix of the lab's daemons.
pub const PREFIX: &str = "lab";

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// A router host and `hosts`, each its own network namespace, with test certificates.
pub struct Lab {
    tag: String,
    hosts: Vec<String>,
    /// Scratch directory: certificates, configs, logs, state.
    pub dir: PathBuf,
}

impl Lab {
    /// Makes the namespaces, the links and the certificates; `Err` says why they cannot be
    /// made (not root, no `ip`, no veth or bridge in this kernel).
    pub fn new(name: &str, hosts: &[&str]) -> Result<Self, String> {
        let tag = format!("eg{}{name}", std::process::id() % 100_000);
        let mut lab = Self {
            tag,
            hosts: Vec::new(),
            dir: scratch(&format!("hosts-{name}")),
        };
        let r = lab.ns("router");
        ip(&["netns", "add", &r])?;
        lab.hosts.push("router".into());
        ip(&["-n", &r, "link", "set", "lo", "up"])?;
        ip(&["-n", &r, "link", "add", "br0", "type", "bridge"])?;
        ip(&[
            "-n",
            &r,
            "addr",
            "add",
            &format!("{ROUTER_IP}/24"),
            "dev",
            "br0",
        ])?;
        ip(&["-n", &r, "link", "set", "br0", "up"])?;
        for (i, h) in hosts.iter().enumerate() {
            let n = lab.ns(h);
            ip(&["netns", "add", &n])?;
            lab.hosts.push(h.to_string());
            ip(&["-n", &n, "link", "set", "lo", "up"])?;
            let port = format!("v{h}");
            ip(&[
                "link", "add", &port, "netns", &r, "type", "veth", "peer", "name", "eth0", "netns",
                &n,
            ])?;
            ip(&["-n", &r, "link", "set", &port, "master", "br0"])?;
            ip(&["-n", &r, "link", "set", &port, "up"])?;
            let addr = format!("10.201.0.{}/24", i + 2);
            ip(&["-n", &n, "addr", "add", &addr, "dev", "eth0"])?;
            ip(&["-n", &n, "link", "set", "eth0", "up"])?;
        }
        let mut certs = Command::new(workspace().join("config/make-test-certs.sh"));
        certs.arg(lab.dir.join("certs")).arg(ROUTER_IP).args(hosts);
        let out = certs.output().map_err(|e| format!("{certs:?}: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "make-test-certs.sh: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        Ok(lab)
    }

    /// The lab, or `None` (having said why) where namespaces cannot be made; under `CI=true`
    /// that is a failure, not a skip.
    pub fn or_skip(test: &str, name: &str, hosts: &[&str]) -> Option<Self> {
        match Self::new(name, hosts) {
            Ok(lab) => Some(lab),
            Err(why) if std::env::var("CI").as_deref() == Ok("true") => {
                panic!("{test}: CI=true, and network namespaces cannot be made: {why}")
            }
            Err(why) => {
                println!("SKIP {test}: {why}");
                eprintln!("SKIP {test}: {why}");
                None
            }
        }
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.tag)
    }

    /// A host's directory of certificates and its Zenoh JSON5 file (`router` for the router).
    pub fn certs(&self, host: &str) -> PathBuf {
        self.dir.join("certs").join(host)
    }

    /// `program` run on `host`.
    pub fn on(&self, host: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(host)]).arg(program);
        c
    }

    /// Brings `host`'s link to the router down or up.
    pub fn link(&self, host: &str, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.ns(host), "link", "set", "eth0", state]).unwrap();
    }

    /// Kills `host` as a power cut would: its link goes down, then every process on it gets
    /// SIGKILL (nothing it had open is closed on the network; the router notices at the end
    /// of the lease). The link stays down.
    pub fn kill_host(&self, host: &str) {
        self.link(host, false);
        let out = Command::new("ip")
            .args(["netns", "pids", &self.ns(host)])
            .output()
            .unwrap();
        for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
            let _ = Command::new("kill").args(["-9", pid]).status();
        }
    }

    /// Starts `ergodic router` on the router host, listening over TLS, once it listens.
    pub fn router(&self) -> Proc {
        let mut c = self.on("router", &bin("ergodic"));
        c.args(["router", "--listen", &router_endpoint(), "--zenoh-config"])
            .arg(self.certs("router").join("zenoh.json5"));
        let p = Proc::spawn(c, &self.dir.join("router.log"));
        p.wait_for_log("listening on", Duration::from_secs(20));
        p
    }

    /// Writes daemon `node`'s config (a client of the router over TLS) and starts it.
    pub fn daemon(&self, node: &str) -> Proc {
        self.daemon_with(node, "")
    }

    /// [`Lab::daemon`] with `tables` (TOML) at the end of its config.
    pub fn daemon_with(&self, node: &str, tables: &str) -> Proc {
        let dir = self.dir.join(node);
        std::fs::create_dir_all(&dir).unwrap();
        let config = dir.join("ergodicd.toml");
        std::fs::write(
            &config,
            format!(
                "prefix = \"{PREFIX}\"\nnode = \"{node}\"\nstate_dir = \"state\"\nlog_level = \"info\"\n\
                 [zenoh]\nmode = \"client\"\nconnect = [\"{}\"]\nconfig_file = {:?}\n{tables}\n",
                router_endpoint(),
                self.certs(node).join("zenoh.json5")
            ),
        )
        .unwrap();
        let mut c = self.on(node, &bin("ergodicd"));
        c.arg("--config").arg(&config);
        Proc::spawn(c, &dir.join("ergodicd.log"))
    }

    /// `ergodic ARGS` on `host`, a client of the router with `host`'s certificate.
    pub fn ergodic(&self, host: &str, args: &[&str]) -> Command {
        self.ergodic_as(host, &self.certs(host).join("zenoh.json5"), args)
    }

    /// `ergodic ARGS` on `host` with the Zenoh file `zenoh`.
    pub fn ergodic_as(&self, host: &str, zenoh: &Path, args: &[&str]) -> Command {
        let mut c = self.on(host, &bin("ergodic"));
        c.current_dir(workspace())
            .args(args)
            .args(["--connect", &router_endpoint(), "--prefix", PREFIX])
            .arg("--zenoh-config")
            .arg(zenoh);
        c
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        for h in &self.hosts {
            let ns = self.ns(h);
            if let Ok(out) = Command::new("ip").args(["netns", "pids", &ns]).output() {
                for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
                    let _ = Command::new("kill").args(["-9", pid]).status();
                }
            }
            let _ = ip(&["netns", "del", &ns]);
        }
    }
}

/// A process on a host, its output appended to a log; killed when dropped.
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    /// Starts `cmd`, its stdout and stderr appended to `log`.
    pub fn spawn(mut cmd: Command, log: &Path) -> Self {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .unwrap();
        let child = cmd
            .stdin(Stdio::null())
            .stdout(f.try_clone().unwrap())
            .stderr(f)
            .spawn()
            .unwrap();
        Self {
            child,
            log: log.to_path_buf(),
        }
    }

    /// The log so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits until the log holds `text`.
    pub fn wait_for_log(&self, text: &str, timeout: Duration) {
        let t = Instant::now();
        while !self.log_text().contains(text) {
            assert!(
                t.elapsed() < timeout,
                "no {text:?} in {}:\n{}",
                self.log.display(),
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// `kill -9` (the process is `ip netns exec`'s, which exec'd the program).
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Waits for the exit, up to `timeout`; its status and the log.
    pub fn finish(mut self, timeout: Duration) -> (std::process::ExitStatus, String) {
        let t = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return (s, self.log_text());
            }
            assert!(
                t.elapsed() < timeout,
                "still running after {timeout:?}:\n{}",
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs `cmd` to its end: its stdout, or a panic with both of its outputs.
pub fn run(cmd: &mut Command) -> String {
    ok(cmd.output().unwrap())
}
