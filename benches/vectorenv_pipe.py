"""Baseline for `askact bench-transport`: habitat-lab VectorEnv's transport.

Each worker process owns one end of a duplex `multiprocessing.Pipe()` (a socketpair).
The parent steps all workers synchronously, as `VectorEnv.step` does: it sends a step
command to every worker, then receives every reply in turn. A worker's reply is the
step's `(observations, reward, done, info)` tuple, pickled by `Connection.send`, with the
frame as a numpy array in the observations dict.

The same work as the Rust paths: the worker writes every byte of its frame (the pattern
of `src/cli/bench_transport/work.rs`: word 0 is the seq, word i is mix(seq) + i*STEP,
wrapping u64) and the parent reads every byte (the wrapping u64 sum) and checks it
against the seq. That work is also timed alone, in the parent, to subtract from the CPU.

Prints one JSON line. Exit code 3 if numpy is missing.
"""

import argparse
import json
import multiprocessing as mp
import sys
import time

try:
    import numpy as np
except ImportError:
    print("numpy is not installed", file=sys.stderr)
    sys.exit(3)

WORD_STEP = 0xD1B54A32D192ED03
MASK = (1 << 64) - 1

STEP_COMMAND = "step"
CPU_COMMAND = "cpu"
CLOSE_COMMAND = "close"


def mix(seq):
    """splitmix64's finaliser, as work.rs: a corrupted seq changes the expected sum."""
    z = (seq + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


class Frame:
    """A frame buffer and the fill and checksum of the Rust paths, in numpy."""

    def __init__(self, height, width):
        self.rgb = np.zeros((height, width, 3), dtype=np.uint8)
        flat = self.rgb.reshape(-1)
        n = flat.size // 8
        self.words = flat[: n * 8].view(np.uint64)
        self.tail = flat[n * 8 :]
        # i * WORD_STEP for every word, so a fill is one add over the frame.
        self.steps = np.arange(n, dtype=np.uint64) * np.uint64(WORD_STEP)
        self.tail_offsets = np.arange(self.tail.size, dtype=np.uint8)
        self.nbytes = flat.size

    def fill(self, seq):
        if self.words.size:
            np.add(self.steps, np.uint64(mix(seq)), out=self.words)
            self.words[0] = seq
        np.add(self.tail_offsets, np.uint8(mix(seq) & 0xFF), out=self.tail)


def checksum(rgb):
    """Reads every byte: the wrapping sum of the u64 words and the tail bytes."""
    flat = rgb.reshape(-1)
    n = flat.size // 8
    total = int(flat[: n * 8].view(np.uint64).sum(dtype=np.uint64)) if n else 0
    return (total + int(flat[n * 8 :].sum(dtype=np.uint64))) & MASK


def expected_checksum(nbytes, seq):
    n = nbytes // 8
    base = mix(seq)
    total = seq + (n - 1) * base + (n * (n - 1) // 2) * WORD_STEP if n else 0
    total += sum((base + j) & 0xFF for j in range(nbytes % 8))
    return total & MASK


def consume(rgb):
    """The seq a received frame carries, or None when its bytes are not that frame's."""
    flat = rgb.reshape(-1)
    if flat.size < 8:
        return None
    seq = int(flat[:8].view(np.uint64)[0])
    return seq if checksum(rgb) == expected_checksum(flat.size, seq) else None


def worker(conn, height, width):
    """habitat-lab's `_worker_env` loop: read a command, act, write the reply."""
    frame = Frame(height, width)
    cpu0 = None
    try:
        while True:
            command, data = conn.recv()
            if command == STEP_COMMAND:
                if cpu0 is None:
                    cpu0 = time.process_time_ns()
                seq = data
                # The renderer's work: every byte of the observation.
                frame.fill(seq)
                info = {"seq": seq, "sent_ns": time.time_ns()}
                conn.send(({"rgb": frame.rgb}, 0.0, False, info))
            elif command == CPU_COMMAND:
                conn.send(time.process_time_ns() - (cpu0 or time.process_time_ns()))
            elif command == CLOSE_COMMAND:
                break
    finally:
        conn.close()


RING_FRAMES = 16  # as work.rs: frames in flight, so a frame is not still in this core's cache


def time_work_alone(height, width, frames):
    """The fill and the checksum of one frame, timed alone (CPU ns of this thread)."""
    ring = [Frame(height, width) for _ in range(RING_FRAMES)]
    for frame in ring:
        frame.fill(MASK)
    t0 = time.thread_time_ns()
    for seq in range(frames):
        ring[seq % RING_FRAMES].fill(seq)
    t1 = time.thread_time_ns()
    for seq in range(frames):
        consume(ring[seq % RING_FRAMES].rgb)
    t2 = time.thread_time_ns()
    n = max(frames, 1)
    return (t1 - t0) / 1000.0 / n, (t2 - t1) / 1000.0 / n


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sources", type=int, default=2)
    parser.add_argument("--frames", type=int, default=1000, help="steps, one frame per worker each")
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--rate-hz", type=float, default=0.0, help="frames/s over all workers; 0 = as fast as possible")
    parser.add_argument("--warmup-frames", type=int, default=0, help="first frames (over all workers) not in the latency figures")
    args = parser.parse_args()

    produce_alone_us, consume_alone_us = time_work_alone(args.height, args.width, min(args.frames * args.sources, 10000))

    ctx = mp.get_context("fork")
    conns, procs = [], []
    for _ in range(args.sources):
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=worker, args=(child, args.height, args.width), daemon=True)
        proc.start()
        child.close()
        conns.append(parent)
        procs.append(proc)

    steps_per_s = args.rate_hz / args.sources if args.rate_hz > 0 else 0.0
    warmup_steps = -(-args.warmup_frames // args.sources)
    lost = corrupt = frames_checked = bytes_checked = 0
    latencies = []
    first_recv = last_recv = None
    cpu0 = time.process_time_ns()
    started = time.perf_counter()
    epoch = time.perf_counter()
    for step in range(args.frames):
        if steps_per_s:
            delay = epoch + step / steps_per_s - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        # VectorEnv.step: async_step to every worker, then wait_step on each in turn.
        for conn in conns:
            conn.send((STEP_COMMAND, step))
        for conn in conns:
            observations, _reward, _done, info = conn.recv()
            now = time.time_ns()
            rgb = observations["rgb"]
            # The learner's batch build: every byte of the frame.
            if consume(rgb) != info["seq"] or info["seq"] != step:
                corrupt += 1
            frames_checked += 1
            bytes_checked += rgb.nbytes
            if step >= warmup_steps:
                latencies.append(now - info["sent_ns"])
                first_recv = first_recv or now
                last_recv = now
    elapsed = time.perf_counter() - started
    learner_cpu_ns = time.process_time_ns() - cpu0
    source_cpu_ns = 0
    for conn in conns:
        conn.send((CPU_COMMAND, None))
        source_cpu_ns += conn.recv()
    for conn in conns:
        conn.send((CLOSE_COMMAND, None))
    for proc in procs:
        proc.join()
    lost = args.sources * args.frames - frames_checked
    latencies.sort()

    def pct(p):
        return latencies[int((len(latencies) - 1) * p)] / 1000.0 if latencies else 0.0

    span = (last_recv - first_recv) if latencies else 0
    print(json.dumps({
        "frames": frames_checked,
        "frames_sent": args.sources * args.frames,
        "frames_checked": frames_checked,
        "bytes_checked": bytes_checked,
        "lost": lost,
        "corrupt": corrupt,
        "fps": frames_checked / elapsed if elapsed > 0 else 0.0,
        "learner_cpu_us_per_frame": learner_cpu_ns / 1000.0 / max(frames_checked, 1),
        "source_cpu_us_per_frame": source_cpu_ns / 1000.0 / max(frames_checked, 1),
        "produce_alone_us_per_frame": produce_alone_us,
        "consume_alone_us_per_frame": consume_alone_us,
        "p50_us": pct(0.5),
        "p99_us": pct(0.99),
        "max_us": pct(1.0),
        "latency_frames": len(latencies),
        "paced_fps": (len(latencies) - 1) * 1e9 / span if span > 0 else 0.0,
    }))


if __name__ == "__main__":
    main()
