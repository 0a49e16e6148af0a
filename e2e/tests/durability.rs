//! Durability end to end: the log on a full disk (a small tmpfs), and a power cut (the state
//! directory on an ext4 image on a loop device, the image copied mid-run: the disk as the
//! machine would find it after the cut).
//!
//! These need root, `mount`, tmpfs, and for the power cut loop devices (`losetup`) and
//! `mkfs.ext4` (Debian/Ubuntu: `apt-get install e2fsprogs util-linux`). Where one is missing
//! the test prints `SKIP <test>: <why>` and passes, so a developer without them sees a skip,
//! not a failure; `cargo test -p ergodic-e2e --test e2e durability:: -- --nocapture` shows it.
//! Device-mapper (`dm-flakey`) is not used: the kernels this runs on need not have it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command as Cmd;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::common::{Daemon, create, key, runtime, scratch, state};
use ergodic_client::ClientError;
use ergodic_protocol::{Command, Encoding, ErrorCode};

/// Mounts and loop devices, one test at a time (`losetup -f` can race with itself).
static DEVICES: Mutex<()> = Mutex::new(());

const X0: [f64; 2] = [0.5, 1.0];

/// The commands of a daemon that never stops, for `steps` states of the closed loop (a
/// perfect tracker: the next state is the commanded point).
fn reference(steps: u64) -> Vec<Command> {
    let rt = runtime();
    let dir = scratch("durability-ref");
    let d = Daemon::start(&dir, "");
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("s")).await.unwrap();
        let mut x = X0.to_vec();
        let mut out = Vec::new();
        for seq in 0..steps {
            let cmd = c.step(state("s", seq, &x)).await.unwrap();
            x.clone_from(&cmd.next);
            out.push(cmd);
        }
        out
    })
}

fn skip(test: &str, why: &str) {
    println!("SKIP {test}: {why}");
    eprintln!("SKIP {test}: {why}");
}

fn run(cmd: &mut Cmd) -> Result<String, String> {
    let out = cmd.output().map_err(|e| format!("{cmd:?}: {e}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    } else {
        Err(format!(
            "{cmd:?}: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn need_root() -> Result<(), String> {
    match run(Cmd::new("id").arg("-u")) {
        Ok(uid) if uid == "0" => Ok(()),
        Ok(uid) => Err(format!("needs root to mount (uid {uid})")),
        Err(e) => Err(e),
    }
}

/// A filesystem mounted for a test; unmounted (and its loop device detached) on drop.
struct Mount {
    path: PathBuf,
    device: Option<String>,
}

impl Mount {
    /// A tmpfs of `kib` KiB at `path`.
    fn tmpfs(path: &Path, kib: u64) -> Result<Self, String> {
        need_root()?;
        std::fs::create_dir_all(path).map_err(|e| e.to_string())?;
        run(Cmd::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(path))?;
        Ok(Self {
            path: path.to_path_buf(),
            device: None,
        })
    }

    /// The ext4 image `img` on a loop device at `path`. `commit=300`: the journal is not
    /// committed on its own during the test, so only what was fsynced is on the "disk".
    fn image(img: &Path, path: &Path) -> Result<Self, String> {
        need_root()?;
        if !Path::new("/dev/loop-control").exists() {
            return Err(
                "no /dev/loop-control: this kernel or container has no loop devices".into(),
            );
        }
        std::fs::create_dir_all(path).map_err(|e| e.to_string())?;
        let device = run(Cmd::new("losetup").args(["-f", "--show"]).arg(img))?;
        let m = Self {
            path: path.to_path_buf(),
            device: Some(device.clone()),
        };
        run(Cmd::new("mount")
            .args(["-t", "ext4", "-o", "commit=300"])
            .arg(&device)
            .arg(path))?; // on failure `m`'s drop detaches the device
        Ok(m)
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        if run(Cmd::new("umount").arg(&self.path)).is_err() {
            let _ = run(Cmd::new("umount").arg("-l").arg(&self.path));
        }
        if let Some(d) = &self.device {
            let _ = run(Cmd::new("losetup").arg("-d").arg(d));
        }
    }
}

/// A new ext4 image of `mib` MiB.
fn ext4_image(path: &Path, mib: u64) -> Result<(), String> {
    if Cmd::new("mkfs.ext4").arg("-V").output().is_err() {
        return Err("mkfs.ext4 not found (apt-get install e2fsprogs)".into());
    }
    let f = std::fs::File::create(path).map_err(|e| e.to_string())?;
    f.set_len(mib << 20).map_err(|e| e.to_string())?;
    run(Cmd::new("mkfs.ext4").args(["-q", "-F"]).arg(path)).map(|_| ())
}

/// Fills the filesystem at `dir` but for about `leave` bytes; the filler's path.
fn fill(dir: &Path, leave: u64) -> PathBuf {
    let p = dir.join("filler.bin");
    let mut f = std::fs::File::create(&p).unwrap();
    let block = vec![0x5au8; 4096];
    let mut len = 0u64;
    while f.write_all(&block).is_ok() {
        len += block.len() as u64;
    }
    drop(f);
    let f = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
    f.set_len(len.saturating_sub(leave)).unwrap();
    f.sync_all().unwrap();
    p
}

fn refused(r: Result<Command, ClientError>) -> Result<Command, (ErrorCode, String)> {
    match r {
        Ok(c) => Ok(c),
        Err(ClientError::Refused { code, message, .. }) => Err((code, message)),
        Err(e) => panic!("expected a command or a refusal, got {e}"),
    }
}

fn count(log: &str, what: &str) -> usize {
    log.matches(what).count()
}

#[test]
fn a_full_disk_refuses_states_and_every_command_sent_is_in_the_log() {
    const TOTAL: u64 = 300;
    let _devices = DEVICES.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("full-refuse");
    let mount = match Mount::tmpfs(&dir.join("state"), 1024) {
        Ok(m) => m,
        Err(why) => return skip("a_full_disk_refuses_states...", &why),
    };
    let reference = reference(TOTAL + 1);
    let rt = runtime();
    let mut d = Daemon::start(&dir, "snapshot_interval_s = 3600\n");
    // Until the disk fills: every command is the reference's; then `unavailable`.
    let (received, x) = rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("s")).await.unwrap();
        fill(&mount.path, 8 << 10);
        let mut x = X0.to_vec();
        for seq in 0..TOTAL {
            match refused(c.step(state("s", seq, &x)).await) {
                Ok(cmd) => {
                    assert_eq!(key(&cmd), key(&reference[seq as usize]), "seq {seq}");
                    x.clone_from(&cmd.next);
                }
                Err((code, message)) => {
                    assert_eq!(code, ErrorCode::Unavailable, "{message}");
                    assert!(message.contains("the log cannot be written"), "{message}");
                    // The same state again, and a new one: refused alike, nothing applied.
                    for s in [state("s", seq, &x), state("s", seq + 1, &x)] {
                        let (code, _) = refused(c.step(s).await).unwrap_err();
                        assert_eq!(code, ErrorCode::Unavailable);
                    }
                    let stats = c.stats().await.unwrap();
                    assert_eq!(stats.commands, seq, "commands sent");
                    assert_eq!(c.info("s").await.unwrap().unlogged, 0);
                    return (seq, x);
                }
            }
        }
        panic!("the disk never filled in {TOTAL} steps");
    });
    assert!(received > 10, "the disk filled after {received} steps");
    let log = d.log_text();
    assert_eq!(count(&log, "cannot append to the log"), 1, "{log}");

    // kill -9 with the disk still full: the restored session has exactly the steps whose
    // commands were received.
    d.kill9();
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        assert_eq!(c.info("s").await.unwrap().steps, received);
        // Still full: the state is refused again (or a few more fit where the torn record
        // was cut off); then the disk gets room, and the state sent again is answered once
        // a snapshot of the session is written, with the reference's command.
        let mut x = x;
        let mut seq = received;
        let mut freed = false;
        let mut t = Instant::now();
        while seq < TOTAL {
            match refused(c.step(state("s", seq, &x)).await) {
                Ok(cmd) => {
                    assert_eq!(key(&cmd), key(&reference[seq as usize]), "seq {seq}");
                    x.clone_from(&cmd.next);
                    seq += 1;
                }
                Err((code, message)) => {
                    assert_eq!(code, ErrorCode::Unavailable, "{message}");
                    if !freed {
                        std::fs::remove_file(mount.path.join("filler.bin")).unwrap();
                        freed = true;
                        t = Instant::now();
                    }
                    assert!(
                        t.elapsed() < Duration::from_secs(20),
                        "still refused 20 s after the disk had room: {message}"
                    );
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }
        assert!(freed, "the restarted daemon never found the disk full");
    });
    let log = d.log_text();
    assert!(log.contains("the log is written again"), "{log}");
    // And after another kill -9, every command is there and the next is the reference's.
    d.kill9();
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        assert_eq!(c.info("s").await.unwrap().steps, TOTAL);
        let x = reference[TOTAL as usize - 1].next.clone();
        let cmd = c.step(state("s", TOTAL, &x)).await.unwrap();
        assert_eq!(key(&cmd), key(&reference[TOTAL as usize]));
    });
    d.kill9();
}

#[test]
fn a_full_disk_in_degraded_mode_sends_every_command_and_counts_the_unlogged() {
    const TOTAL: u64 = 400;
    let _devices = DEVICES.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch("full-continue");
    let mount = match Mount::tmpfs(&dir.join("state"), 1024) {
        Ok(m) => m,
        Err(why) => return skip("a_full_disk_in_degraded_mode...", &why),
    };
    let rt = runtime();
    let mut d = Daemon::start(
        &dir,
        "snapshot_interval_s = 3600\nlog_failure = \"continue\"\n",
    );
    let unlogged = rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("s")).await.unwrap();
        fill(&mount.path, 8 << 10);
        let mut x = X0.to_vec();
        for seq in 0..TOTAL {
            let cmd = c.step(state("s", seq, &x)).await.unwrap();
            x.clone_from(&cmd.next);
        }
        let stats = c.stats().await.unwrap();
        let info = c.info("s").await.unwrap();
        assert_eq!(stats.commands, TOTAL);
        assert!(stats.unlogged > 0, "the disk never filled");
        assert_eq!(info.unlogged, stats.unlogged);
        assert_eq!(info.steps, TOTAL);
        stats.unlogged
    });
    let log = d.log_text();
    assert_eq!(count(&log, "cannot append to the log"), 1, "{log}");
    // What a crash costs in degraded mode: the unlogged commands, no more.
    d.kill9();
    d.restart_with(&[]);
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        let steps = c.info("s").await.unwrap().steps;
        assert!(
            (TOTAL - unlogged..=TOTAL).contains(&steps),
            "{steps} steps restored, {TOTAL} commands sent, {unlogged} unlogged"
        );
    });
    d.kill9();
}

/// Drives `steps` states against a daemon whose state directory is on an ext4 image, cuts
/// the power (the daemon frozen, the image copied as the block device has it, then the
/// daemon killed), and starts a daemon on the copy: the steps it restored.
fn power_cut(durability: &str, steps: u64, reference: &[Command]) -> Result<u64, String> {
    let rt = runtime();
    let dir = scratch(&format!("power-cut-{durability}"));
    let img = dir.join("disk.img");
    ext4_image(&img, 64)?;
    let state_dir = dir.join("state");
    let mount = Mount::image(&img, &state_dir)?;
    let mut d = Daemon::start(
        &dir,
        &format!("snapshot_interval_s = 3600\ndurability = \"{durability}\"\n"),
    );
    rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        c.create(create("s")).await.unwrap();
        let mut x = X0.to_vec();
        for seq in 0..steps {
            let cmd = c.step(state("s", seq, &x)).await.unwrap();
            assert_eq!(key(&cmd), key(&reference[seq as usize]), "seq {seq}");
            x.clone_from(&cmd.next);
        }
    });
    // The cut: nothing more reaches the disk after this instant.
    d.signal("STOP");
    let cut = dir.join("cut.img");
    std::fs::copy(&img, &cut).map_err(|e| e.to_string())?;
    d.kill9();
    drop(mount);
    let _mount = Mount::image(&cut, &state_dir)?;
    d.restart_with(&[]);
    let restored = rt.block_on(async {
        let c = d.client(Encoding::Bincode).await;
        match c.info("s").await {
            Ok(i) => i.steps,
            // The session's files were synced at create; if even they are gone, nothing is.
            Err(_) => 0,
        }
    });
    if restored == steps {
        // The next command continues exactly where the robot was.
        rt.block_on(async {
            let c = d.client(Encoding::Bincode).await;
            let x = reference[steps as usize - 1].next.clone();
            let cmd = c.step(state("s", steps, &x)).await.unwrap();
            assert_eq!(key(&cmd), key(&reference[steps as usize]));
        });
    }
    d.kill9();
    Ok(restored)
}

#[test]
fn a_power_cut_loses_no_command_with_power_and_the_test_sees_process_lose_them() {
    const STEPS: u64 = 150;
    let _devices = DEVICES.lock().unwrap_or_else(|e| e.into_inner());
    let test = "a_power_cut_loses_no_command_with_power...";
    if let Err(why) = need_root() {
        return skip(test, &why);
    }
    let reference = reference(STEPS + 1);
    let power = match power_cut("power", STEPS, &reference) {
        Ok(n) => n,
        Err(why) => return skip(test, &why),
    };
    assert_eq!(
        power, STEPS,
        "with durability = \"power\" every command sent is on the disk"
    );
    let process = power_cut("process", STEPS, &reference).unwrap();
    println!("after the cut: power kept {power} of {STEPS} steps, process {process}");
    assert!(
        process < STEPS,
        "with durability = \"process\" the cut lost nothing: this test could not see a loss"
    );
}
