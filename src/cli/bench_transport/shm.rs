//! The iceoryx2 path: each source fills every byte of its frame in a loaned
//! shared-memory sample (the askact obs service, its real QoS and backpressure) and the
//! learner checksums the frame in place, zero-copy.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use iceoryx2::prelude::*;
use shm_schema::{inbox_event, ObsHeader, Transport, TransportConfig};

use super::clock::{cpu_ns, runqueue_wait_ns, Latencies};
use super::sources::{collect_source_cpu, next_epoch_ns, spawn_sources, wait_until_due};
use super::work::{fill_frame, Tally};
use super::{Args, PathResult, WaitMode};

fn bench_settings(prefix: &str, actors: usize) -> TransportConfig {
    TransportConfig {
        prefix: prefix.to_string(),
        run_id: "bench".to_string(),
        max_actors: actors.max(1),
        ..TransportConfig::default()
    }
}

/// The start barrier of an iceoryx2 source: the learner writes the schedule's epoch
/// (Unix ns) to the source's stdin once it has subscribed.
fn read_epoch_from_stdin() -> anyhow::Result<u64> {
    let mut line = String::new();
    std::io::stdin()
        .read_line(&mut line)
        .context("reading the start epoch")?;
    line.trim()
        .parse()
        .with_context(|| format!("start epoch {line:?}"))
}

pub fn shm_source(args: &Args) -> anyhow::Result<()> {
    let settings = bench_settings(&args.prefix, args.actors);
    let transport = Transport::new(&settings, &format!("bench-source-{}", args.source_id))?;
    let service = transport.obs_service()?;
    let publisher = transport.obs_publisher(&service, args.frame_bytes)?;
    let inbox = transport.inbox_service(&transport.names().learner_inbox())?;
    let notifier = transport.inbox_notifier(&inbox, "learner inbox")?;
    let epoch_ns = read_epoch_from_stdin()?;
    let cpu0 = cpu_ns();
    for seq in 0..args.frames {
        let late_ns = wait_until_due(args, epoch_ns, seq);
        // While the learner holds every sample, wait as the actor does (backpressure).
        let sample = loop {
            match publisher.loan_slice_uninit(args.frame_bytes) {
                Ok(s) => break s,
                Err(_) => {
                    if transport.node().wait(Duration::from_millis(1)).is_err() {
                        bail!("termination requested");
                    }
                }
            }
        };
        // SAFETY: the payload is plain bytes in shared memory that is mapped and
        // zero-filled (or holds an earlier frame); no byte can hold an invalid value,
        // and `fill_frame` writes every one of them before the sample is sent.
        let mut sample = unsafe { sample.assume_init() };
        // The renderer's work: every byte of the frame, written in place.
        fill_frame(sample.payload_mut(), seq);
        *sample.user_header_mut() = ObsHeader {
            actor_id: args.source_id,
            seq,
            frame_bytes: args.frame_bytes as u32,
            // The bench's frames carry how late the source woke here (no episodes).
            episode_seed: late_ns,
            ..ObsHeader::default()
        };
        sample.user_header_mut().publish_ns = shm_schema::now_ns();
        sample.send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
        let _ = notifier.notify_with_custom_event_id(EventId::new(inbox_event::OBS));
    }
    println!("{}", serde_json::json!({ "cpu_ns": cpu_ns() - cpu0 }));
    drop((notifier, inbox, publisher, service));
    let _ = transport.close();
    // A subscriber keeps a departed publisher's undelivered samples (expired connection
    // buffer), so the source may leave as soon as it has sent.
    Ok(())
}

/// One phase of the iceoryx2 path: `frames` per source at `rate_hz` in total (0: as
/// fast as backpressure allows), latency over the frames from `warmup_seq` on.
pub fn run_shm(
    args: &Args,
    frame_bytes: usize,
    frames: u64,
    rate_hz: f64,
    warmup_seq: u64,
    wait: WaitMode,
) -> anyhow::Result<PathResult> {
    let prefix = format!(
        "bench-{}-{}",
        std::process::id(),
        shm_schema::now_ns() % 1_000_000_007
    );
    shm_schema::sweep_run_resources(&prefix)?;
    let settings = bench_settings(&prefix, args.actors);
    let transport = Transport::new(&settings, "bench-learner")?;
    let service = transport.obs_service()?;
    let inbox = transport.inbox_service(&transport.names().learner_inbox())?;
    let listener = transport.inbox_listener(&inbox, "learner inbox")?;
    let mut children = spawn_sources(
        args,
        "shm-source",
        frame_bytes,
        frames,
        rate_hz,
        &["--prefix".into(), prefix.clone()],
    )?;
    // The start barrier: once every source's publisher exists, subscribe, then hand
    // every source the schedule's epoch.
    while service.dynamic_config().number_of_publishers() < args.actors {
        if let Some(status) = children
            .iter_mut()
            .find_map(|c| c.try_wait().ok().flatten())
        {
            bail!("a bench source exited before starting ({status})");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let subscriber = transport.obs_subscriber(&service)?;
    let epoch_ns = next_epoch_ns();
    for child in &mut children {
        let mut stdin = child.stdin.take().context("a bench source's stdin")?;
        writeln!(stdin, "{epoch_ns}").context("starting a bench source")?;
    }
    let total = frames * args.actors as u64;
    let paced = rate_hz > 0.0;
    let mut tally = Tally::new(args.actors);
    let mut latencies = Latencies::new(warmup_seq);
    let mut started = None;
    let mut cpu0 = 0;
    let mut idle = Instant::now();
    // (seq, publish ns, late ns, receive ns) of the frames of one drain.
    let mut drained: Vec<(u64, u64, u64, u64)> = Vec::with_capacity(args.actors * 4);
    let mut runqueue_before = runqueue_wait_ns();
    while tally.frames_checked < total {
        let mut got = false;
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            let recv_ns = shm_schema::now_ns();
            if started.is_none() {
                started = Some(Instant::now());
                cpu0 = cpu_ns();
            }
            let h = sample.user_header();
            drained.push((h.seq, h.publish_ns, h.episode_seed, recv_ns));
            // The learner's batch build: every byte, read in place in shared memory.
            tally.check(h.actor_id as usize, h.seq, sample.payload());
            got = true;
        }
        if got {
            idle = Instant::now();
            // Read after the drain, so reading does not delay the frames: the wait since
            // the last drain includes this wake-up's.
            let runqueue_now = runqueue_wait_ns();
            let waited = runqueue_now.saturating_sub(runqueue_before);
            runqueue_before = runqueue_now;
            // Only a learner that sleeps between frames waits on the run queue just for
            // the wake-up; a spinning one is preempted between frames, which no frame waits for.
            let waited = (wait != WaitMode::Spin).then_some(waited);
            for (seq, publish_ns, late_ns, recv_ns) in drained.drain(..) {
                latencies.record(seq, publish_ns, paced.then_some(late_ns), recv_ns, waited);
            }
        } else if idle.elapsed() > Duration::from_secs(30) {
            let states: Vec<String> = children
                .iter_mut()
                .map(|c| match c.try_wait() {
                    Ok(Some(status)) => format!("exited {status}"),
                    _ => format!(
                        "running ({})",
                        std::fs::read_to_string(format!("/proc/{}/wchan", c.id()))
                            .unwrap_or_default()
                    ),
                })
                .collect();
            bail!(
                "iceoryx2 path stalled at {} of {total} frames (sources {states:?})",
                tally.frames_checked
            );
        }
        if tally.frames_checked < total {
            // hybrid polls for `spin_us` after the last frame, then sleeps like block.
            let wait = match wait {
                WaitMode::Hybrid if idle.elapsed() < Duration::from_micros(args.spin_us) => {
                    WaitMode::Spin
                }
                WaitMode::Hybrid => WaitMode::Block,
                other => other,
            };
            match wait {
                WaitMode::Block | WaitMode::Hybrid => {
                    listener
                        .timed_wait(|_| {}, Duration::from_millis(10))
                        .map_err(|e| anyhow::anyhow!("wait: {e:?}"))?;
                }
                WaitMode::Spin => {
                    if got {
                        listener
                            .try_wait(|_| {})
                            .map_err(|e| anyhow::anyhow!("wait: {e:?}"))?;
                    }
                    std::hint::spin_loop();
                }
            }
        }
    }
    let elapsed = started.map(|s| s.elapsed()).unwrap_or_default();
    let learner_cpu = cpu_ns() - cpu0;
    let source_cpu = collect_source_cpu(children)?;
    drop((subscriber, listener, inbox, service));
    // Every source has exited, so this sweep (the last process out) removes all files.
    let _ = transport.close();
    let mut r = PathResult::from_tally(&tally, total, elapsed, learner_cpu, source_cpu);
    latencies.finish(&mut r);
    Ok(r)
}
