//! `askact bench-transport`: N source processes stream frames into this (learner)
//! process three ways, measured in the same run: iceoryx2 zero-copy (the askact obs
//! service, its real QoS and backpressure), a Unix-domain socket that copies every frame
//! (Rust), and habitat-lab VectorEnv's path (pickled numpy over `multiprocessing` pipes,
//! `benches/vectorenv_pipe.py`). Method: streaming, lossless backpressure, one byte of
//! each frame read by the learner, CPU from /proc (all threads, 100 Hz ticks).
//!
//! Latency comes from a separate paced phase: the sources share one wall-clock schedule,
//! staggered so the frames arrive evenly at `paced_rate_hz` in total (frame k of source i
//! is due at epoch + (k·N + i)/rate), and latency = the learner's wall clock after
//! `receive` − the source's wall clock just before `send` (CLOCK_REALTIME, one clock for
//! every process on the host). The first `warmup_frames` (in total) are sent but not
//! measured. `--wait spin` makes the learner busy-poll instead of sleeping on its
//! listener: the difference between the two is the cost of waking a sleeping process.

use std::io::{Read, Write};
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixListener, UnixStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub use actors::gather::WaitMode;
use anyhow::{bail, Context};
use iceoryx2::prelude::*;
use serde::Serialize;
use shm_schema::{inbox_event, ObsHeader, Transport, TransportConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Source (actor) processes.
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    /// Frames each source sends in the throughput phase.
    #[arg(long, default_value_t = 2000)]
    pub frames: u64,
    /// Frame shapes HxW (RGB): the paper's 480x640 (921,600 bytes) and 128x128.
    #[arg(long, value_delimiter = ',', default_value = "480x640,128x128")]
    pub shapes: Vec<String>,
    /// Aggregate frame rate of the latency phase (frames/s over all sources).
    #[arg(long, default_value_t = 1000)]
    pub paced_rate_hz: u64,
    /// Frames of the latency phase, over all sources (warm-up included).
    #[arg(long, default_value_t = 2200)]
    pub paced_frames: u64,
    /// The first frames of the latency phase (over all sources) that are not measured.
    #[arg(long, default_value_t = 200)]
    pub warmup_frames: u64,
    /// How the learner waits for iceoryx2 frames in the latency phase, one phase per
    /// mode in the same run: `block` sleeps on its listener, `spin` polls shared memory,
    /// `hybrid` polls `--spin-us` after each frame and then sleeps (the gather's
    /// `WaitMode`s). The first mode gives the `iceoryx2` latency fields.
    #[arg(long, value_delimiter = ',', default_value = "block,spin")]
    pub wait: Vec<WaitMode>,
    /// hybrid: microseconds of polling before the learner sleeps.
    #[arg(long, default_value_t = 500)]
    pub spin_us: u64,
    /// Throughput rounds, iceoryx2 and socket in turn; the round with the median ratio
    /// is reported (one preemption on a shared 2-core host swings a single round).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Python interpreter for the pickle baseline.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Write the results as JSON.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
    #[arg(long, value_enum, hide = true)]
    pub role: Option<Role>,
    #[arg(long, hide = true, default_value = "")]
    pub prefix: String,
    #[arg(long, hide = true, default_value_t = 0)]
    pub source_id: u32,
    #[arg(long, hide = true, default_value_t = 0)]
    pub frame_bytes: usize,
    #[arg(long, hide = true, default_value_t = 0.0)]
    pub rate_hz: f64,
    #[arg(long, hide = true, default_value = "")]
    pub socket: String,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Role {
    ShmSource,
    SocketSource,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct PathResult {
    pub frames: u64,
    pub lost: u64,
    pub fps: f64,
    pub learner_cpu_us_per_frame: f64,
    pub source_cpu_us_per_frame: f64,
    /// Latency of the paced phase past warm-up (µs).
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Frames the latency figures are over.
    pub latency_frames: u64,
    /// Frames/s the learner received in the paced phase (its goal: `paced_rate_hz`).
    pub paced_fps: f64,
    /// How late the sources sent against their schedule, p99 (µs): the sources' own
    /// wake-ups from sleep, a gauge of scheduling delay on the host (iceoryx2 path only).
    pub source_late_p99_us: f64,
    /// p99 of each frame's latency less the learner's run-queue wait before it read the
    /// frame (runnable, but its core ran another task; `/proc/thread-self/schedstat`).
    /// What is left is the transport's own cost (iceoryx2 path, `--wait block` only).
    pub p99_less_runqueue_us: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SizeResult {
    pub shape: [usize; 3],
    pub frame_bytes: usize,
    pub iceoryx2: PathResult,
    pub socket: PathResult,
    pub pickle: Option<PathResult>,
    /// The median round's ratio (frames/s of iceoryx2 over the socket's).
    pub ratio_vs_socket: f64,
    /// Every round's ratio, sorted.
    pub ratio_vs_socket_rounds: Vec<f64>,
    pub ratio_vs_pickle: Option<f64>,
    pub lost: u64,
    /// The iceoryx2 latency phase once per `--wait` mode, in the same run.
    pub latency_by_wait: Vec<WaitLatency>,
}

impl SizeResult {
    /// The latency phase run with `wait`, if it ran (the first mode is `iceoryx2`'s).
    pub fn iceoryx2_latency_of(&self, wait: WaitMode) -> Option<&WaitLatency> {
        self.latency_by_wait.iter().skip(1).find(|l| l.wait == wait)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct WaitLatency {
    pub wait: WaitMode,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub lost: u64,
    pub p99_less_runqueue_us: Option<f64>,
    pub source_late_p99_us: f64,
    /// The learner's CPU per frame while it waited this way (spinning costs a core).
    pub learner_cpu_us_per_frame: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub method: &'static str,
    pub actors: usize,
    pub frames_per_source: u64,
    pub paced_rate_hz: u64,
    pub paced_frames: u64,
    pub warmup_frames: u64,
    pub rounds: usize,
    pub wait: Vec<WaitMode>,
    pub spin_us: u64,
    /// `/proc/loadavg` when the bench started: other work on the host shares its cores.
    pub loadavg: String,
    /// Why the pickle baseline did not run, when it did not.
    pub pickle_skipped: Option<String>,
    pub sizes: Vec<SizeResult>,
}

/// CPU time of this process in ns: the sum over its threads of the scheduler's
/// on-CPU time (`/proc/self/task/*/schedstat`, nanosecond resolution).
fn cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
        .filter_map(|s| {
            s.split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
        })
        .sum()
}

/// CPU time of this process in ns including threads that already exited (the socket
/// readers), from `/proc/self/stat` (USER_HZ = 100 on Linux: 10 ms resolution).
fn process_cpu_ns() -> u64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the ")" of the command name: utime is the 12th, stime the 13th.
    let after = stat.rsplit(')').next().unwrap_or("");
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(0)
    };
    (ticks(11) + ticks(12)) * 10_000_000
}

/// How long this thread has waited on a run queue (runnable, not running), ns.
fn runqueue_wait_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p) as usize] as f64 / 1000.0
}

/// Latency samples of the measured (post-warm-up) frames of one phase.
#[derive(Debug, Default)]
struct Latencies {
    /// Per-source sequence numbers below this are warm-up.
    warmup_seq: u64,
    latency_ns: Vec<u64>,
    /// Latency less the learner's run-queue wait before it got to the frame.
    less_runqueue_ns: Vec<u64>,
    late_ns: Vec<u64>,
    first_recv_ns: Option<u64>,
    last_recv_ns: u64,
}

impl Latencies {
    fn new(warmup_seq: u64) -> Latencies {
        Latencies {
            warmup_seq,
            ..Latencies::default()
        }
    }

    /// `runqueue_ns`: how long the receiving thread was runnable but off-CPU since it
    /// last looked (`None` where not measured).
    fn record(
        &mut self,
        seq: u64,
        publish_ns: u64,
        due_ns: u64,
        recv_ns: u64,
        runqueue_ns: Option<u64>,
    ) {
        if seq < self.warmup_seq {
            return;
        }
        let latency_ns = recv_ns.saturating_sub(publish_ns);
        self.latency_ns.push(latency_ns);
        if let Some(wait) = runqueue_ns {
            self.less_runqueue_ns.push(latency_ns.saturating_sub(wait));
        }
        if due_ns > 0 {
            self.late_ns.push(publish_ns.saturating_sub(due_ns));
        }
        self.first_recv_ns.get_or_insert(recv_ns);
        self.last_recv_ns = recv_ns;
    }

    /// Fills the latency fields of `r`.
    fn finish(mut self, r: &mut PathResult) {
        self.latency_ns.sort_unstable();
        self.late_ns.sort_unstable();
        self.less_runqueue_ns.sort_unstable();
        r.p99_less_runqueue_us =
            (!self.less_runqueue_ns.is_empty()).then(|| percentile(&self.less_runqueue_ns, 0.99));
        let n = self.latency_ns.len() as u64;
        r.p50_us = percentile(&self.latency_ns, 0.5);
        r.p99_us = percentile(&self.latency_ns, 0.99);
        r.max_us = percentile(&self.latency_ns, 1.0);
        r.latency_frames = n;
        r.source_late_p99_us = percentile(&self.late_ns, 0.99);
        let span_ns = self
            .first_recv_ns
            .map_or(0, |first| self.last_recv_ns.saturating_sub(first));
        r.paced_fps = if n > 1 && span_ns > 0 {
            (n - 1) as f64 * 1e9 / span_ns as f64
        } else {
            0.0
        };
    }
}

/// The iceoryx2 path streams this many times the frames of the copying paths: it is
/// 10-100x faster, and timed over the same frame count it would last a few ms, where one
/// preemption on a 2-core host swings the figure. Frames/s ratios do not need equal counts.
const SHM_FRAMES_FACTOR: u64 = 10;

fn bench_settings(prefix: &str, actors: usize) -> TransportConfig {
    TransportConfig {
        prefix: prefix.to_string(),
        run_id: "bench".to_string(),
        max_actors: actors.max(1),
        ..TransportConfig::default()
    }
}

/// The wall-clock time (Unix ns) frame `seq` of source `source_id` is due: the sources
/// take turns, so together they send evenly at `rate_hz`. 0 when unpaced.
fn due_ns(epoch_ns: u64, sources: usize, source_id: u32, seq: u64, rate_hz: f64) -> u64 {
    if rate_hz <= 0.0 {
        return 0;
    }
    let slot = seq * sources as u64 + u64::from(source_id);
    epoch_ns + (slot as f64 * 1e9 / rate_hz) as u64
}

fn sleep_until_ns(due_ns: u64) {
    loop {
        let now = shm_schema::now_ns();
        if now >= due_ns {
            return;
        }
        std::thread::sleep(Duration::from_nanos(due_ns - now));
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

/// When the paced schedule starts: far enough ahead that every source has read it.
fn next_epoch_ns() -> u64 {
    shm_schema::now_ns() + 50_000_000
}

fn shm_source(args: &Args) -> anyhow::Result<()> {
    let settings = bench_settings(&args.prefix, args.actors);
    let transport = Transport::new(&settings, &format!("bench-source-{}", args.source_id))?;
    let service = transport.obs_service()?;
    let publisher = transport.obs_publisher(&service, args.frame_bytes)?;
    let inbox = transport.inbox_service(&transport.names().learner_inbox())?;
    let notifier = transport.inbox_notifier(&inbox, "learner inbox")?;
    let epoch_ns = read_epoch_from_stdin()?;
    let cpu0 = cpu_ns();
    for seq in 0..args.frames {
        let due = due_ns(epoch_ns, args.actors, args.source_id, seq, args.rate_hz);
        if due > 0 {
            sleep_until_ns(due);
        }
        let mut sample = loop {
            match publisher.loan_slice_uninit(args.frame_bytes) {
                Ok(s) => break s,
                Err(_) => std::thread::yield_now(),
            }
        };
        *sample.user_header_mut() = ObsHeader {
            actor_id: args.source_id,
            seq,
            frame_bytes: args.frame_bytes as u32,
            // The bench's frames carry their due time here (no episodes in a bench).
            episode_seed: due,
            ..ObsHeader::default()
        };
        // The frame would be rendered in place here; the bench writes one byte.
        sample.payload_mut()[0].write(seq as u8);
        // SAFETY: the payload is plain bytes in shared memory that is mapped and
        // zero-filled (or holds an earlier frame); no byte can hold an invalid value.
        let mut sample = unsafe { sample.assume_init() };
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

fn socket_source(args: &Args) -> anyhow::Result<()> {
    let addr = SocketAddr::from_abstract_name(args.socket.as_bytes())?;
    let mut stream =
        UnixStream::connect_addr(&addr).with_context(|| format!("connecting {}", args.socket))?;
    let mut frame = vec![0u8; 16 + args.frame_bytes];
    // Start together: the learner sends the epoch once every source is connected.
    let mut epoch = [0u8; 8];
    stream.read_exact(&mut epoch)?;
    let epoch_ns = u64::from_le_bytes(epoch);
    let cpu0 = cpu_ns();
    for seq in 0..args.frames {
        let due = due_ns(epoch_ns, args.actors, args.source_id, seq, args.rate_hz);
        if due > 0 {
            sleep_until_ns(due);
        }
        frame[..8].copy_from_slice(&seq.to_le_bytes());
        frame[8..16].copy_from_slice(&shm_schema::now_ns().to_le_bytes());
        frame[16] = seq as u8;
        stream.write_all(&frame)?;
    }
    stream.flush()?;
    drop(stream);
    println!("{}", serde_json::json!({ "cpu_ns": cpu_ns() - cpu0 }));
    Ok(())
}

fn spawn_sources(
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

fn collect_source_cpu(children: Vec<Child>) -> anyhow::Result<u64> {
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

/// One phase of the iceoryx2 path: `frames` per source at `rate_hz` in total (0: as
/// fast as backpressure allows), latency over the frames from `warmup_seq` on.
fn run_shm(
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
    let mut expected = vec![0u64; args.actors];
    let (mut received, mut lost, mut checksum) = (0u64, 0u64, 0u64);
    let mut latencies = Latencies::new(warmup_seq);
    let mut started = None;
    let mut cpu0 = 0;
    let mut idle = Instant::now();
    // (seq, publish ns, due ns, receive ns) of the frames of one drain.
    let mut drained: Vec<(u64, u64, u64, u64)> = Vec::with_capacity(args.actors * 4);
    let mut runqueue_before = runqueue_wait_ns();
    while received < total {
        let mut got = false;
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            let recv_ns = shm_schema::now_ns();
            let h = sample.user_header();
            drained.push((h.seq, h.publish_ns, h.episode_seed, recv_ns));
            if started.is_none() {
                started = Some(Instant::now());
                cpu0 = cpu_ns();
            }
            let src = h.actor_id as usize;
            if let Some(e) = expected.get_mut(src) {
                lost += h.seq.saturating_sub(*e);
                *e = h.seq + 1;
            }
            checksum = checksum.wrapping_add(u64::from(sample.payload()[0]));
            received += 1;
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
            for (seq, publish_ns, due_ns, recv_ns) in drained.drain(..) {
                latencies.record(seq, publish_ns, due_ns, recv_ns, waited);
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
            bail!("iceoryx2 path stalled at {received} of {total} frames (next seq per source {expected:?}, sources {states:?})");
        }
        if received < total {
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
    std::hint::black_box(checksum);
    drop((subscriber, listener, inbox, service));
    // Every source has exited, so this sweep (the last process out) removes all files.
    let _ = transport.close();
    let mut r = PathResult {
        frames: received,
        lost: lost + (total - received),
        fps: received as f64 / elapsed.as_secs_f64().max(1e-9),
        learner_cpu_us_per_frame: learner_cpu as f64 / 1000.0 / received.max(1) as f64,
        source_cpu_us_per_frame: source_cpu as f64 / 1000.0 / received.max(1) as f64,
        ..PathResult::default()
    };
    latencies.finish(&mut r);
    Ok(r)
}

fn run_socket(
    args: &Args,
    frame_bytes: usize,
    frames: u64,
    rate_hz: f64,
    warmup_seq: u64,
) -> anyhow::Result<PathResult> {
    // An abstract socket: no file to clean up, unique per run.
    let name = format!(
        "askact-bench-{}-{}",
        std::process::id(),
        shm_schema::now_ns()
    );
    let addr = SocketAddr::from_abstract_name(name.as_bytes())?;
    let listener = UnixListener::bind_addr(&addr)?;
    let children = spawn_sources(
        args,
        "socket-source",
        frame_bytes,
        frames,
        rate_hz,
        &["--socket".into(), name],
    )?;
    let cpu0 = process_cpu_ns();
    // (seq, publish ns, receive ns) of every frame.
    let (tx, rx) = std::sync::mpsc::channel::<(u64, u64, u64)>();
    let mut readers = Vec::new();
    let mut streams = Vec::new();
    for _ in 0..args.actors {
        streams.push(listener.accept()?.0);
    }
    let epoch_ns = next_epoch_ns();
    for stream in &mut streams {
        stream.write_all(&epoch_ns.to_le_bytes())?;
    }
    for (i, mut stream) in streams.into_iter().enumerate() {
        let tx = tx.clone();
        readers.push(
            std::thread::Builder::new()
                .name(format!("bench-sock-{i}"))
                .spawn(move || -> std::io::Result<(u64, u64)> {
                    // The copy this baseline stands for: kernel buffer into a user buffer.
                    let mut buf = vec![0u8; 16 + frame_bytes];
                    let (mut expected, mut lost) = (0u64, 0u64);
                    while stream.read_exact(&mut buf).is_ok() {
                        let recv_ns = shm_schema::now_ns();
                        let seq = u64::from_le_bytes(buf[..8].try_into().unwrap_or_default());
                        let sent = u64::from_le_bytes(buf[8..16].try_into().unwrap_or_default());
                        lost += seq.saturating_sub(expected);
                        expected = seq + 1;
                        std::hint::black_box(buf[16]);
                        let _ = tx.send((seq, sent, recv_ns));
                    }
                    Ok((expected, lost))
                })?,
        );
    }
    drop(tx);
    let mut latencies = Latencies::new(warmup_seq);
    let mut received = 0u64;
    let mut started = None;
    for (seq, sent_ns, recv_ns) in rx.iter() {
        if started.is_none() {
            started = Some(Instant::now());
        }
        latencies.record(seq, sent_ns, 0, recv_ns, None);
        received += 1;
    }
    let elapsed = started.map(|s| s.elapsed()).unwrap_or_default();
    let mut lost = 0;
    for reader in readers {
        let (_, l) = reader
            .join()
            .map_err(|_| anyhow::anyhow!("socket reader panicked"))??;
        lost += l;
    }
    let learner_cpu = process_cpu_ns() - cpu0;
    let source_cpu = collect_source_cpu(children)?;
    let total = frames * args.actors as u64;
    let mut r = PathResult {
        frames: received,
        lost: lost + total.saturating_sub(received),
        fps: received as f64 / elapsed.as_secs_f64().max(1e-9),
        learner_cpu_us_per_frame: learner_cpu as f64 / 1000.0 / received.max(1) as f64,
        source_cpu_us_per_frame: source_cpu as f64 / 1000.0 / received.max(1) as f64,
        ..PathResult::default()
    };
    latencies.finish(&mut r);
    Ok(r)
}

fn script_path() -> std::path::PathBuf {
    let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/vectorenv_pipe.py");
    if here.exists() {
        return here;
    }
    std::path::PathBuf::from("benches/vectorenv_pipe.py")
}

fn run_pickle(
    args: &Args,
    shape: [usize; 3],
    frames: u64,
    rate_hz: f64,
) -> anyhow::Result<Result<PathResult, String>> {
    let out = Command::new(&args.python)
        .arg(script_path())
        .args([
            "--sources",
            &args.actors.to_string(),
            "--frames",
            &frames.to_string(),
        ])
        .args([
            "--height",
            &shape[0].to_string(),
            "--width",
            &shape[1].to_string(),
        ])
        .args(["--rate-hz", &rate_hz.to_string()])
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
    Ok(Ok(PathResult {
        frames: v["frames"].as_u64().unwrap_or(0),
        lost: v["lost"].as_u64().unwrap_or(0),
        fps: f("fps"),
        learner_cpu_us_per_frame: f("learner_cpu_us_per_frame"),
        source_cpu_us_per_frame: f("source_cpu_us_per_frame"),
        p50_us: f("p50_us"),
        p99_us: f("p99_us"),
        max_us: f("max_us"),
        latency_frames: v["latency_frames"].as_u64().unwrap_or(0),
        ..PathResult::default()
    }))
}

fn parse_shape(s: &str) -> anyhow::Result<[usize; 3]> {
    let (h, w) = s
        .split_once('x')
        .with_context(|| format!("shape {s:?} is not HxW"))?;
    let h: usize = h.parse().with_context(|| format!("shape {s:?}: height"))?;
    let w: usize = w.parse().with_context(|| format!("shape {s:?}: width"))?;
    if h == 0 || w == 0 {
        bail!("shape {s:?} is empty");
    }
    Ok([h, w, 3])
}

/// Throughput from the streaming phase, latency from the paced phase.
fn merge(throughput: PathResult, paced: PathResult) -> PathResult {
    PathResult {
        lost: throughput.lost + paced.lost,
        p50_us: paced.p50_us,
        p99_us: paced.p99_us,
        max_us: paced.max_us,
        latency_frames: paced.latency_frames,
        paced_fps: paced.paced_fps,
        source_late_p99_us: paced.source_late_p99_us,
        p99_less_runqueue_us: paced.p99_less_runqueue_us,
        ..throughput
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.role {
        Some(Role::ShmSource) => return shm_source(&args),
        Some(Role::SocketSource) => return socket_source(&args),
        None => {}
    }
    let report = measure(&args, &mut std::io::stdout())?;
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_vec_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Runs every path at every shape with `args.actors` sources, writing progress lines
/// to `log`. Sources are children of this same binary (`bench-transport --role ..`).
pub fn measure(args: &Args, log: &mut dyn Write) -> anyhow::Result<Report> {
    if args.actors == 0 || args.frames == 0 {
        bail!("--actors and --frames must be at least 1");
    }
    if args.paced_frames <= args.warmup_frames {
        bail!(
            "--paced-frames {} must exceed --warmup-frames {}",
            args.paced_frames,
            args.warmup_frames
        );
    }
    let loadavg = std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .trim()
        .to_string();
    writeln!(log, "load average at start: {loadavg}")?;
    let n = args.actors as u64;
    let rate_hz = args.paced_rate_hz as f64;
    let paced_per_source = args.paced_frames.div_ceil(n);
    let warmup_seq = args.warmup_frames.div_ceil(n);
    let mut sizes = Vec::new();
    let mut pickle_skipped = None;
    for shape in &args.shapes {
        let shape = parse_shape(shape)?;
        let frame_bytes = shape[0] * shape[1] * shape[2];
        // Small frames go fast: send more of them so each phase lasts long enough.
        let frames = args.frames * (921_600 / frame_bytes).clamp(1, 10) as u64;
        writeln!(
            log,
            "{}x{}x3 ({frame_bytes} bytes), {} sources x {frames} frames",
            shape[0], shape[1], args.actors
        )?;
        let mut rounds = Vec::new();
        for _ in 0..args.rounds.max(1) {
            let shm_t = run_shm(
                args,
                frame_bytes,
                frames * SHM_FRAMES_FACTOR,
                0.0,
                0,
                WaitMode::Block,
            )?;
            let socket_t = run_socket(args, frame_bytes, frames, 0.0, 0)?;
            rounds.push((shm_t.fps / socket_t.fps.max(1e-9), shm_t, socket_t));
        }
        rounds.sort_by(|a, b| a.0.total_cmp(&b.0));
        let ratio_vs_socket_rounds: Vec<f64> = rounds.iter().map(|r| r.0).collect();
        let lost_other_rounds: u64 = rounds.iter().map(|r| r.1.lost).sum();
        let (ratio_vs_socket, streamed, socket_streamed) = rounds.swap_remove(rounds.len() / 2);
        let lost_other_rounds = lost_other_rounds - streamed.lost;
        let modes = if args.wait.is_empty() {
            vec![WaitMode::Block]
        } else {
            args.wait.clone()
        };
        let mut latency_by_wait = Vec::new();
        let mut first_paced = None;
        for &wait in &modes {
            let paced = run_shm(
                args,
                frame_bytes,
                paced_per_source,
                rate_hz,
                warmup_seq,
                wait,
            )?;
            latency_by_wait.push(WaitLatency {
                wait,
                p50_us: paced.p50_us,
                p99_us: paced.p99_us,
                max_us: paced.max_us,
                lost: paced.lost,
                p99_less_runqueue_us: paced.p99_less_runqueue_us,
                source_late_p99_us: paced.source_late_p99_us,
                learner_cpu_us_per_frame: paced.learner_cpu_us_per_frame,
            });
            first_paced.get_or_insert(paced);
        }
        let paced_lost: u64 = latency_by_wait.iter().skip(1).map(|l| l.lost).sum();
        let mut shm = merge(streamed, first_paced.unwrap_or_default());
        shm.lost += paced_lost + lost_other_rounds;
        let socket = merge(
            socket_streamed,
            run_socket(args, frame_bytes, paced_per_source, rate_hz, warmup_seq)?,
        );
        let pickle_frames = (frames / 4).max(1);
        let pickle = match run_pickle(args, shape, pickle_frames, 0.0)? {
            Ok(t) => match run_pickle(args, shape, paced_per_source, rate_hz / n as f64)? {
                Ok(p) => Some(merge(t, p)),
                Err(why) => {
                    pickle_skipped = Some(why);
                    None
                }
            },
            Err(why) => {
                pickle_skipped = Some(why);
                None
            }
        };
        if let Some(why) = &pickle_skipped {
            writeln!(log, "  pickle baseline skipped: {why}")?;
        }
        let ratio_vs_pickle = pickle.as_ref().map(|p| shm.fps / p.fps.max(1e-9));
        for (name, r) in [
            ("iceoryx2", Some(&shm)),
            ("unix socket", Some(&socket)),
            ("pickle pipe", pickle.as_ref()),
        ] {
            if let Some(r) = r {
                writeln!(
                    log,
                    "  {name:<12} {:>10.0} frames/s  learner {:>7.2} CPU-us/frame  source {:>7.2} CPU-us/frame  lost {}",
                    r.fps, r.learner_cpu_us_per_frame, r.source_cpu_us_per_frame, r.lost
                )?;
                if r.latency_frames > 0 {
                    writeln!(
                        log,
                        "  {:<12} paced at {:>6.0} frames/s: p50 {:>8.1} us  p99 {:>8.1} us  max {:>8.1} us over {} frames",
                        "", r.paced_fps, r.p50_us, r.p99_us, r.max_us, r.latency_frames
                    )?;
                } else {
                    // The pickle script paces each source on its own and keeps its warm-up.
                    writeln!(
                        log,
                        "  {:<12} paced (per source, warm-up included): p50 {:>8.1} us  p99 {:>8.1} us",
                        "", r.p50_us, r.p99_us
                    )?;
                }
                if name == "iceoryx2" {
                    for l in &latency_by_wait {
                        let less = l
                            .p99_less_runqueue_us
                            .map_or("n/a (spinning)".to_string(), |v| format!("{v:.1} us"));
                        writeln!(
                            log,
                            "  {:<12} wait {:<6} p50 {:>8.1} us  p99 {:>8.1} us  max {:>8.1} us  learner {:>7.2} CPU-us/frame; p99 less run-queue wait {less}; sources' timer wake-ups late by p99 {:.1} us",
                            "",
                            format!("{:?}", l.wait).to_lowercase(),
                            l.p50_us,
                            l.p99_us,
                            l.max_us,
                            l.learner_cpu_us_per_frame,
                            l.source_late_p99_us
                        )?;
                    }
                }
            }
        }
        match ratio_vs_pickle {
            Some(p) => writeln!(
                log,
                "  ratio vs socket {ratio_vs_socket:.1}x, vs pickle {p:.1}x"
            )?,
            None => writeln!(log, "  ratio vs socket {ratio_vs_socket:.1}x")?,
        }
        writeln!(
            log,
            "  ratio vs socket per round (sorted; the median is reported): {}",
            ratio_vs_socket_rounds
                .iter()
                .map(|r| format!("{r:.1}x"))
                .collect::<Vec<_>>()
                .join(" ")
        )?;
        sizes.push(SizeResult {
            shape,
            frame_bytes,
            lost: shm.lost,
            iceoryx2: shm,
            socket,
            pickle,
            ratio_vs_socket,
            ratio_vs_socket_rounds,
            ratio_vs_pickle,
            latency_by_wait,
        });
    }
    Ok(Report {
        method: "streaming, N source processes -> 1 learner process, lossless backpressure; throughput from unpaced phases, iceoryx2 and socket in turn for `rounds` rounds, the median-ratio round reported; p50/p99/max latency (CLOCK_REALTIME before send -> after receive) from a phase where the sources take turns on one schedule, paced_rate_hz in total, the first warmup_frames not measured; CPU from /proc (100 Hz ticks)",
        actors: args.actors,
        frames_per_source: args.frames,
        paced_rate_hz: args.paced_rate_hz,
        paced_frames: args.paced_frames,
        warmup_frames: args.warmup_frames,
        rounds: args.rounds.max(1),
        wait: args.wait.clone(),
        spin_us: args.spin_us,
        loadavg,
        pickle_skipped,
        sizes,
    })
}
