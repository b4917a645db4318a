//! Which checkpoints a run keeps: the newest `keep` and the best held-out one. A
//! checkpoint of the tiny policy is ~118 MB (the 151,646-token embedding and its two
//! Adam moments), so keeping every one fills a disk in a long run.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The file beside the checkpoints that names the best held-out one.
pub const BEST_FILE: &str = "best.json";

/// The best held-out evaluation that has a checkpoint of its update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Best {
    pub update: u64,
    pub success: f64,
}

/// The checkpoint file name of `update` (`checkpoint-000123.safetensors`).
pub fn file_name(update: u64) -> String {
    format!("checkpoint-{update:06}.safetensors")
}

/// The update number of `checkpoint-000123.safetensors`.
pub fn update_of(path: &Path) -> Option<u64> {
    let name = path.file_name()?.to_str()?;
    name.strip_prefix("checkpoint-")?
        .strip_suffix(".safetensors")?
        .parse()
        .ok()
}

/// Every checkpoint in `dir`, oldest first.
pub fn checkpoints(dir: &Path) -> std::io::Result<Vec<(u64, PathBuf)>> {
    let mut found: Vec<(u64, PathBuf)> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| update_of(&p).map(|u| (u, p)))
        .collect();
    found.sort_unstable_by_key(|(u, _)| *u);
    Ok(found)
}

/// Deletes the temporary files of checkpoint writes that a killed run left in `dir`
/// (never picked by [`checkpoints`]); returns what it deleted.
pub fn remove_partial(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
        if !path
            .to_str()
            .is_some_and(|s| s.ends_with(".safetensors.tmp"))
        {
            continue;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => removed.push(path),
            Err(e) => {
                tracing::warn!(path = %path.display(), "cannot delete a partial checkpoint: {e}")
            }
        }
    }
    removed
}

/// The newest checkpoint in `dir`; None when there is none or `dir` cannot be read.
pub fn newest(dir: &Path) -> Option<PathBuf> {
    checkpoints(dir).ok()?.pop().map(|(_, p)| p)
}

/// The checkpoints to delete: all but the newest `keep` and the best (`keep` 0 keeps all).
pub fn to_delete(found: &[(u64, PathBuf)], keep: usize, best: Option<u64>) -> Vec<PathBuf> {
    if keep == 0 || found.len() <= keep {
        return Vec::new();
    }
    found[..found.len() - keep]
        .iter()
        .filter(|(u, _)| Some(*u) != best)
        .map(|(_, p)| p.clone())
        .collect()
}

pub fn read_best(dir: &Path) -> Option<Best> {
    let bytes = std::fs::read(dir.join(BEST_FILE)).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// Records `best` (written to a temporary file and renamed, like the checkpoints).
pub fn write_best(dir: &Path, best: Best) -> std::io::Result<()> {
    let tmp = dir.join(format!("{BEST_FILE}.tmp"));
    std::fs::write(
        &tmp,
        serde_json::to_vec(&best).map_err(std::io::Error::other)?,
    )?;
    std::fs::rename(tmp, dir.join(BEST_FILE))
}

/// Deletes what [`to_delete`] names; a file that cannot go is logged, not fatal.
pub fn prune(dir: &Path, keep: usize) {
    let best = read_best(dir).map(|b| b.update);
    let found = match checkpoints(dir) {
        Ok(found) => found,
        Err(e) => {
            tracing::warn!(dir = %dir.display(), "cannot list checkpoints to prune: {e}");
            return;
        }
    };
    for path in to_delete(&found, keep, best) {
        match std::fs::remove_file(&path) {
            Ok(()) => tracing::debug!(path = %path.display(), "old checkpoint removed"),
            Err(e) => tracing::warn!(path = %path.display(), "cannot remove old checkpoint: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(updates: &[u64]) -> Vec<(u64, PathBuf)> {
        updates
            .iter()
            .map(|u| (*u, PathBuf::from(format!("checkpoint-{u:06}.safetensors"))))
            .collect()
    }

    #[test]
    fn the_newest_and_the_best_stay() {
        let found = names(&[25, 50, 75, 100, 125]);
        let gone = to_delete(&found, 2, Some(50));
        assert_eq!(
            gone,
            vec![
                PathBuf::from("checkpoint-000025.safetensors"),
                PathBuf::from("checkpoint-000075.safetensors"),
            ]
        );
        assert!(to_delete(&found, 0, None).is_empty(), "0 keeps every one");
        assert!(to_delete(&found, 5, None).is_empty());
        assert_eq!(to_delete(&found, 4, Some(125)).len(), 1);
    }

    #[test]
    fn prune_reads_the_best_file_and_leaves_other_files() {
        let dir = tempfile::tempdir().unwrap();
        for u in [1u64, 2, 3, 4] {
            std::fs::write(
                dir.path().join(format!("checkpoint-{u:06}.safetensors")),
                b"x",
            )
            .unwrap();
        }
        std::fs::write(dir.path().join("notes.txt"), b"kept").unwrap();
        write_best(
            dir.path(),
            Best {
                update: 1,
                success: 0.5,
            },
        )
        .unwrap();
        prune(dir.path(), 2);
        let left: Vec<u64> = checkpoints(dir.path())
            .unwrap()
            .iter()
            .map(|(u, _)| *u)
            .collect();
        assert_eq!(left, vec![1, 3, 4]);
        assert!(dir.path().join("notes.txt").is_file());
        assert_eq!(read_best(dir.path()).map(|b| b.update), Some(1));
        assert_eq!(
            update_of(Path::new("checkpoint-000042.safetensors")),
            Some(42)
        );
        assert_eq!(update_of(Path::new("checkpoint-x.safetensors")), None);
    }
}
