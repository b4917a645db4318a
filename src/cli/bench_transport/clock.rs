//! CPU and latency accounting shared by the paths: CPU time from /proc, latency samples
//! and their percentiles.

use super::PathResult;

/// CPU time of this process in ns: the sum over its threads of the scheduler's
/// on-CPU time (`/proc/self/task/*/schedstat`, nanosecond resolution).
pub fn cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
        .filter_map(|s| first_field(&s))
        .sum()
}

/// On-CPU time of the calling thread in ns (`CLOCK_THREAD_CPUTIME_ID`: exact, where
/// schedstat of a running thread lags until its next tick).
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec for the call's duration.
    if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn first_field(schedstat: &str) -> Option<u64> {
    schedstat.split_whitespace().next()?.parse().ok()
}

/// CPU time of this process in ns including threads that already exited (the socket
/// readers), from `/proc/self/stat` (USER_HZ = 100 on Linux: 10 ms resolution).
pub fn process_cpu_ns() -> u64 {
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
pub fn runqueue_wait_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

pub fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p) as usize] as f64 / 1000.0
}

/// Latency samples of the measured (post-warm-up) frames of one phase.
#[derive(Debug, Default)]
pub struct Latencies {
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
    pub fn new(warmup_seq: u64) -> Latencies {
        Latencies {
            warmup_seq,
            ..Latencies::default()
        }
    }

    /// `late_ns`: how late the source woke against its schedule (`None` unpaced);
    /// `runqueue_ns`: how long the receiving thread was runnable but off-CPU since it
    /// last looked (`None` where not measured).
    pub fn record(
        &mut self,
        seq: u64,
        publish_ns: u64,
        late_ns: Option<u64>,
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
        if let Some(late) = late_ns {
            self.late_ns.push(late);
        }
        self.first_recv_ns.get_or_insert(recv_ns);
        self.last_recv_ns = recv_ns;
    }

    /// Fills the latency fields of `r`.
    pub fn finish(mut self, r: &mut PathResult) {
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
