//! Isolated iceoryx2 configurations (one per run or test) and cleanup of what a run
//! leaves behind in `/dev/shm` and under the iceoryx2 root directory.

use std::path::{Path, PathBuf};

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
    Path::new(ROOT_PARENT).join(fs_tag(prefix))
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
    let unusable = |path: String| ConfigError::UnusablePath {
        prefix: prefix.to_string(),
        path,
    };
    let mut config = Config::default();
    let iox = iox_prefix(prefix);
    config.global.prefix = FileName::new(iox.as_bytes()).map_err(|_| unusable(iox.clone()))?;
    // iceoryx2 wants the root path with a trailing separator.
    let root = format!("{}/", root_dir(prefix).display());
    let root_path =
        iceoryx2::prelude::Path::new(root.as_bytes()).map_err(|_| unusable(root.clone()))?;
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
    let config = iceoryx_config(prefix)?;
    let mut report = SweepReport::default();
    let listed = Node::<Ipc>::list(&config, |state| {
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
    Ok(report)
}

/// [`sweep_dead_nodes`], then, when no node of the run is alive, removes every leftover
/// file of the run in `/dev/shm` and under its root directory. Only for a moment when no
/// process of the run can be starting: a launcher before it spawns its children or after
/// they exit, a process on its way out. A peer creating its node between the listing and
/// the removal would lose its files (two probes starting together failed that way).
pub fn sweep_run_resources(prefix: &str) -> Result<SweepReport, ConfigError> {
    let mut report = sweep_dead_nodes(prefix)?;
    if report.alive_nodes == 0 {
        for path in list_run_resources(prefix) {
            let removed = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            match removed {
                Ok(()) => report.files_removed += 1,
                Err(err) if err.kind() == std::io::ErrorKind::NotFound => {}
                Err(err) => tracing::warn!(path = %path.display(), %err, "could not remove"),
            }
        }
    }
    Ok(report)
}

/// Every file of the run: shared-memory objects named with its prefix and its root
/// directory (if present). Tests list these after a run to prove nothing leaked.
pub fn list_run_resources(prefix: &str) -> Vec<PathBuf> {
    let iox = iox_prefix(prefix);
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir(SHM_DIR) {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&iox) {
                found.push(entry.path());
            }
        }
    }
    let root = root_dir(prefix);
    if root.exists() {
        found.push(root);
    }
    found.sort();
    found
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
}
