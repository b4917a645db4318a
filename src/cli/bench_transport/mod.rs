//! `askact bench-transport`: N source processes stream frames into this (learner)
//! process three ways, measured in the same run: iceoryx2 zero-copy (the askact obs
//! service, its real QoS and backpressure), a Unix-domain socket that copies every frame
//! (Rust), and habitat-lab VectorEnv's path (a step command and a synchronous reply with
//! the pickled observation over duplex `multiprocessing` pipes,
//! `benches/vectorenv_pipe.py`). Every path does the same work on every frame: the
//! source writes every byte (`work::fill_frame`), the learner reads every byte and
//! checks the frame's seq from its content (`work::consume_frame`). That work is also
//! timed alone, and the CPU the transport adds is the total less it.
//!
//! Latency comes from a separate paced phase: the sources share one wall-clock schedule,
//! staggered so the frames arrive evenly at `paced_rate_hz` in total (frame k of source i
//! is due at epoch + (k·N + i)/rate), and latency = the learner's wall clock after
//! `receive` − the source's wall clock just before `send` (CLOCK_REALTIME, one clock for
//! every process on the host). The first `warmup_frames` (in total) are sent but not
//! measured. `--wait spin` makes the learner busy-poll instead of sleeping on its
//! listener: the difference between the two is the cost of waking a sleeping process.

mod clock;
mod pickle;
pub mod section;
mod shm;
mod socket;
mod sources;
mod work;

use std::io::Write;
use std::time::Duration;

pub use ::gather::WaitMode;
use anyhow::{bail, Context};
use serde::Serialize;

pub use work::WorkAlone;

/// What each reported figure measures, one line each (the log, the report's notes).
pub const FIGURES: [&str; 7] = [
    "frames/s: frames the learner received and checksummed (every byte) per second of wall time, unpaced, each path's median round",
    "transport CPU per frame: CPU of the sources and the learner over the unpaced phase ÷ frames, less the same fill and checksum timed alone (µs)",
    "total CPU per frame: CPU of the sources and the learner over the unpaced phase ÷ frames (µs), the fill and checksum included",
    "work alone: the fill (every byte written) plus the checksum (every byte read) of one frame, timed in one thread with no transport (µs)",
    "p50/p99 latency: CLOCK_REALTIME just before the source sends → just after the learner receives, paced at paced_rate_hz in total, past warm-up",
    "frames lost: frames missing from a source's seq, plus frames whose bytes do not match their seq, over every phase and round",
    "bytes checked: bytes the learner checksummed, over every phase and round (every frame sent × its size when nothing is lost)",
];

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Source (actor) processes.
    #[arg(long, default_value_t = 2)]
    pub actors: usize,
    /// Frames each source sends in each throughput round, the same on every path.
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
    /// Throughput rounds, every path in turn (iceoryx2, socket, pickle); each path's
    /// median-frames/s round is reported (one preemption on a shared 2-core host swings
    /// a single round).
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
    /// Frames received in the throughput phase reported.
    pub frames: u64,
    /// Frames the sources sent, over every phase and round of this path.
    pub frames_sent: u64,
    /// Frames whose every byte the learner read, over every phase and round.
    pub frames_checked: u64,
    pub bytes_checked: u64,
    /// Frames missing from a source's seq, over every phase and round.
    pub lost: u64,
    /// Frames whose content is not the frame their seq names.
    pub corrupt: u64,
    pub fps: f64,
    pub learner_cpu_us_per_frame: f64,
    pub source_cpu_us_per_frame: f64,
    /// Sources plus learner.
    pub total_cpu_us_per_frame: f64,
    /// The same fill and checksum timed alone (µs per frame).
    pub produce_alone_us_per_frame: f64,
    pub consume_alone_us_per_frame: f64,
    /// `total_cpu_us_per_frame` less the work alone: what the transport adds.
    pub transport_cpu_us_per_frame: f64,
    /// Latency of the paced phase past warm-up (µs).
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Frames the latency figures are over.
    pub latency_frames: u64,
    /// Frames/s the learner received in the paced phase (its goal: `paced_rate_hz`).
    pub paced_fps: f64,
    /// How late the sources woke against their schedule, p99 (µs): a gauge of
    /// scheduling delay on the host (iceoryx2 path only).
    pub source_late_p99_us: f64,
    /// p99 of each frame's latency less the learner's run-queue wait before it read the
    /// frame (runnable, but its core ran another task; `/proc/thread-self/schedstat`).
    /// What is left is the transport's own cost (iceoryx2 path, `--wait block` only).
    pub p99_less_runqueue_us: Option<f64>,
}

impl PathResult {
    /// A phase's result from what its consumer saw, `sent` frames having been sent.
    fn from_tally(
        tally: &work::Tally,
        sent: u64,
        elapsed: Duration,
        learner_cpu_ns: u64,
        source_cpu_ns: u64,
    ) -> PathResult {
        let frames = tally.frames_checked;
        let per_frame = |ns: u64| ns as f64 / 1000.0 / frames.max(1) as f64;
        PathResult {
            frames,
            frames_sent: sent,
            frames_checked: frames,
            bytes_checked: tally.bytes_checked,
            lost: tally.lost + sent.saturating_sub(frames),
            corrupt: tally.corrupt,
            fps: frames as f64 / elapsed.as_secs_f64().max(1e-9),
            learner_cpu_us_per_frame: per_frame(learner_cpu_ns),
            source_cpu_us_per_frame: per_frame(source_cpu_ns),
            ..PathResult::default()
        }
    }

    /// Sets the CPU figures from the phase's CPU and the work timed alone.
    fn account(&mut self, alone: WorkAlone) {
        self.total_cpu_us_per_frame = self.learner_cpu_us_per_frame + self.source_cpu_us_per_frame;
        self.produce_alone_us_per_frame = alone.produce_us_per_frame;
        self.consume_alone_us_per_frame = alone.consume_us_per_frame;
        self.transport_cpu_us_per_frame =
            self.total_cpu_us_per_frame - alone.produce_us_per_frame - alone.consume_us_per_frame;
    }

    /// Adds another phase's frame counts (its figures are not this one's).
    fn absorb_counts(&mut self, other: &PathResult) {
        self.frames_sent += other.frames_sent;
        self.frames_checked += other.frames_checked;
        self.bytes_checked += other.bytes_checked;
        self.lost += other.lost;
        self.corrupt += other.corrupt;
    }

    /// Throughput and CPU from this (unpaced) phase, latency from `paced`.
    fn with_latency_of(mut self, paced: &PathResult) -> PathResult {
        self.absorb_counts(paced);
        PathResult {
            p50_us: paced.p50_us,
            p99_us: paced.p99_us,
            max_us: paced.max_us,
            latency_frames: paced.latency_frames,
            paced_fps: paced.paced_fps,
            source_late_p99_us: paced.source_late_p99_us,
            p99_less_runqueue_us: paced.p99_less_runqueue_us,
            ..self
        }
    }
}

/// The round with the median frames/s, carrying every round's frame counts.
fn median_round(mut rounds: Vec<PathResult>) -> PathResult {
    rounds.sort_by(|a, b| a.fps.total_cmp(&b.fps));
    let mut median = rounds.swap_remove(rounds.len() / 2);
    for other in &rounds {
        median.absorb_counts(other);
    }
    median
}

#[derive(Debug, Clone, Serialize)]
pub struct SizeResult {
    pub shape: [usize; 3],
    pub frame_bytes: usize,
    pub iceoryx2: PathResult,
    pub socket: PathResult,
    pub pickle: Option<PathResult>,
    /// Frames/s of iceoryx2 over the socket's (each path's median round).
    pub ratio_vs_socket: f64,
    /// Every round's ratio, sorted.
    pub ratio_vs_socket_rounds: Vec<f64>,
    pub ratio_vs_pickle: Option<f64>,
    /// The socket's transport CPU per frame over iceoryx2's.
    pub transport_cpu_ratio_vs_socket: Option<f64>,
    pub transport_cpu_ratio_vs_pickle: Option<f64>,
    /// iceoryx2's frames lost or corrupt, over every phase and round.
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
    pub corrupt: u64,
    pub p99_less_runqueue_us: Option<f64>,
    pub source_late_p99_us: f64,
    /// The learner's CPU per frame while it waited this way (spinning costs a core).
    pub learner_cpu_us_per_frame: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub method: &'static str,
    /// What each figure measures, one line each.
    pub figures: Vec<&'static str>,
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

fn parse_shape(s: &str) -> anyhow::Result<[usize; 3]> {
    let (h, w) = s
        .split_once('x')
        .with_context(|| format!("shape {s:?} is not HxW"))?;
    let h: usize = h.parse().with_context(|| format!("shape {s:?}: height"))?;
    let w: usize = w.parse().with_context(|| format!("shape {s:?}: width"))?;
    if h * w * 3 < work::MIN_FRAME_BYTES {
        bail!(
            "shape {s:?}: a frame needs at least {} bytes to carry its seq",
            work::MIN_FRAME_BYTES
        );
    }
    Ok([h, w, 3])
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.role {
        Some(Role::ShmSource) => return shm::shm_source(&args),
        Some(Role::SocketSource) => return socket::socket_source(&args),
        None => {}
    }
    let report = measure(&args, &mut std::io::stdout())?;
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_vec_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// At most this many frames of the work timed alone per round (as many as the round's
/// stream otherwise: the figure it is subtracted from is averaged over as many).
const ALONE_FRAMES_MAX: u64 = 10_000;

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
    for figure in FIGURES {
        writeln!(log, "  {figure}")?;
    }
    let n = args.actors as u64;
    let rate_hz = args.paced_rate_hz as f64;
    let paced_per_source = args.paced_frames.div_ceil(n);
    let warmup_seq = args.warmup_frames.div_ceil(n);
    let rounds = args.rounds.max(1);
    let mut sizes = Vec::new();
    let mut pickle_skipped: Option<String> = None;
    for shape in &args.shapes {
        let shape = parse_shape(shape)?;
        let frame_bytes = shape[0] * shape[1] * shape[2];
        // Small frames go fast: send more of them so each phase lasts long enough.
        let frames = args.frames * (921_600 / frame_bytes).clamp(1, 10) as u64;
        writeln!(
            log,
            "{}x{}x3 ({frame_bytes} bytes), {} sources x {frames} frames, {rounds} round(s) per path",
            shape[0], shape[1], args.actors
        )?;
        let (mut shm_rounds, mut socket_rounds, mut pickle_rounds) =
            (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..rounds {
            let alone = work::time_work_alone(frame_bytes, (frames * n).min(ALONE_FRAMES_MAX));
            let mut shm_t = shm::run_shm(args, frame_bytes, frames, 0.0, 0, WaitMode::Block)?;
            shm_t.account(alone);
            shm_rounds.push(shm_t);
            let mut socket_t = socket::run_socket(args, frame_bytes, frames, 0.0, 0)?;
            socket_t.account(alone);
            socket_rounds.push(socket_t);
            if pickle_skipped.is_none() {
                match pickle::run_pickle(args, shape, frames, 0.0, 0)? {
                    Ok(p) => pickle_rounds.push(p),
                    Err(why) => pickle_skipped = Some(why),
                }
            }
        }
        let mut ratio_vs_socket_rounds: Vec<f64> = shm_rounds
            .iter()
            .zip(&socket_rounds)
            .map(|(s, k)| s.fps / k.fps.max(1e-9))
            .collect();
        ratio_vs_socket_rounds.sort_by(f64::total_cmp);
        let streamed = median_round(shm_rounds);
        let socket_streamed = median_round(socket_rounds);
        let pickle_streamed = (pickle_rounds.len() == rounds && pickle_skipped.is_none())
            .then(|| median_round(pickle_rounds));
        let modes = if args.wait.is_empty() {
            vec![WaitMode::Block]
        } else {
            args.wait.clone()
        };
        let mut latency_by_wait = Vec::new();
        let mut paced_phases = Vec::new();
        for &wait in &modes {
            let paced = shm::run_shm(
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
                corrupt: paced.corrupt,
                p99_less_runqueue_us: paced.p99_less_runqueue_us,
                source_late_p99_us: paced.source_late_p99_us,
                learner_cpu_us_per_frame: paced.learner_cpu_us_per_frame,
            });
            paced_phases.push(paced);
        }
        let mut shm = streamed.with_latency_of(&paced_phases[0]);
        for other in &paced_phases[1..] {
            shm.absorb_counts(other);
        }
        let socket_paced =
            socket::run_socket(args, frame_bytes, paced_per_source, rate_hz, warmup_seq)?;
        let socket = socket_streamed.with_latency_of(&socket_paced);
        let pickle = match pickle_streamed {
            Some(t) => {
                match pickle::run_pickle(
                    args,
                    shape,
                    paced_per_source,
                    rate_hz,
                    args.warmup_frames,
                )? {
                    Ok(p) => Some(t.with_latency_of(&p)),
                    Err(why) => {
                        pickle_skipped = Some(why);
                        None
                    }
                }
            }
            None => None,
        };
        if let Some(why) = &pickle_skipped {
            writeln!(log, "  pickle baseline skipped: {why}")?;
        }
        let ratio_vs_pickle = pickle.as_ref().map(|p| shm.fps / p.fps.max(1e-9));
        let cpu_ratio = |baseline: &PathResult| {
            (shm.transport_cpu_us_per_frame > 0.0)
                .then(|| baseline.transport_cpu_us_per_frame / shm.transport_cpu_us_per_frame)
        };
        let transport_cpu_ratio_vs_socket = cpu_ratio(&socket);
        let transport_cpu_ratio_vs_pickle = pickle.as_ref().and_then(cpu_ratio);
        write_size(log, &shm, &socket, pickle.as_ref(), &latency_by_wait)?;
        let or_na = |r: Option<f64>| r.map_or("n/a".to_string(), |r| format!("{r:.1}x"));
        writeln!(
            log,
            "  frames/s ratio vs socket {ratio_vs_socket:.2}x, vs pickle {}; transport CPU ratio (baseline ÷ iceoryx2) vs socket {}, vs pickle {}",
            or_na(ratio_vs_pickle),
            or_na(transport_cpu_ratio_vs_socket),
            or_na(transport_cpu_ratio_vs_pickle),
            ratio_vs_socket = shm.fps / socket.fps.max(1e-9),
        )?;
        writeln!(
            log,
            "  frames/s ratio vs socket per round (sorted): {}",
            ratio_vs_socket_rounds
                .iter()
                .map(|r| format!("{r:.2}x"))
                .collect::<Vec<_>>()
                .join(" ")
        )?;
        sizes.push(SizeResult {
            shape,
            frame_bytes,
            lost: shm.lost + shm.corrupt,
            ratio_vs_socket: shm.fps / socket.fps.max(1e-9),
            iceoryx2: shm,
            socket,
            pickle,
            ratio_vs_socket_rounds,
            ratio_vs_pickle,
            transport_cpu_ratio_vs_socket,
            transport_cpu_ratio_vs_pickle,
            latency_by_wait,
        });
    }
    Ok(Report {
        method: "streaming, N source processes -> 1 learner process, lossless backpressure; every source writes every byte of every frame and the learner reads every byte (checksum, seq checked from the content) on every path; throughput and CPU from unpaced phases, every path in turn for `rounds` rounds, each path's median round reported; the fill and checksum also timed alone and subtracted from the CPU; p50/p99/max latency (CLOCK_REALTIME before send -> after receive) from a phase paced at paced_rate_hz in total, the first warmup_frames not measured; CPU from /proc",
        figures: FIGURES.to_vec(),
        actors: args.actors,
        frames_per_source: args.frames,
        paced_rate_hz: args.paced_rate_hz,
        paced_frames: args.paced_frames,
        warmup_frames: args.warmup_frames,
        rounds,
        wait: args.wait.clone(),
        spin_us: args.spin_us,
        loadavg,
        pickle_skipped,
        sizes,
    })
}

/// One size's figures, a few lines per path.
fn write_size(
    log: &mut dyn Write,
    shm: &PathResult,
    socket: &PathResult,
    pickle: Option<&PathResult>,
    latency_by_wait: &[WaitLatency],
) -> std::io::Result<()> {
    for (name, r) in [
        ("iceoryx2", Some(shm)),
        ("unix socket", Some(socket)),
        ("pickle pipe", pickle),
    ] {
        let Some(r) = r else { continue };
        writeln!(
            log,
            "  {name:<12} {:>9.0} frames/s  transport {:>8.2} CPU-us/frame  total {:>8.2} (learner {:.2}, sources {:.2}; work alone {:.2} + {:.2})",
            r.fps,
            r.transport_cpu_us_per_frame,
            r.total_cpu_us_per_frame,
            r.learner_cpu_us_per_frame,
            r.source_cpu_us_per_frame,
            r.produce_alone_us_per_frame,
            r.consume_alone_us_per_frame
        )?;
        writeln!(
            log,
            "  {:<12} lost {} corrupt {}; {} of {} frames sent checked, {} bytes",
            "", r.lost, r.corrupt, r.frames_checked, r.frames_sent, r.bytes_checked
        )?;
        writeln!(
            log,
            "  {:<12} paced at {:>6.0} frames/s: p50 {:>8.1} us  p99 {:>8.1} us  max {:>8.1} us over {} frames",
            "", r.paced_fps, r.p50_us, r.p99_us, r.max_us, r.latency_frames
        )?;
        if name == "iceoryx2" {
            for l in latency_by_wait {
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
    Ok(())
}
