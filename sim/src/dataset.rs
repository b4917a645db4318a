//! Episode files: JSON Lines, gzipped when the name ends in `.gz`; errors name file and line.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use flate2::read::GzDecoder;
use flate2::write::GzEncoder;
use flate2::Compression;

use crate::config::SimConfig;
use crate::env::{Env, EnvBuildError};
use crate::episode::EpisodeSpec;

#[derive(Debug, thiserror::Error)]
pub enum DatasetReadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: bad episode JSON: {source}")]
    Json {
        path: PathBuf,
        line: usize,
        source: serde_json::Error,
    },
    #[error("{path}:{line}: episode {episode_id:?}: {source}")]
    Build {
        path: PathBuf,
        line: usize,
        episode_id: String,
        source: Box<EnvBuildError>,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetWriteError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: cannot encode episode {episode_id}: {source}")]
    Json {
        path: PathBuf,
        episode_id: String,
        source: serde_json::Error,
    },
}

fn is_gz(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "gz")
}

/// Writes one JSON line per episode (byte-identical for identical episodes).
pub fn write_episodes(path: &Path, episodes: &[EpisodeSpec]) -> Result<(), DatasetWriteError> {
    let io = |source| DatasetWriteError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::create(path).map_err(io)?;
    let mut out: Box<dyn Write> = if is_gz(path) {
        // Fixed header fields (no mtime/name) keep gzipped files byte-identical.
        Box::new(GzEncoder::new(BufWriter::new(file), Compression::default()))
    } else {
        Box::new(BufWriter::new(file))
    };
    for e in episodes {
        let line = serde_json::to_string(e).map_err(|source| DatasetWriteError::Json {
            path: path.to_path_buf(),
            episode_id: e.episode_id.clone(),
            source,
        })?;
        out.write_all(line.as_bytes()).map_err(io)?;
        out.write_all(b"\n").map_err(io)?;
    }
    out.flush().map_err(io)?;
    Ok(())
}

/// Reads episodes (blank lines skipped). `validate` also builds each env, so unknown
/// receptacles or objects and unbuildable scenes fail here with file and line.
pub fn read_episodes(
    path: &Path,
    validate: Option<&SimConfig>,
) -> Result<Vec<EpisodeSpec>, DatasetReadError> {
    let io = |source| DatasetReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    let reader: Box<dyn Read> = if is_gz(path) {
        Box::new(GzDecoder::new(file))
    } else {
        Box::new(file)
    };
    let mut out = Vec::new();
    for (i, line) in BufReader::new(reader).lines().enumerate() {
        let line = line.map_err(io)?;
        if line.trim().is_empty() {
            continue;
        }
        let spec = parse_episode(path, i + 1, &line, validate)?;
        out.push(spec);
    }
    Ok(out)
}

/// Parses (and optionally validates) one episode line; `line` is 1-based.
pub fn parse_episode(
    path: &Path,
    line: usize,
    text: &str,
    validate: Option<&SimConfig>,
) -> Result<EpisodeSpec, DatasetReadError> {
    let spec: EpisodeSpec =
        serde_json::from_str(text).map_err(|source| DatasetReadError::Json {
            path: path.to_path_buf(),
            line,
            source,
        })?;
    if let Some(cfg) = validate {
        Env::new(&spec, cfg).map_err(|source| DatasetReadError::Build {
            path: path.to_path_buf(),
            line,
            episode_id: spec.episode_id.clone(),
            source: Box::new(source),
        })?;
    }
    Ok(spec)
}

/// Reads a single episode from a `.json` file (pretty-printed allowed) or the first
/// line of a JSON Lines file.
pub fn read_single_episode(path: &Path, cfg: &SimConfig) -> Result<EpisodeSpec, DatasetReadError> {
    let io = |source| DatasetReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let text = std::fs::read_to_string(path).map_err(io)?;
    match serde_json::from_str::<EpisodeSpec>(&text) {
        Ok(_) => parse_episode(path, 1, &text, Some(cfg)),
        Err(_) if text.lines().filter(|l| !l.trim().is_empty()).count() > 1 => {
            let (i, first) = text
                .lines()
                .enumerate()
                .find(|(_, l)| !l.trim().is_empty())
                .unwrap_or((0, ""));
            parse_episode(path, i + 1, first, Some(cfg))
        }
        Err(source) => {
            let line = source.line();
            Err(DatasetReadError::Json {
                path: path.to_path_buf(),
                line,
                source,
            })
        }
    }
}
