//! Verdicts of identical prompts, kept in memory and optionally appended to a JSONL file
//! that a later run loads (so a re-run of the same episodes costs no LLM calls).

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use sim::Verdict;

/// 128-bit FNV-1a: stable across builds and processes (the key is stored on disk), and
/// wide enough that collisions among a run's prompts are out of reach.
pub fn prompt_key(parts: &[&str]) -> u128 {
    const OFFSET: u128 = 0x6c62272e07bb014262b821756295c58d;
    const PRIME: u128 = 0x0000000001000000000000000000013B;
    let mut hash = OFFSET;
    for part in parts {
        for &byte in part.as_bytes() {
            hash ^= u128::from(byte);
            hash = hash.wrapping_mul(PRIME);
        }
        // A separator byte, so ("ab", "c") and ("a", "bc") differ.
        hash ^= 0xff;
        hash = hash.wrapping_mul(PRIME);
    }
    hash
}

#[derive(Serialize, Deserialize)]
struct CacheLine {
    key: String,
    verdict: Verdict,
}

#[derive(Debug, thiserror::Error)]
pub enum CacheOpenError {
    #[error("cannot open the judge cache file {path}: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot read the judge cache file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// A bounded prompt → verdict map.
pub struct PromptCache {
    entries: Mutex<HashMap<u128, Verdict>>,
    max_entries: usize,
    file: Option<Mutex<File>>,
    path: Option<PathBuf>,
}

impl PromptCache {
    pub fn in_memory(max_entries: usize) -> PromptCache {
        PromptCache {
            entries: Mutex::new(HashMap::new()),
            max_entries,
            file: None,
            path: None,
        }
    }

    /// Loads `path` if it exists (skipping torn or foreign lines, e.g. after a crash) and
    /// appends new entries to it.
    pub fn with_file(path: &Path, max_entries: usize) -> Result<PromptCache, CacheOpenError> {
        let mut entries = HashMap::new();
        let mut skipped = 0usize;
        let mut torn_tail = false;
        if path.exists() {
            let text = std::fs::read(path).map_err(|source| CacheOpenError::Read {
                path: path.to_path_buf(),
                source,
            })?;
            torn_tail = !text.is_empty() && !text.ends_with(b"\n");
            for line in text.split(|&b| b == b'\n').filter(|l| !l.is_empty()) {
                let parsed = serde_json::from_slice::<CacheLine>(line)
                    .ok()
                    .and_then(|l| {
                        u128::from_str_radix(&l.key, 16)
                            .ok()
                            .map(|k| (k, l.verdict))
                    });
                match parsed {
                    Some((key, verdict)) if entries.len() < max_entries => {
                        entries.insert(key, verdict);
                    }
                    Some(_) => {}
                    None => skipped += 1,
                }
            }
        }
        if skipped > 0 {
            tracing::warn!(path = %path.display(), skipped, "skipped unreadable judge cache lines");
        }
        tracing::info!(path = %path.display(), entries = entries.len(), "judge cache loaded");
        let mut file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|source| CacheOpenError::Open {
                path: path.to_path_buf(),
                source,
            })?;
        if torn_tail {
            // End the torn line so the next entry starts a line of its own.
            file.write_all(b"\n")
                .map_err(|source| CacheOpenError::Open {
                    path: path.to_path_buf(),
                    source,
                })?;
        }
        Ok(PromptCache {
            entries: Mutex::new(entries),
            max_entries,
            file: Some(Mutex::new(file)),
            path: Some(path.to_path_buf()),
        })
    }

    pub fn get(&self, key: u128) -> Option<Verdict> {
        lock(&self.entries).get(&key).cloned()
    }

    pub fn len(&self) -> usize {
        lock(&self.entries).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Stores a verdict; a full cache keeps its old entries (a run's prompts rarely repeat
    /// across episodes, so eviction order matters little).
    pub fn insert(&self, key: u128, verdict: &Verdict) {
        {
            let mut entries = lock(&self.entries);
            if entries.len() >= self.max_entries || entries.contains_key(&key) {
                return;
            }
            entries.insert(key, verdict.clone());
        }
        if let Some(file) = &self.file {
            let line = CacheLine {
                key: format!("{key:032x}"),
                verdict: verdict.clone(),
            };
            // Serialising a plain struct into a String cannot fail.
            let mut text = serde_json::to_string(&line).unwrap_or_default();
            text.push('\n');
            // One write per line, so a crash tears at most the last line.
            if let Err(err) = lock(file).write_all(text.as_bytes()) {
                tracing::warn!(path = ?self.path, %err, "cannot append to the judge cache file");
            }
        }
    }
}

/// A poisoned lock only means another thread panicked mid-update of a plain map; the map
/// itself is still consistent, so keep going.
fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn verdict(answer: &str) -> Verdict {
        Verdict {
            answer: answer.into(),
            useful: true,
        }
    }

    #[test]
    fn key_separates_parts() {
        assert_ne!(prompt_key(&["ab", "c"]), prompt_key(&["a", "bc"]));
        assert_eq!(prompt_key(&["x", "y"]), prompt_key(&["x", "y"]));
    }

    #[test]
    fn memory_cache_is_bounded() {
        let cache = PromptCache::in_memory(2);
        cache.insert(1, &verdict("a"));
        cache.insert(2, &verdict("b"));
        cache.insert(3, &verdict("c"));
        assert_eq!(cache.len(), 2);
        assert_eq!(cache.get(1).unwrap().answer, "a");
        assert!(cache.get(3).is_none());
    }

    #[test]
    fn file_cache_survives_a_restart_and_a_torn_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("judge-cache.jsonl");
        {
            let cache = PromptCache::with_file(&path, 100).unwrap();
            cache.insert(7, &verdict("yes"));
            cache.insert(u128::MAX, &verdict("no"));
        }
        let mut file = OpenOptions::new().append(true).open(&path).unwrap();
        file.write_all(b"{\"key\": \"12").unwrap();
        drop(file);
        let cache = PromptCache::with_file(&path, 100).unwrap();
        assert_eq!(cache.len(), 2);
        assert_eq!(cache.get(u128::MAX).unwrap().answer, "no");
        cache.insert(9, &verdict("later"));
        drop(cache);
        let cache = PromptCache::with_file(&path, 100).unwrap();
        assert_eq!(cache.get(9).unwrap().answer, "later");
    }
}
