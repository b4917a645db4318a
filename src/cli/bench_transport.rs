//! `askact bench-transport`: N source processes stream frames into this (learner)
//! process three ways, measured in the same run: iceoryx2 zero-copy (the askact obs
//! service, its real QoS and backpressure), a Unix-domain socket that copies every frame
//! (Rust), and habitat-lab VectorEnv's path (pickled numpy over `multiprocessing` pipes,
//! `benches/vectorenv_pipe.py`). Method: streaming, lossless backpressure, one byte of
//! each frame read by the learner, CPU from /proc (all threads, 100 Hz ticks), latency =
//! receive wall clock − send wall clock, measured in a separate paced phase.

use std::io::{Read, Write};
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixListener, UnixStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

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
    /// Frames each source sends in the latency phase.
    #[arg(long, default_value_t = 500)]
    pub paced_frames: u64,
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
    pub p50_us: f64,
    pub p99_us: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SizeResult {
    pub shape: [usize; 3],
    pub frame_bytes: usize,
    pub iceoryx2: PathResult,
    pub socket: PathResult,
    pub pickle: Option<PathResult>,
    pub ratio_vs_socket: f64,
    pub ratio_vs_pickle: Option<f64>,
    pub lost: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub method: &'static str,
    pub actors: usize,
    pub frames_per_source: u64,
    pub paced_rate_hz: u64,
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

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p) as usize] as f64 / 1000.0
}

fn bench_settings(prefix: &str, actors: usize) -> TransportConfig {
    TransportConfig {
        prefix: prefix.to_string(),
        run_id: "bench".to_string(),
        max_actors: actors.max(1),
        ..TransportConfig::default()
    }
}

fn pace(start: Instant, n: u64, rate_hz: f64) {
    if rate_hz > 0.0 {
        let due = start + Duration::from_secs_f64(n as f64 / rate_hz);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

fn shm_source(args: &Args) -> anyhow::Result<()> {
    let settings = bench_settings(&args.prefix, args.actors);
    let transport = Transport::new(&settings, &format!("bench-source-{}", args.source_id))?;
    let service = transport.obs_service()?;
    let publisher = transport.obs_publisher(&service, args.frame_bytes)?;
    let inbox = transport.inbox_service(&transport.names().learner_inbox())?;
    let notifier = transport.inbox_notifier(&inbox, "learner inbox")?;
    // Start together: the learner subscribes only once every source's publisher exists.
    while service.dynamic_config().number_of_subscribers() == 0 {
        std::thread::sleep(Duration::from_millis(1));
    }
    let cpu0 = cpu_ns();
    let start = Instant::now();
    for seq in 0..args.frames {
        pace(start, seq, args.rate_hz);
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
    // Start together: the learner sends one byte once every source is connected.
    let mut go = [0u8; 1];
    stream.read_exact(&mut go)?;
    let cpu0 = cpu_ns();
    let start = Instant::now();
    for seq in 0..args.frames {
        pace(start, seq, args.rate_hz);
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

fn run_shm(
    args: &Args,
    frame_bytes: usize,
    frames: u64,
    rate_hz: f64,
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
    // The start barrier: subscribing is the sources' signal to go.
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
    let total = frames * args.actors as u64;
    let mut expected = vec![0u64; args.actors];
    let (mut received, mut lost, mut checksum) = (0u64, 0u64, 0u64);
    let mut latencies = Vec::with_capacity(total as usize);
    let mut started = None;
    let mut cpu0 = 0;
    let mut idle = Instant::now();
    while received < total {
        let mut got = false;
        while let Some(sample) = subscriber
            .receive()
            .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
        {
            let h = sample.user_header();
            if started.is_none() {
                started = Some(Instant::now());
                cpu0 = cpu_ns();
            }
            latencies.push(shm_schema::now_ns().saturating_sub(h.publish_ns));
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
            listener
                .timed_wait(|_| {}, Duration::from_millis(10))
                .map_err(|e| anyhow::anyhow!("wait: {e:?}"))?;
        }
    }
    let elapsed = started.map(|s| s.elapsed()).unwrap_or_default();
    let learner_cpu = cpu_ns() - cpu0;
    let source_cpu = collect_source_cpu(children)?;
    std::hint::black_box(checksum);
    drop((subscriber, listener, inbox, service));
    // Every source has exited, so this sweep (the last process out) removes all files.
    let _ = transport.close();
    latencies.sort_unstable();
    Ok(PathResult {
        frames: received,
        lost: lost + (total - received),
        fps: received as f64 / elapsed.as_secs_f64().max(1e-9),
        learner_cpu_us_per_frame: learner_cpu as f64 / 1000.0 / received.max(1) as f64,
        source_cpu_us_per_frame: source_cpu as f64 / 1000.0 / received.max(1) as f64,
        p50_us: percentile(&latencies, 0.5),
        p99_us: percentile(&latencies, 0.99),
    })
}

fn run_socket(
    args: &Args,
    frame_bytes: usize,
    frames: u64,
    rate_hz: f64,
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
    let (tx, rx) = std::sync::mpsc::channel::<(u64, u64, u64)>();
    let mut readers = Vec::new();
    let mut streams = Vec::new();
    for _ in 0..args.actors {
        streams.push(listener.accept()?.0);
    }
    for stream in &mut streams {
        stream.write_all(&[1])?;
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
                        let seq = u64::from_le_bytes(buf[..8].try_into().unwrap_or_default());
                        let sent = u64::from_le_bytes(buf[8..16].try_into().unwrap_or_default());
                        lost += seq.saturating_sub(expected);
                        expected = seq + 1;
                        let _ = tx.send((
                            shm_schema::now_ns().saturating_sub(sent),
                            u64::from(buf[16]),
                            0,
                        ));
                    }
                    Ok((expected, lost))
                })?,
        );
    }
    drop(tx);
    let mut latencies = Vec::new();
    let mut started = None;
    for (latency, _, _) in rx.iter() {
        if started.is_none() {
            started = Some(Instant::now());
        }
        latencies.push(latency);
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
    let received = latencies.len() as u64;
    let total = frames * args.actors as u64;
    latencies.sort_unstable();
    Ok(PathResult {
        frames: received,
        lost: lost + total.saturating_sub(received),
        fps: received as f64 / elapsed.as_secs_f64().max(1e-9),
        learner_cpu_us_per_frame: learner_cpu as f64 / 1000.0 / received.max(1) as f64,
        source_cpu_us_per_frame: source_cpu as f64 / 1000.0 / received.max(1) as f64,
        p50_us: percentile(&latencies, 0.5),
        p99_us: percentile(&latencies, 0.99),
    })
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
    let per_source_hz = args.paced_rate_hz as f64 / args.actors as f64;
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
        let shm = merge(
            run_shm(args, frame_bytes, frames, 0.0)?,
            run_shm(args, frame_bytes, args.paced_frames, per_source_hz)?,
        );
        let socket = merge(
            run_socket(args, frame_bytes, frames, 0.0)?,
            run_socket(args, frame_bytes, args.paced_frames, per_source_hz)?,
        );
        let pickle_frames = (frames / 4).max(1);
        let pickle = match run_pickle(args, shape, pickle_frames, 0.0)? {
            Ok(t) => match run_pickle(args, shape, args.paced_frames, per_source_hz)? {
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
        let ratio_vs_socket = shm.fps / socket.fps.max(1e-9);
        let ratio_vs_pickle = pickle.as_ref().map(|p| shm.fps / p.fps.max(1e-9));
        for (name, r) in [
            ("iceoryx2", Some(&shm)),
            ("unix socket", Some(&socket)),
            ("pickle pipe", pickle.as_ref()),
        ] {
            if let Some(r) = r {
                writeln!(
                    log,
                    "  {name:<12} {:>10.0} frames/s  learner {:>7.2} CPU-us/frame  source {:>7.2} CPU-us/frame  p50 {:>8.1} us  p99 {:>8.1} us  lost {}",
                    r.fps, r.learner_cpu_us_per_frame, r.source_cpu_us_per_frame, r.p50_us, r.p99_us, r.lost
                )?;
            }
        }
        match ratio_vs_pickle {
            Some(p) => writeln!(
                log,
                "  ratio vs socket {ratio_vs_socket:.1}x, vs pickle {p:.1}x"
            )?,
            None => writeln!(log, "  ratio vs socket {ratio_vs_socket:.1}x")?,
        }
        sizes.push(SizeResult {
            shape,
            frame_bytes,
            lost: shm.lost,
            iceoryx2: shm,
            socket,
            pickle,
            ratio_vs_socket,
            ratio_vs_pickle,
        });
    }
    Ok(Report {
        method: "streaming, N source processes -> 1 learner process, lossless backpressure; throughput from an unpaced phase, p50/p99 latency (send->receive wall clock) from a phase paced at paced_rate_hz in total; CPU from /proc (100 Hz ticks)",
        actors: args.actors,
        frames_per_source: args.frames,
        paced_rate_hz: args.paced_rate_hz,
        pickle_skipped,
        sizes,
    })
}
