//! Shared by the multi-process tests: the real binary, as each test starts it.

// Each test crate uses its own subset of these.
#![allow(dead_code)]

use std::process::{Command, Output};

/// The `askact` binary under test, with one libtorch thread (tests run side by
/// side; more threads per process only oversubscribe the cores).
pub fn askact() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_askact"));
    cmd.env("OMP_NUM_THREADS", "1");
    cmd
}

/// Runs `askact args` to completion.
pub fn run(args: &[&str]) -> Output {
    askact().args(args).output().expect("running askact")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A small tmpfs mounted at `path` for one test, unmounted when dropped; None where
/// mounting is not allowed (not root), after saying that the test is skipped.
pub struct SmallDisk(std::path::PathBuf);

impl SmallDisk {
    pub fn mount(path: &std::path::Path, bytes: u64) -> Option<SmallDisk> {
        std::fs::create_dir_all(path).expect("the mount point");
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"])
            .arg(path)
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            eprintln!(
                "skipped: cannot mount a tmpfs at {} (needs root)",
                path.display()
            );
        }
        ok.then(|| SmallDisk(path.to_path_buf()))
    }

    /// Gives the disk more room, keeping what is on it.
    pub fn grow(&self, bytes: u64) {
        let ok = Command::new("mount")
            .args(["-o", &format!("remount,size={bytes}")])
            .arg(&self.0)
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "remounting {} failed", self.0.display());
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}
