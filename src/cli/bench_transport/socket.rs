//! The Unix-socket path: each source fills every byte of its frame in a private buffer
//! and writes it into a stream socket; one learner thread per source reads it into a
//! buffer of its own (the kernel's copy in, the copy out) and checksums it there.

use std::io::{Read, Write};
use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixListener, UnixStream};
use std::time::Instant;

use anyhow::Context;

use super::clock::{cpu_ns, process_cpu_ns, Latencies};
use super::sources::{collect_source_cpu, next_epoch_ns, spawn_sources, wait_until_due};
use super::work::{fill_frame, Tally};
use super::{Args, PathResult};

/// seq and send time (Unix ns) before each frame on the stream.
const PREFIX_BYTES: usize = 16;

pub fn socket_source(args: &Args) -> anyhow::Result<()> {
    let addr = SocketAddr::from_abstract_name(args.socket.as_bytes())?;
    let mut stream =
        UnixStream::connect_addr(&addr).with_context(|| format!("connecting {}", args.socket))?;
    let mut message = vec![0u8; PREFIX_BYTES + args.frame_bytes];
    // Start together: the learner sends the epoch once every source is connected.
    let mut epoch = [0u8; 8];
    stream.read_exact(&mut epoch)?;
    let epoch_ns = u64::from_le_bytes(epoch);
    let cpu0 = cpu_ns();
    for seq in 0..args.frames {
        let _late_ns = wait_until_due(args, epoch_ns, seq);
        // The renderer's work, into the buffer the socket then copies from.
        fill_frame(&mut message[PREFIX_BYTES..], seq);
        message[..8].copy_from_slice(&seq.to_le_bytes());
        message[8..16].copy_from_slice(&shm_schema::now_ns().to_le_bytes());
        stream.write_all(&message)?;
    }
    stream.flush()?;
    drop(stream);
    println!("{}", serde_json::json!({ "cpu_ns": cpu_ns() - cpu0 }));
    Ok(())
}

pub fn run_socket(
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
                .spawn(move || -> Tally {
                    // The copy this baseline stands for: kernel buffer into a user buffer.
                    let mut message = vec![0u8; PREFIX_BYTES + frame_bytes];
                    let mut tally = Tally::new(1);
                    while stream.read_exact(&mut message).is_ok() {
                        let recv_ns = shm_schema::now_ns();
                        let (prefix, frame) = message.split_at(PREFIX_BYTES);
                        let word =
                            |at: usize| prefix[at..at + 8].try_into().map_or(0, u64::from_le_bytes);
                        let (seq, sent_ns) = (word(0), word(8));
                        tally.check(0, seq, frame);
                        let _ = tx.send((seq, sent_ns, recv_ns));
                    }
                    tally
                })?,
        );
    }
    drop(tx);
    let mut latencies = Latencies::new(warmup_seq);
    let mut started = None;
    for (seq, sent_ns, recv_ns) in rx.iter() {
        if started.is_none() {
            started = Some(Instant::now());
        }
        latencies.record(seq, sent_ns, None, recv_ns, None);
    }
    let elapsed = started.map(|s| s.elapsed()).unwrap_or_default();
    let mut tally = Tally::new(0);
    for reader in readers {
        let t = reader
            .join()
            .map_err(|_| anyhow::anyhow!("socket reader panicked"))?;
        tally.absorb(&t);
    }
    let learner_cpu = process_cpu_ns() - cpu0;
    let source_cpu = collect_source_cpu(children)?;
    let total = frames * args.actors as u64;
    let mut r = PathResult::from_tally(&tally, total, elapsed, learner_cpu, source_cpu);
    latencies.finish(&mut r);
    Ok(r)
}
