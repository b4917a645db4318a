"""Baseline for `askact bench-transport`: habitat-lab VectorEnv's transport, i.e. worker
processes sending pickled numpy frames to the parent over multiprocessing Pipes.

Streaming with backpressure (a full pipe blocks the sender), the same method as the
iceoryx2 and Unix-socket paths. Prints one JSON line. Exit code 3 if numpy is missing.
"""

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time

try:
    import numpy as np
except ImportError:
    print("numpy is not installed", file=sys.stderr)
    sys.exit(3)


def worker(conn, frames, height, width, rate_hz):
    frame = np.zeros((height, width, 3), dtype=np.uint8)
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    next_t = time.perf_counter()
    for seq in range(frames):
        if period:
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        frame[0, 0, 0] = seq & 0xFF
        # What VectorEnv does per observation: pickle the array into the pipe.
        conn.send((seq, time.time_ns(), frame))
    usage = resource.getrusage(resource.RUSAGE_SELF)
    conn.send(("done", (usage.ru_utime + usage.ru_stime) * 1e9))
    conn.close()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sources", type=int, default=2)
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--rate-hz", type=float, default=0.0, help="per source; 0 = as fast as possible")
    args = parser.parse_args()

    ctx = mp.get_context("fork")
    pipes, procs = [], []
    for _ in range(args.sources):
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=worker, args=(child, args.frames, args.height, args.width, args.rate_hz))
        proc.start()
        child.close()
        pipes.append(parent)
        procs.append(proc)

    usage0 = resource.getrusage(resource.RUSAGE_SELF)
    expected = [0] * args.sources
    lost = 0
    received = 0
    latencies = []
    source_cpu_ns = 0.0
    open_pipes = set(range(args.sources))
    started = None
    from multiprocessing.connection import wait

    while open_pipes:
        for conn in wait([pipes[i] for i in open_pipes]):
            i = pipes.index(conn)
            msg = conn.recv()
            if msg[0] == "done":
                source_cpu_ns += msg[1]
                open_pipes.discard(i)
                continue
            seq, sent_ns, frame = msg
            now = time.time_ns()
            if started is None:
                started = time.perf_counter()
            latencies.append((now - sent_ns) / 1000.0)
            if seq != expected[i]:
                lost += seq - expected[i]
            expected[i] = seq + 1
            received += 1
            _ = frame[0, 0, 0]
    elapsed = time.perf_counter() - (started or time.perf_counter())
    usage1 = resource.getrusage(resource.RUSAGE_SELF)
    for proc in procs:
        proc.join()
    learner_cpu_ns = ((usage1.ru_utime - usage0.ru_utime) + (usage1.ru_stime - usage0.ru_stime)) * 1e9
    latencies.sort()

    def pct(p):
        return latencies[int((len(latencies) - 1) * p)] if latencies else 0.0

    print(json.dumps({
        "frames": received,
        "lost": lost + (args.sources * args.frames - received),
        "fps": received / elapsed if elapsed > 0 else 0.0,
        "learner_cpu_us_per_frame": learner_cpu_ns / 1000.0 / max(received, 1),
        "source_cpu_us_per_frame": source_cpu_ns / 1000.0 / max(received, 1),
        "p50_us": pct(0.5),
        "p99_us": pct(0.99),
    }))


if __name__ == "__main__":
    main()
