//! The source (actor) processes of the Rust paths: children of this binary, started
//! together on one wall-clock schedule.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{bail, Context};

use super::Args;

/// The wall-clock time (Unix ns) frame `seq` of source `source_id` is due: the sources
/// take turns, so together they send evenly at `rate_hz`. 0 when unpaced.
pub fn due_ns(epoch_ns: u64, sources: usize, source_id: u32, seq: u64, rate_hz: f64) -> u64 {
    if rate_hz <= 0.0 {
        return 0;
    }
    let slot = seq * sources as u64 + u64::from(source_id);
    epoch_ns + (slot as f64 * 1e9 / rate_hz) as u64
}

/// Sleeps until frame `seq` is due; how late the source woke (ns), 0 when unpaced.
pub fn wait_until_due(args: &Args, epoch_ns: u64, seq: u64) -> u64 {
    let due = due_ns(epoch_ns, args.actors, args.source_id, seq, args.rate_hz);
    if due == 0 {
        return 0;
    }
    loop {
        let now = shm_schema::now_ns();
        if now >= due {
            return now - due;
        }
        std::thread::sleep(Duration::from_nanos(due - now));
    }
}

/// When the paced schedule starts: far enough ahead that every source has read it.
pub fn next_epoch_ns() -> u64 {
    shm_schema::now_ns() + 50_000_000
}

pub fn spawn_sources(
    args: &Args,
    role: &str,
    frame_bytes: usize,
    frames: u64,
    rate_hz: f64,
    extra: &[String],
) -> anyhow::Result<Vec<Child>> {
    let exe = std::env::current_exe().context("finding the askact binary")?;
    (0..args.actors)
        .map(|id| {
            Command::new(&exe)
                .args([
                    "bench-transport",
                    "--role",
                    role,
                    "--source-id",
                    &id.to_string(),
                ])
                .args([
                    "--actors",
                    &args.actors.to_string(),
                    "--frames",
                    &frames.to_string(),
                ])
                .args([
                    "--frame-bytes",
                    &frame_bytes.to_string(),
                    "--rate-hz",
                    &rate_hz.to_string(),
                ])
                .args(extra)
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .spawn()
                .context("spawning a bench source")
        })
        .collect()
}

/// Waits for every source; the sum of the CPU ns they report.
pub fn collect_source_cpu(children: Vec<Child>) -> anyhow::Result<u64> {
    let mut total = 0;
    for child in children {
        let out = child.wait_with_output()?;
        if !out.status.success() {
            bail!("a bench source failed ({})", out.status);
        }
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).context("source output")?;
        total += v["cpu_ns"].as_u64().unwrap_or(0);
    }
    Ok(total)
}
