//! Starting the real binaries for end-to-end tests.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use ergodic_client::{Client, peer_config};
use ergodic_protocol::Encoding;

/// A binary of the workspace, built by `cargo test --workspace` beside this test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().unwrap().parent().unwrap();
    let p = dir.join(name);
    assert!(
        p.exists(),
        "{} not built: run `cargo test --workspace` (it builds every binary)",
        p.display()
    );
    p
}

/// The workspace's root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A finished command's standard output, or a panic showing both of its outputs.
pub fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A fresh directory under the target directory.
pub fn scratch(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let p = exe
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("e2e")
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(&p).unwrap();
    p
}

/// A TCP port that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A running ergodicd.
pub struct Daemon {
    pub child: Child,
    pub dir: PathBuf,
    pub config: PathBuf,
    pub endpoint: String,
    pub prefix: String,
    pub log: PathBuf,
}

impl Daemon {
    /// Writes a config into `dir` (extra TOML lines appended) and starts the daemon.
    pub fn start(dir: &Path, extra: &str) -> Self {
        let port = free_port();
        let (top, rest) = match extra.find('[') {
            Some(i) => (&extra[..i], &extra[i..]),
            None => (extra, ""),
        };
        Self::start_in(dir, &format!("e2e{port}"), port, top, "", rest)
    }

    /// Starts a daemon under `prefix` listening on loopback `port`, with `top` lines at the top
    /// of its config, `zenoh` lines in its `[zenoh]` table and `rest` (tables) after it.
    pub fn start_in(
        dir: &Path,
        prefix: &str,
        port: u16,
        top: &str,
        zenoh: &str,
        rest: &str,
    ) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let prefix = prefix.to_string();
        let config = dir.join("ergodicd.toml");
        std::fs::write(
            &config,
            format!(
                "prefix = \"{prefix}\"\nstate_dir = \"state\"\nlog_level = \"info\"\n{top}\n[zenoh]\nlisten = [\"{endpoint}\"]\n{zenoh}\n{rest}\n"
            ),
        )
        .unwrap();
        let mut d = Self {
            child: Command::new("true").spawn().unwrap(),
            dir: dir.to_path_buf(),
            config,
            endpoint,
            prefix,
            log: dir.join("ergodicd.log"),
        };
        d.restart_with(&[]);
        d
    }

    /// Starts the daemon again on the same config and state.
    pub fn restart_with(&mut self, env: &[(&str, &str)]) {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .unwrap();
        let mut cmd = Command::new(bin("ergodicd"));
        cmd.arg("--config")
            .arg(&self.config)
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log);
        for (k, v) in env {
            cmd.env(k, v);
        }
        self.child = cmd.spawn().unwrap();
    }

    /// `kill -9`.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, and the exit it must make within 20 s (its final snapshots written).
    pub fn term(&mut self) {
        self.signal("TERM");
        assert!(
            self.wait_exit(Duration::from_secs(20)).is_some(),
            "no exit on TERM"
        );
    }

    /// Sends a signal by name (`TERM`, `HUP`).
    pub fn signal(&self, name: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{name}"))
            .arg(self.child.id().to_string())
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -{name} failed");
    }

    /// Waits for the process to exit, up to `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let t = Instant::now();
        while t.elapsed() < timeout {
            if let Some(s) = self.child.try_wait().unwrap() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// A connected client, once the daemon's liveliness token shows.
    pub async fn client(&self, encoding: Encoding) -> Client {
        let c = Client::open(
            peer_config(std::slice::from_ref(&self.endpoint)).unwrap(),
            &self.prefix,
        )
        .await
        .unwrap()
        .with_encoding(encoding)
        .with_timeout(Duration::from_secs(20));
        if let Err(e) = c.wait_for_daemon(Duration::from_secs(30)).await {
            panic!("{e}\n--- daemon log ---\n{}", self.log_text());
        }
        c
    }

    /// The daemon's log so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The state directory.
    pub fn state_dir(&self) -> PathBuf {
        self.dir.join("state")
    }

    /// The first recording file of a daemon that recorded one session.
    pub fn recording(&self) -> PathBuf {
        std::fs::read_dir(self.state_dir().join("recordings"))
            .unwrap()
            .next()
            .expect("no recording")
            .unwrap()
            .path()
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A small 2D spec as JSON (fast to preprocess), with a GMM of two components.
pub fn spec_2d() -> ergodic_engine::spec::Spec {
    serde_json::from_str(
        r#"{
        "domain": {"lower": [0.0, 0.0], "upper": [1.0, 2.0]},
        "basis": {"k": 10},
        "reference": {"kind": "gmm", "weights": [0.5, 0.5],
                      "means": [[0.3, 0.5], [0.7, 1.5]],
                      "covariances": [[[0.01, 0.0], [0.0, 0.04]], [[0.02, 0.0], [0.0, 0.02]]]},
        "controller": {"u_max": 0.2, "dt": 0.1, "x0": [0.5, 1.0]}
    }"#,
    )
    .unwrap()
}

/// A create request for session `id` on [`spec_2d`].
pub fn create(id: &str) -> ergodic_protocol::CreateSession {
    ergodic_protocol::CreateSession {
        session: id.into(),
        spec: spec_2d(),
        orientation: None,
    }
}

/// Agent 0's state `seq` at point `x`.
pub fn state(session: &str, seq: u64, x: &[f64]) -> ergodic_protocol::State {
    ergodic_protocol::State {
        session: session.into(),
        agent: 0,
        seq,
        stamp_ns: seq * 100_000_000,
        observation: ergodic_protocol::Observation::Point(x.to_vec()),
        velocity: None,
    }
}

/// What of a command must match bit for bit (compute_us is a measurement).
pub fn key(c: &ergodic_protocol::Command) -> (u64, Vec<u64>, Vec<u64>, u64) {
    (
        c.seq,
        c.velocity.iter().map(|v| v.to_bits()).collect(),
        c.next.iter().map(|v| v.to_bits()).collect(),
        c.metric.to_bits(),
    )
}

/// Two daemons `cell-a` and `cell-b` under one prefix (`<prefix><a's port>`), b connected to
/// a, with `b_tables` (TOML tables) at the end of b's config; and the prefix.
pub fn pair(name: &str, prefix: &str, b_tables: &str) -> (Daemon, Daemon, String) {
    let (pa, pb) = (free_port(), free_port());
    let prefix = format!("{prefix}{pa}");
    let a = Daemon::start_in(
        &scratch(&format!("{name}-a")),
        &prefix,
        pa,
        "node = \"cell-a\"",
        "",
        "",
    );
    let b = Daemon::start_in(
        &scratch(&format!("{name}-b")),
        &prefix,
        pb,
        "node = \"cell-b\"",
        &format!("connect = [\"tcp/127.0.0.1:{pa}\"]"),
        b_tables,
    );
    (a, b, prefix)
}

/// A multi-thread runtime for the async client.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// The `rerun` CLI of rerun-sdk 0.36.3 (the version the crate is pinned to).
pub fn rerun_cli(dir: &Path) -> PathBuf {
    let ok = |p: &Path| {
        Command::new(p)
            .arg("--version")
            .output()
            .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("0.36.3"))
    };
    if ok(Path::new("rerun")) {
        return PathBuf::from("rerun");
    }
    let target = dir.parent().unwrap().join("python-rerun");
    let cli = target.join("rerun_sdk/rerun_cli/rerun");
    if !ok(&cli) {
        let st = Command::new("python3")
            .args(["-m", "pip", "install", "--quiet", "--no-deps", "--target"])
            .arg(&target)
            .arg("rerun-sdk==0.36.3")
            .status()
            .unwrap();
        assert!(st.success(), "pip could not install rerun-sdk==0.36.3");
    }
    assert!(ok(&cli), "{} is not rerun 0.36.3", cli.display());
    cli
}

/// Entity path -> rows, from `rerun rrd print`.
pub fn entities(cli: &Path, rrd: &Path) -> BTreeMap<String, usize> {
    let v = Command::new(cli)
        .args(["rrd", "verify"])
        .arg(rrd)
        .output()
        .unwrap();
    assert!(
        v.status.success(),
        "rrd verify: {}",
        String::from_utf8_lossy(&v.stderr)
    );
    let out = Command::new(cli)
        .args(["rrd", "print"])
        .arg(rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut map = BTreeMap::new();
    for line in text.lines() {
        // Chunk headers look like: Chunk(<id>) with <n> rows (<bytes>) - <entity path> - columns: [...]
        if let Some(i) = line.find(" rows") {
            let head = &line[..i];
            let rows: usize = head
                .rsplit(' ')
                .next()
                .and_then(|n| n.parse().ok())
                .unwrap_or(0);
            if let Some(path) = line.split(" - ").nth(1) {
                *map.entry(path.trim().to_string()).or_insert(0) += rows;
            }
        }
    }
    assert!(
        !map.is_empty(),
        "no chunks found in:\n{}",
        &text[..text.len().min(3000)]
    );
    map
}

/// A Python that imports `modules` (comma-separated), with `packages` (pip arguments)
/// installed under the target directory's `python-<name>` when it does not; the environment
/// to run it with. A failed install fails the test.
pub fn python_with(
    dir: &Path,
    name: &str,
    modules: &str,
    packages: &[&str],
) -> Vec<(String, String)> {
    let has = |env: &[(String, String)]| {
        Command::new("python3")
            .args(["-c", &format!("import {modules}")])
            .envs(env.iter().cloned())
            .status()
            .is_ok_and(|s| s.success())
    };
    if has(&[]) {
        return vec![];
    }
    let target = dir.parent().unwrap().join(format!("python-{name}"));
    let env = vec![(
        "PYTHONPATH".to_string(),
        target.to_string_lossy().into_owned(),
    )];
    if !has(&env) {
        let st = Command::new("python3")
            .args(["-m", "pip", "install", "--quiet", "--target"])
            .arg(&target)
            .args(packages)
            .status()
            .unwrap();
        assert!(st.success(), "pip could not install {packages:?}");
    }
    env
}
