//! The transport section of `askact bench`: one full transport bench per actor count,
//! its figures beside the same run's baselines, the goals at 921,600 B, and a
//! line per figure saying what it measures.

use anyhow::Context;

use super::super::bench_report::{num, Cmp, Goal, Row, Section, Series};
use super::{measure, Args, Report, WaitMode, FIGURES};

/// Frames of the goals (the paper's 480×640 RGB).
const GOAL_FRAME_BYTES: usize = 921_600;

/// The `askact bench` options the transport section reads.
#[derive(Debug, Clone)]
pub struct SectionArgs {
    pub quick: bool,
    pub actors: Option<Vec<usize>>,
    pub transport_frames: Option<u64>,
    pub shapes: Option<Vec<String>>,
    pub python: String,
}

pub fn section(args: &SectionArgs) -> anyhow::Result<(Section, Vec<Series>)> {
    let (frames, shapes, paced, sweep) = if args.quick {
        (40, vec!["64x64".to_string()], 120, vec![1, 2])
    } else {
        (
            1000,
            vec!["480x640".to_string(), "128x128".to_string()],
            2200,
            vec![1, 2, 4],
        )
    };
    let sweep = args.actors.clone().unwrap_or(sweep);
    if sweep.is_empty() || sweep.contains(&0) {
        anyhow::bail!("--actors {sweep:?}: every actor count must be at least 1");
    }
    let shapes = args.shapes.clone().unwrap_or(shapes);
    let frames = args.transport_frames.unwrap_or(frames);
    let rounds = 3;
    let mut rows = Vec::new();
    let mut runs: Vec<Report> = Vec::new();
    let mut series: Vec<Series> = Vec::new();
    let mut point =
        |name: String, actors: usize, fps: f64| match series.iter_mut().find(|s| s.name == name) {
            Some(s) => s.points.push((actors, fps)),
            None => series.push(Series {
                name,
                points: vec![(actors, fps)],
            }),
        };
    let mut notes: Vec<String> = FIGURES.iter().map(|f| f.to_string()).collect();
    for &actors in &sweep {
        let targs = Args {
            actors,
            frames,
            shapes: shapes.clone(),
            paced_rate_hz: 1000,
            paced_frames: paced,
            warmup_frames: paced / 11,
            wait: vec![WaitMode::Block, WaitMode::Spin],
            spin_us: 500,
            rounds,
            python: args.python.clone(),
            json: None,
            role: None,
            prefix: String::new(),
            source_id: 0,
            frame_bytes: 0,
            rate_hz: 0.0,
            socket: String::new(),
        };
        let r = measure(&targs, &mut std::io::stderr())
            .with_context(|| format!("transport bench with {actors} actor(s)"))?;
        if let Some(why) = &r.pickle_skipped {
            let note = format!("pickle baseline skipped: {why}");
            if !notes.contains(&note) {
                notes.push(note);
            }
        }
        for s in &r.sizes {
            let big = s.frame_bytes >= GOAL_FRAME_BYTES;
            let at = format!("{actors} actor(s), {} B", num(s.frame_bytes as f64));
            let goal = |row: Row, goal: Goal| if big { row.goal(goal) } else { row };
            let shm = &s.iceoryx2;
            rows.push(goal(
                Row::new(format!("iceoryx2 frames/s, {at}"), "frames/s", shm.fps)
                    .vs("Unix socket (copies)", s.socket.fps),
                Goal::ratio(Cmp::AtLeast, 3.0),
            ));
            if let Some(p) = &s.pickle {
                rows.push(goal(
                    Row::new(format!("iceoryx2 frames/s, {at}"), "frames/s", shm.fps)
                        .vs("pickle pipe (habitat VectorEnv)", p.fps),
                    Goal::ratio(Cmp::AtLeast, 10.0),
                ));
            }
            rows.push(goal(
                Row::new(
                    format!("transport CPU per frame, {at}"),
                    "µs",
                    shm.transport_cpu_us_per_frame,
                )
                .vs_cost("Unix socket", s.socket.transport_cpu_us_per_frame),
                Goal::ratio(Cmp::AtLeast, 50.0),
            ));
            if let Some(p) = &s.pickle {
                rows.push(
                    Row::new(
                        format!("transport CPU per frame, {at}"),
                        "µs",
                        shm.transport_cpu_us_per_frame,
                    )
                    .vs_cost("pickle pipe", p.transport_cpu_us_per_frame),
                );
            }
            rows.push(
                Row::new(
                    format!("total CPU per frame, {at}"),
                    "µs",
                    shm.total_cpu_us_per_frame,
                )
                .vs_cost("Unix socket", s.socket.total_cpu_us_per_frame),
            );
            rows.push(Row::new(
                format!("work alone (fill + checksum) per frame, {at}"),
                "µs",
                shm.produce_alone_us_per_frame + shm.consume_alone_us_per_frame,
            ));
            rows.push(
                Row::new(
                    format!("frames lost, {at}"),
                    "frames",
                    (shm.lost + shm.corrupt) as f64,
                )
                .vs("Unix socket", (s.socket.lost + s.socket.corrupt) as f64)
                .goal(Goal::value(Cmp::AtMost, 0.0)),
            );
            rows.push(
                Row::new(
                    format!("bytes checked, {at}"),
                    "B",
                    shm.bytes_checked as f64,
                )
                .vs(
                    "bytes sent",
                    (shm.frames_sent * s.frame_bytes as u64) as f64,
                ),
            );
            let rate = num(targs.paced_rate_hz as f64);
            rows.push(
                Row::new(
                    format!("p50 latency at {rate} frames/s, {at}"),
                    "µs",
                    shm.p50_us,
                )
                .vs_cost("Unix socket", s.socket.p50_us),
            );
            rows.push(goal(
                Row::new(
                    format!("p99 latency at {rate} frames/s, {at}"),
                    "µs",
                    shm.p99_us,
                )
                .vs_cost("Unix socket", s.socket.p99_us),
                Goal::value(Cmp::Below, 100.0),
            ));
            // The same phase with a polling gather (`gather.wait = "spin"`): no wake-up.
            if let Some(l) = s.iceoryx2_latency_of(WaitMode::Spin) {
                rows.push(goal(
                    Row::new(
                        format!(
                            "p99 latency, gather.wait = spin ({:.1} learner CPU-µs/frame), {at}",
                            l.learner_cpu_us_per_frame
                        ),
                        "µs",
                        l.p99_us,
                    )
                    .vs_cost("Unix socket", s.socket.p99_us),
                    Goal::value(Cmp::Below, 100.0),
                ));
            }
            // The same frames with the learner's run-queue wait taken out: what is left
            // is the transport's own latency, the rest is the host's scheduler.
            if let Some(less) = shm.p99_less_runqueue_us {
                rows.push(Row::new(
                    format!("p99 latency less the learner's run-queue wait, {at}"),
                    "µs",
                    less,
                ));
            }
            let size = format!("{}x{}", s.shape[0], s.shape[1]);
            point(format!("iceoryx2 {size}"), actors, shm.fps);
            point(format!("socket {size}"), actors, s.socket.fps);
            if let Some(p) = &s.pickle {
                point(format!("pickle {size}"), actors, p.fps);
            }
        }
        runs.push(r);
    }
    if let Some(load) = runs.first().map(|r| r.loadavg.clone()) {
        notes.push(format!(
            "load average at the start: {load} (other work on the host shares its cores)"
        ));
    }
    notes.push(
        "cost rows (latency, CPU): ratio = baseline ÷ figure, so > 1 means iceoryx2 is cheaper"
            .into(),
    );
    Ok((
        Section {
            target: "transport".into(),
            method: format!(
                "N actor processes stream frames into this process over iceoryx2 (zero-copy), a Unix \
                 socket (copy) and habitat-lab VectorEnv's protocol (a step command and a synchronous \
                 reply with the pickled observation over duplex multiprocessing pipes), for N in \
                 {sweep:?}, {frames} frames per source per round at 921,600 B (more for small frames), \
                 {rounds} rounds per path. On every path the source writes every byte of each frame \
                 and the learner reads every byte (a checksum that also checks the frame's seq). \
                 Throughput and CPU from unpaced phases, each path's median round; the fill and \
                 checksum timed alone are subtracted from the CPU. p50/p99/max send→receive latency \
                 from a phase paced at 1,000 frames/s in total, {paced} frames of which the first {} \
                 are warm-up. Goals apply at 921,600 B.",
                paced / 11
            ),
            rows,
            notes,
            raw: serde_json::to_value(&runs).unwrap_or(serde_json::Value::Null),
        },
        series,
    ))
}
