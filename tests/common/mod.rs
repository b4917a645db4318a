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
