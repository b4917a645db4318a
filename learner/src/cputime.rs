//! CPU time of the calling thread. Beside a phase's wall time it separates the work done
//! from time spent waiting for a core, so a phase can be compared between runs on a
//! machine other processes share.

/// Seconds of CPU this thread has used (0 where the clock cannot be read).
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes only the timespec it is handed.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0.0;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_sleep_costs_no_cpu_and_a_spin_does() {
        let t0 = super::thread_cpu_s();
        std::thread::sleep(std::time::Duration::from_millis(50));
        let slept = super::thread_cpu_s() - t0;
        let t1 = super::thread_cpu_s();
        let wall = std::time::Instant::now();
        let mut x = 0u64;
        while wall.elapsed() < std::time::Duration::from_millis(50) {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let spun = super::thread_cpu_s() - t1;
        assert!(t0 > 0.0);
        assert!(slept < spun, "slept {slept} s of CPU, spun {spun} s");
    }
}
