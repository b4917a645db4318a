//! The habitat-lab VectorEnv path: `benches/vectorenv_pipe.py`, run with `--python`,
//! steps its workers over duplex `multiprocessing` pipes and prints one JSON line.

use std::process::Command;

use anyhow::{bail, Context};

use super::{Args, PathResult, WorkAlone};

fn script_path() -> std::path::PathBuf {
    let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/vectorenv_pipe.py");
    if here.exists() {
        return here;
    }
    std::path::PathBuf::from("benches/vectorenv_pipe.py")
}

/// One phase: `steps` synchronous steps of every worker at `rate_hz` frames/s in total
/// (0: as fast as it goes). `Ok(Err(why))` when the baseline cannot run here.
pub fn run_pickle(
    args: &Args,
    shape: [usize; 3],
    steps: u64,
    rate_hz: f64,
    warmup_frames: u64,
) -> anyhow::Result<Result<PathResult, String>> {
    let out = Command::new(&args.python)
        .arg(script_path())
        .args(["--sources", &args.actors.to_string()])
        .args(["--frames", &steps.to_string()])
        .args(["--height", &shape[0].to_string()])
        .args(["--width", &shape[1].to_string()])
        .args(["--rate-hz", &rate_hz.to_string()])
        .args(["--warmup-frames", &warmup_frames.to_string()])
        .output();
    let out = match out {
        Ok(out) => out,
        Err(err) => return Ok(Err(format!("cannot run {} ({err})", args.python))),
    };
    if out.status.code() == Some(3) {
        return Ok(Err(format!(
            "numpy is not installed for {} (pip install numpy)",
            args.python
        )));
    }
    if !out.status.success() {
        bail!(
            "pickle baseline failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).context("pickle baseline output")?;
    let f = |k: &str| v[k].as_f64().unwrap_or(0.0);
    let u = |k: &str| v[k].as_u64().unwrap_or(0);
    let mut r = PathResult {
        frames: u("frames"),
        frames_sent: u("frames_sent"),
        frames_checked: u("frames_checked"),
        bytes_checked: u("bytes_checked"),
        lost: u("lost"),
        corrupt: u("corrupt"),
        fps: f("fps"),
        learner_cpu_us_per_frame: f("learner_cpu_us_per_frame"),
        source_cpu_us_per_frame: f("source_cpu_us_per_frame"),
        p50_us: f("p50_us"),
        p99_us: f("p99_us"),
        max_us: f("max_us"),
        latency_frames: u("latency_frames"),
        paced_fps: f("paced_fps"),
        ..PathResult::default()
    };
    // The script times numpy's fill and checksum alone: its own work, not Rust's.
    r.account(WorkAlone {
        produce_us_per_frame: f("produce_alone_us_per_frame"),
        consume_us_per_frame: f("consume_alone_us_per_frame"),
        frames: 0,
    });
    Ok(Ok(r))
}
