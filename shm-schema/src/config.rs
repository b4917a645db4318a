//! Isolated iceoryx2 configurations (one per run or test) and cleanup of what a run
//! leaves behind in `/dev/shm` and under the iceoryx2 root directory.

use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use crate::Ipc;

/// Where iceoryx2 keeps shared memory on Linux (POSIX shm).
const SHM_DIR: &str = "/dev/shm";
/// Parent of every run's iceoryx2 root directory (service and node files).
const ROOT_PARENT: &str = "/tmp/iceoryx2";
/// Longest run prefix we accept; iceoryx2 file names are capped at 255 bytes and the
/// prefix is prepended to every one of them.
const MAX_PREFIX_LEN: usize = 48;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error(
        "iceoryx2 prefix {prefix:?} is invalid: use 1..={MAX_PREFIX_LEN} characters of [a-z0-9_-]"
    )]
    InvalidPrefix { prefix: String },
    #[error("iceoryx2 prefix {prefix:?} gives an unusable path {path:?}")]
    UnusablePath { prefix: String, path: String },
}

/// A short stable tag for a prefix. iceoryx2 puts the root path and the file prefix into
/// Unix socket paths (108 bytes at most), so long test prefixes must not appear verbatim.
fn fs_tag(prefix: &str) -> String {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in prefix.bytes() {
        hash ^= u64::from(byte);
        hash = hash.wrapping_mul(0x0100_0000_01b3);
    }
    format!("ax{:012x}", hash & 0xffff_ffff_ffff)
}

/// The iceoryx2 prefix every shared-memory file of the run starts with.
pub fn iox_prefix(prefix: &str) -> String {
    format!("{}_", fs_tag(prefix))
}

/// The directory holding the run's iceoryx2 service and node files.
pub fn root_dir(prefix: &str) -> PathBuf {
    tag_root(&fs_tag(prefix))
}

fn tag_root(tag: &str) -> PathBuf {
    Path::new(ROOT_PARENT).join(tag)
}

/// An iceoryx2 config isolated to `prefix`: its own file prefix in `/dev/shm` and its own
/// root directory, so parallel runs and tests never see each other's services or nodes.
pub fn iceoryx_config(prefix: &str) -> Result<Config, ConfigError> {
    let valid = !prefix.is_empty()
        && prefix.len() <= MAX_PREFIX_LEN
        && prefix
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-');
    if !valid {
        return Err(ConfigError::InvalidPrefix {
            prefix: prefix.to_string(),
        });
    }
    tag_config(&fs_tag(prefix)).map_err(|path| ConfigError::UnusablePath {
        prefix: prefix.to_string(),
        path,
    })
}

/// The config of the run whose files carry `tag`; the error is the unusable path.
fn tag_config(tag: &str) -> Result<Config, String> {
    let mut config = Config::default();
    let iox = format!("{tag}_");
    config.global.prefix = FileName::new(iox.as_bytes()).map_err(|_| iox.clone())?;
    // iceoryx2 wants the root path with a trailing separator.
    let root = format!("{}/", tag_root(tag).display());
    let root_path = iceoryx2::prelude::Path::new(root.as_bytes()).map_err(|_| root.clone())?;
    config.global.set_root_path(&root_path);
    Ok(config)
}

/// What [`sweep_run_resources`] found and did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct SweepReport {
    pub alive_nodes: usize,
    pub dead_nodes_cleaned: usize,
    pub dead_nodes_failed: usize,
    pub files_removed: usize,
}

/// Removes the stale iceoryx2 resources of every dead node of the run (a killed peer's
/// ports and node files) and leaves everything else. Safe beside peers that are starting:
/// a process that joins a running set (an actor, the learner's gather) calls this.
pub fn sweep_dead_nodes(prefix: &str) -> Result<SweepReport, ConfigError> {
    Ok(sweep_dead_nodes_of(&iceoryx_config(prefix)?))
}

fn sweep_dead_nodes_of(config: &Config) -> SweepReport {
    let mut report = SweepReport::default();
    let listed = Node::<Ipc>::list(config, |state| {
        match state {
            NodeState::Alive(_) => report.alive_nodes += 1,
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(()) => report.dead_nodes_cleaned += 1,
                Err(err) => {
                    tracing::warn!(?err, "could not clean up a dead iceoryx2 node");
                    report.dead_nodes_failed += 1;
                }
            },
            // Inaccessible/undefined nodes may belong to a live process; leave them.
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.alive_nodes += 1,
        }
        CallbackProgression::Continue
    });
    if let Err(err) = listed {
        // No node directory yet means nothing to sweep.
        tracing::debug!(?err, "iceoryx2 node list failed");
    }
    report
}

/// [`sweep_dead_nodes`], then, when no node of the run is alive, removes every leftover
/// file of the run in `/dev/shm` and under its root directory. Only for a moment when no
/// process of the run can be starting: a launcher before it spawns its children or after
/// they exit, a process on its way out. A peer creating its node between the listing and
/// the removal would lose its files (two probes starting together failed that way).
pub fn sweep_run_resources(prefix: &str) -> Result<SweepReport, ConfigError> {
    let mut report = sweep_dead_nodes(prefix)?;
    if report.alive_nodes == 0 {
        report.files_removed += remove_all(&list_run_resources(prefix));
    }
    Ok(report)
}

/// Every file of the run: shared-memory objects named with its prefix and its root
/// directory (if present). Tests list these after a run to prove nothing leaked.
pub fn list_run_resources(prefix: &str) -> Vec<PathBuf> {
    list_tag_resources(&fs_tag(prefix))
}

fn list_tag_resources(tag: &str) -> Vec<PathBuf> {
    let iox = format!("{tag}_");
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&iox) {
                found.push(entry.path());
            }
        }
    }
    let root = tag_root(tag);
    if root.exists() {
        found.push(root);
    }
    found.sort();
    found
}

/// How long a run's files must have been untouched, with no live node, before another run
/// removes them as abandoned. A run that is starting has fresh files; one that is running
/// has live nodes.
pub const ABANDONED_AFTER: Duration = Duration::from_secs(600);

/// What [`sweep_abandoned_runs`] found and did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct AbandonedReport {
    /// Runs (file tags) whose files were removed.
    pub runs_removed: usize,
    pub files_removed: usize,
    /// Runs left alone: a node alive (or not readable), or files touched recently.
    pub runs_kept: usize,
}

/// Removes what killed runs and tests of any prefix left behind (the start-of-run sweep
/// cleans only the run's own prefix, so a SIGKILLed test's files stayed for good). A run's
/// files go only when none of its nodes is alive and none of its files changed within
/// `min_age`.
pub fn sweep_abandoned_runs(min_age: Duration) -> AbandonedReport {
    let mut report = AbandonedReport::default();
    for tag in run_tags() {
        let Ok(config) = tag_config(&tag) else {
            continue;
        };
        let files = list_tag_resources(&tag);
        if files.iter().any(|p| touched_within(p, min_age))
            || sweep_dead_nodes_of(&config).alive_nodes > 0
        {
            report.runs_kept += 1;
            continue;
        }
        let removed = remove_all(&files);
        report.files_removed += removed;
        report.runs_removed += usize::from(removed > 0);
    }
    report
}

/// Every run tag (`ax` and 12 hex digits) with files in `/dev/shm` or a root directory.
fn run_tags() -> Vec<String> {
    let is_tag = |name: &str| {
        name.len() == 14
            && name.starts_with("ax")
            && name[2..].bytes().all(|b| b.is_ascii_hexdigit())
    };
    let mut tags = Vec::new();
    for dir in [SHM_DIR, ROOT_PARENT] {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let tag = name.split('_').next().unwrap_or_default();
            if is_tag(tag) {
                tags.push(tag.to_owned());
            }
        }
    }
    tags.sort();
    tags.dedup();
    tags
}

/// Whether `path`, or anything under it, was modified less than `age` ago (an unreadable
/// time counts as recent: keep what cannot be judged).
fn touched_within(path: &Path, age: Duration) -> bool {
    let recent = |p: &Path| {
        std::fs::symlink_metadata(p)
            .and_then(|m| m.modified())
            .map(|t| t.elapsed().map_or(true, |e| e < age))
            .unwrap_or(true)
    };
    if recent(path) {
        return true;
    }
    if path.is_dir() {
        if let Ok(entries) = std::fs::read_dir(path) {
            return entries.flatten().any(|e| touched_within(&e.path(), age));
        }
    }
    false
}

/// Removes files and directories, counting those removed.
fn remove_all(paths: &[PathBuf]) -> usize {
    let mut removed = 0;
    for path in paths {
        let result = if path.is_dir() {
            std::fs::remove_dir_all(path)
        } else {
            std::fs::remove_file(path)
        };
        match result {
            Ok(()) => removed += 1,
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => {}
            Err(err) => tracing::warn!(path = %path.display(), %err, "could not remove"),
        }
    }
    removed
}

/// Files of the run that belong to live iceoryx2 objects: shared memory and the files
/// inside the root directory (recursively). Empty after a clean shutdown.
pub fn list_run_files(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for entry in entries.flatten() {
                let path = entry.path();
                if path.is_dir() {
                    walk(&path, out);
                } else {
                    out.push(path);
                }
            }
        }
    }
    let mut found: Vec<PathBuf> = list_run_resources(prefix)
        .into_iter()
        .filter(|p| !p.is_dir())
        .collect();
    walk(&root_dir(prefix), &mut found);
    found.sort();
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_prefixes() {
        for bad in ["", "Has Space", "slash/", &"x".repeat(MAX_PREFIX_LEN + 1)] {
            assert!(iceoryx_config(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn isolates_prefix_and_root() {
        let a = iceoryx_config("unit-a").unwrap();
        let b = iceoryx_config("unit-b").unwrap();
        assert_ne!(a.global.prefix, b.global.prefix);
        assert_ne!(a.global.root_path(), b.global.root_path());
        assert_eq!(a.global.prefix.to_string(), iox_prefix("unit-a"));
        assert_eq!(iox_prefix("unit-a"), iox_prefix("unit-a"));
    }

    #[test]
    fn only_the_full_sweep_removes_files_no_node_owns_yet() {
        // A file in the run's root with no live node beside it is what a peer that is still
        // creating its node looks like: joining processes must leave it.
        let prefix = format!("unit-sweep-{}", std::process::id());
        let root = root_dir(&prefix);
        std::fs::create_dir_all(&root).unwrap();
        let pending = root.join("node-being-created");
        std::fs::write(&pending, b"").unwrap();
        let report = sweep_dead_nodes(&prefix).unwrap();
        assert_eq!(report.files_removed, 0, "{report:?}");
        assert!(pending.exists());
        let report = sweep_run_resources(&prefix).unwrap();
        assert_eq!(report.alive_nodes, 0, "{report:?}");
        assert!(report.files_removed > 0, "{report:?}");
        assert!(list_run_resources(&prefix).is_empty());
    }

    fn backdate(paths: &[PathBuf]) {
        let hour_ago = std::time::SystemTime::now() - Duration::from_secs(3600);
        for path in paths {
            if path.is_dir() {
                let inner: Vec<PathBuf> = std::fs::read_dir(path)
                    .unwrap()
                    .map(|e| e.unwrap().path())
                    .collect();
                backdate(&inner);
                let dir = std::fs::File::open(path).unwrap();
                dir.set_modified(hour_ago).unwrap();
                continue;
            }
            let file = std::fs::File::options().append(true).open(path).unwrap();
            file.set_modified(hour_ago).unwrap();
        }
    }

    /// A killed run's files: a node-less root directory and a shared-memory object.
    fn leave_files(prefix: &str) -> Vec<PathBuf> {
        let root = root_dir(prefix);
        std::fs::create_dir_all(&root).unwrap();
        std::fs::write(root.join("left-behind"), b"x").unwrap();
        let shm = Path::new(SHM_DIR).join(format!("{}left.data", iox_prefix(prefix)));
        std::fs::write(&shm, b"x").unwrap();
        list_run_resources(prefix)
    }

    #[test]
    fn only_old_files_of_runs_with_no_live_node_are_abandoned() {
        let pid = std::process::id();
        let old = format!("unit-abandoned-old-{pid}");
        let fresh = format!("unit-abandoned-fresh-{pid}");
        let live = format!("unit-abandoned-live-{pid}");
        let old_files = leave_files(&old);
        assert_eq!(old_files.len(), 2, "{old_files:?}");
        backdate(&old_files);
        leave_files(&fresh);
        let node = NodeBuilder::new()
            .config(&iceoryx_config(&live).unwrap())
            .create::<Ipc>()
            .unwrap();
        let live_files = list_run_files(&live);
        assert!(!live_files.is_empty());
        backdate(&list_run_resources(&live));

        let report = sweep_abandoned_runs(ABANDONED_AFTER);
        assert!(report.runs_removed >= 1, "{report:?}");
        assert!(list_run_resources(&old).is_empty(), "{report:?}");
        assert_eq!(list_run_resources(&fresh).len(), 2, "{report:?}");
        assert_eq!(list_run_files(&live), live_files, "{report:?}");

        drop(node);
        sweep_run_resources(&fresh).unwrap();
        sweep_run_resources(&live).unwrap();
        assert!(list_run_resources(&fresh).is_empty());
        assert!(list_run_resources(&live).is_empty());
    }
}
