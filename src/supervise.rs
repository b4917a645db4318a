//! Child-process supervision for `askact train`: start roles as children of this
//! binary, restart crashed actors with backoff, stop everything cleanly.

use std::ffi::OsString;
use std::fs::OpenOptions;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub enum RestartPolicy {
    /// The run cannot go on without this child: its exit ends the run.
    Essential,
    /// Restart on a crash, waiting `initial_backoff * 2^n` (capped) before try n+1.
    Restart {
        max_restarts: u32,
        initial_backoff: Duration,
        max_backoff: Duration,
    },
}

#[derive(Debug, Clone)]
pub struct ChildSpec {
    pub name: String,
    pub args: Vec<OsString>,
    pub env: Vec<(String, String)>,
    pub policy: RestartPolicy,
    /// stdout and stderr are appended here, so a restarted child keeps its history.
    pub log_path: PathBuf,
    /// The CPUs the child (and every thread it starts) may run on; None: the
    /// launcher's own set.
    pub cpus: Option<Vec<usize>>,
}

#[derive(Debug, thiserror::Error)]
pub enum SpawnError {
    #[error("cannot open log {path}: {source}")]
    Log {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start {name}: {source}")]
    Spawn {
        name: String,
        source: std::io::Error,
    },
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// An essential child exited; `success` tells whether it exited 0.
    EssentialExited {
        name: String,
        success: bool,
        status: String,
    },
    /// A restartable child crashed and will be restarted after its backoff.
    Crashed {
        name: String,
        status: String,
        restarts: u32,
    },
    Restarted {
        name: String,
        restarts: u32,
    },
    /// A restartable child crashed more often than its policy allows.
    GaveUp {
        name: String,
        status: String,
    },
}

struct Slot {
    spec: ChildSpec,
    child: Option<Child>,
    restarts: u32,
    restart_at: Option<Instant>,
    finished: bool,
}

pub struct Supervisor {
    exe: PathBuf,
    slots: Vec<Slot>,
}

impl std::fmt::Debug for Supervisor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Supervisor")
            .field("children", &self.slots.len())
            .finish()
    }
}

impl Supervisor {
    pub fn new(exe: PathBuf) -> Self {
        Self {
            exe,
            slots: Vec::new(),
        }
    }

    pub fn spawn(&mut self, spec: ChildSpec) -> Result<(), SpawnError> {
        let child = start(&self.exe, &spec, 0)?;
        self.slots.push(Slot {
            spec,
            child: Some(child),
            restarts: 0,
            restart_at: None,
            finished: false,
        });
        Ok(())
    }

    pub fn total_restarts(&self) -> u32 {
        self.slots.iter().map(|s| s.restarts).sum()
    }

    /// Reaps exited children and restarts those whose backoff has elapsed.
    pub fn poll(&mut self) -> Vec<Event> {
        let mut events = Vec::new();
        let now = Instant::now();
        for slot in &mut self.slots {
            if slot.finished {
                continue;
            }
            if let Some(child) = slot.child.as_mut() {
                let status = match child.try_wait() {
                    Ok(Some(status)) => status,
                    Ok(None) => continue,
                    Err(e) => {
                        tracing::warn!(child = %slot.spec.name, "try_wait failed: {e}");
                        continue;
                    }
                };
                slot.child = None;
                let shown = describe(status);
                match &slot.spec.policy {
                    RestartPolicy::Essential => {
                        slot.finished = true;
                        events.push(Event::EssentialExited {
                            name: slot.spec.name.clone(),
                            success: status.success(),
                            status: shown,
                        });
                    }
                    RestartPolicy::Restart {
                        max_restarts,
                        initial_backoff,
                        max_backoff,
                    } => {
                        if status.success() {
                            slot.finished = true;
                        } else if slot.restarts >= *max_restarts {
                            slot.finished = true;
                            events.push(Event::GaveUp {
                                name: slot.spec.name.clone(),
                                status: shown,
                            });
                        } else {
                            let factor = 1u32 << slot.restarts.min(16);
                            let wait = initial_backoff.saturating_mul(factor).min(*max_backoff);
                            slot.restart_at = Some(now + wait);
                            events.push(Event::Crashed {
                                name: slot.spec.name.clone(),
                                status: shown,
                                restarts: slot.restarts,
                            });
                        }
                    }
                }
            } else if slot.restart_at.is_some_and(|t| t <= now) {
                slot.restart_at = None;
                match start(&self.exe, &slot.spec, slot.restarts + 1) {
                    Ok(child) => {
                        slot.child = Some(child);
                        slot.restarts += 1;
                        events.push(Event::Restarted {
                            name: slot.spec.name.clone(),
                            restarts: slot.restarts,
                        });
                    }
                    Err(e) => {
                        slot.finished = true;
                        events.push(Event::GaveUp {
                            name: slot.spec.name.clone(),
                            status: e.to_string(),
                        });
                    }
                }
            }
        }
        events
    }

    /// Asks every live child to stop with `signal`, in the order given by `order`
    /// (names; children not named go last), waiting up to `grace` for each group
    /// before SIGKILL. Returns the names of children that had to be killed.
    pub fn stop(&mut self, order: &[&str], signal: i32, grace: Duration) -> Vec<String> {
        let mut killed = Vec::new();
        let mut groups: Vec<Vec<usize>> = order
            .iter()
            .map(|name| {
                (0..self.slots.len())
                    .filter(|&i| self.slots[i].spec.name.starts_with(name))
                    .collect()
            })
            .collect();
        let named: Vec<usize> = groups.iter().flatten().copied().collect();
        groups.push(
            (0..self.slots.len())
                .filter(|i| !named.contains(i))
                .collect(),
        );
        for group in groups {
            for &i in &group {
                self.slots[i].restart_at = None;
                if let Some(child) = self.slots[i].child.as_ref() {
                    send_signal(child.id(), signal);
                }
            }
            let deadline = Instant::now() + grace;
            for &i in &group {
                let slot = &mut self.slots[i];
                slot.finished = true;
                let Some(child) = slot.child.as_mut() else {
                    continue;
                };
                loop {
                    match child.try_wait() {
                        Ok(Some(_)) => break,
                        Ok(None) if Instant::now() < deadline => {
                            std::thread::sleep(Duration::from_millis(20))
                        }
                        _ => {
                            let _ = child.kill();
                            let _ = child.wait();
                            killed.push(slot.spec.name.clone());
                            break;
                        }
                    }
                }
                slot.child = None;
            }
        }
        killed
    }
}

/// The environment variable telling a child how often it was restarted (0 at first).
pub const RESTARTS_ENV: &str = "ASKACT_RESTARTS";

fn start(exe: &PathBuf, spec: &ChildSpec, restarts: u32) -> Result<Child, SpawnError> {
    let log = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&spec.log_path)
        .map_err(|source| SpawnError::Log {
            path: spec.log_path.clone(),
            source,
        })?;
    let log_err = log.try_clone().map_err(|source| SpawnError::Log {
        path: spec.log_path.clone(),
        source,
    })?;
    let mut cmd = Command::new(exe);
    cmd.args(&spec.args)
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(log_err);
    for (k, v) in &spec.env {
        cmd.env(k, v);
    }
    cmd.env(RESTARTS_ENV, restarts.to_string());
    if let Some(cpus) = &spec.cpus {
        let set = cpu_set(cpus);
        use std::os::unix::process::CommandExt;
        // SAFETY: the closure runs in the forked child before exec and only makes
        // sched_setaffinity(2), a plain syscall (async-signal-safe), on a set built
        // before the fork. Set there, it binds every thread the child starts.
        unsafe {
            cmd.pre_exec(move || {
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    cmd.spawn().map_err(|source| SpawnError::Spawn {
        name: spec.name.clone(),
        source,
    })
}

fn cpu_set(cpus: &[usize]) -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is a plain bit array; all zeros is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cpus {
        // SAFETY: CPU_SET only writes the bit for `c`, which the bound keeps inside the set.
        if c < libc::CPU_SETSIZE as usize {
            unsafe { libc::CPU_SET(c, &mut set) };
        }
    }
    set
}

/// The CPUs this process may run on, in ascending order (empty if unknown).
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: as in `cpu_set`; sched_getaffinity writes at most size_of::<cpu_set_t>().
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    if unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) } != 0
    {
        return Vec::new();
    }
    (0..libc::CPU_SETSIZE as usize)
        // SAFETY: CPU_ISSET reads one bit of an initialised set, `c` within its size.
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect()
}

/// `train.cpu_affinity = "split"`: the learner's CPUs (`learner_threads` of them, at
/// least one, at most all but one) and the CPUs of every other child. None when
/// fewer than two CPUs are allowed.
pub fn split_cpus(allowed: &[usize], learner_threads: usize) -> Option<(Vec<usize>, Vec<usize>)> {
    if allowed.len() < 2 {
        return None;
    }
    let n = learner_threads.clamp(1, allowed.len() - 1);
    Some((allowed[..n].to_vec(), allowed[n..].to_vec()))
}

fn send_signal(pid: u32, signal: i32) {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return;
    };
    // SAFETY: kill(2) has no memory-safety preconditions; pid is our own child.
    unsafe {
        libc::kill(pid, signal);
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit code {code}"),
        (None, Some(sig)) => format!("killed by signal {sig}"),
        _ => status.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learner_gets_its_threads_and_the_rest_go_to_the_others() {
        assert_eq!(split_cpus(&[0], 1), None);
        assert_eq!(split_cpus(&[0, 1], 1), Some((vec![0], vec![1])));
        // Never every CPU to the learner, never none.
        assert_eq!(split_cpus(&[2, 3], 8), Some((vec![2], vec![3])));
        assert_eq!(split_cpus(&[0, 1, 2, 3], 0), Some((vec![0], vec![1, 2, 3])));
        assert_eq!(split_cpus(&[0, 1, 2, 3], 2), Some((vec![0, 1], vec![2, 3])));
    }

    #[test]
    fn a_child_runs_on_the_cpus_it_is_given() {
        let allowed = allowed_cpus();
        assert!(!allowed.is_empty());
        let dir = tempfile::tempdir().unwrap();
        let last = *allowed.last().unwrap();
        let spec = ChildSpec {
            name: "probe".into(),
            args: vec![
                "-c".into(),
                "grep Cpus_allowed_list /proc/self/status".into(),
            ],
            env: vec![],
            policy: RestartPolicy::Essential,
            log_path: dir.path().join("probe.log"),
            cpus: Some(vec![last]),
        };
        let status = start(&PathBuf::from("/bin/sh"), &spec, 0)
            .unwrap()
            .wait()
            .unwrap();
        assert!(status.success());
        let log = std::fs::read_to_string(&spec.log_path).unwrap();
        let list = log.split(':').nth(1).unwrap().trim();
        assert_eq!(list, last.to_string(), "{log}");
    }
}
