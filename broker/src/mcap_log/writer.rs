//! One episode's MCAP file: header, schemas and channels, frames and steps, the
//! summary on finish.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::schema::*;
use super::summary::MAX_CHUNK_BYTES;
use super::{png, proto};

#[derive(Debug, thiserror::Error)]
pub enum McapLogError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("MCAP write to {path} failed: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("frame of episode {episode_id} step {step}: {source}")]
    Png {
        episode_id: u64,
        step: u64,
        source: png::PngEncodeError,
    },
    #[error("frame of episode {episode_id} step {step}: {got} bytes for {width}x{height} RGB")]
    FrameSize {
        episode_id: u64,
        step: u64,
        width: u32,
        height: u32,
        got: usize,
    },
}

/// Writes one episode's MCAP file.
pub struct EpisodeWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    frame_channel: u16,
    step_channel: u16,
    final_channel: u16,
    frame_format: FrameFormat,
    png_level: u32,
    flush_every: u32,
    since_flush: u32,
    sequence: u32,
    episode_id: u64,
    last_log_time_ns: u64,
}

/// The file name of an episode's log inside the log directory.
pub fn episode_file_name(meta: &EpisodeMeta) -> String {
    format!(
        "episode-{:08}-a{}-e{}.mcap",
        meta.episode_id, meta.actor_id, meta.env_id
    )
}

/// `dir/name`, or, when a file is there already (an actor restarted, or the run was
/// resumed, and counts its episodes from 0 again), the first free `stem.rK.mcap`: an
/// earlier log is never overwritten.
pub fn unused_path(dir: &Path, name: &str) -> PathBuf {
    let first = dir.join(name);
    if !first.exists() {
        return first;
    }
    let stem = name.strip_suffix(".mcap").unwrap_or(name);
    (1u32..)
        .map(|k| dir.join(format!("{stem}.r{k}.mcap")))
        .find(|p| !p.exists())
        // The range is unbounded, so `find` returns only on a free name.
        .unwrap_or(first)
}

impl EpisodeWriter {
    /// Creates `path` and writes the header, schemas, channels and the episode metadata.
    pub fn create(
        path: &Path,
        cfg: &McapLogConfig,
        meta: &EpisodeMeta,
    ) -> Result<EpisodeWriter, McapLogError> {
        let mcap_err = |source| McapLogError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(|source| McapLogError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let compression = match cfg.compression {
            ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
            ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
            ChunkCompression::None => None,
        };
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .compression(compression)
            .chunk_size(Some(cfg.chunk_size_bytes.clamp(1, MAX_CHUNK_BYTES / 2)))
            // Single-threaded zstd: deterministic bytes, and no extra threads on 2 cores.
            .compression_threads(0)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_err)?;
        let (schema_name, descriptor) = match cfg.frame_format {
            FrameFormat::Raw => ("foxglove.RawImage", proto::raw_image_descriptor_set()),
            FrameFormat::Png => (
                "foxglove.CompressedImage",
                proto::compressed_image_descriptor_set(),
            ),
        };
        let no_metadata = BTreeMap::new();
        let frame_schema = writer
            .add_schema(schema_name, "protobuf", &descriptor)
            .map_err(mcap_err)?;
        let step_schema = writer
            .add_schema("askact.StepRecord", "jsonschema", STEP_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let object_schema = writer
            .add_schema("askact.Object", "jsonschema", OBJECT_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let frame_channel = writer
            .add_channel(frame_schema, FRAME_TOPIC, "protobuf", &no_metadata)
            .map_err(mcap_err)?;
        let step_channel = writer
            .add_channel(step_schema, STEP_TOPIC, "json", &no_metadata)
            .map_err(mcap_err)?;
        let meta_channel = writer
            .add_channel(object_schema, EPISODE_TOPIC, "json", &no_metadata)
            .map_err(mcap_err)?;
        let final_channel = writer
            .add_channel(object_schema, FINAL_TOPIC, "json", &no_metadata)
            .map_err(mcap_err)?;
        // What the file's own settings say about how to read it back.
        let meta = &EpisodeMeta {
            format_version: LOG_FORMAT_VERSION,
            step_period_ns: cfg.step_period_ns,
            frame_format: cfg.frame_format,
            ..meta.clone()
        };
        // Serialising plain data into JSON cannot fail.
        let meta_json = serde_json::to_string(meta).unwrap_or_default();
        let mut fields = BTreeMap::new();
        fields.insert("run_id".to_string(), meta.run_id.clone());
        fields.insert("episode_id".to_string(), meta.episode_id.to_string());
        fields.insert("seed".to_string(), meta.seed.to_string());
        fields.insert("split".to_string(), meta.split.clone());
        fields.insert("pool_index".to_string(), meta.pool_index.to_string());
        fields.insert("spec_hash".to_string(), meta.spec_hash.clone());
        fields.insert("k".to_string(), meta.k.to_string());
        fields.insert("config_hash".to_string(), meta.config_hash.clone());
        fields.insert("episode".to_string(), meta_json.clone());
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_string(),
                metadata: fields,
            })
            .map_err(mcap_err)?;
        let mut episode = EpisodeWriter {
            path: path.to_path_buf(),
            writer,
            frame_channel,
            step_channel,
            final_channel,
            frame_format: cfg.frame_format,
            png_level: cfg.png_level,
            flush_every: cfg.flush_every_messages.max(1),
            since_flush: 0,
            sequence: 0,
            episode_id: meta.episode_id,
            last_log_time_ns: 0,
        };
        episode.write(meta_channel, 0, meta_json.as_bytes())?;
        // The metadata is what makes a torn file useful; get it to disk at once.
        episode.flush()?;
        Ok(episode)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, source: mcap::McapError) -> McapLogError {
        McapLogError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn write(
        &mut self,
        channel_id: u16,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), McapLogError> {
        self.sequence += 1;
        self.last_log_time_ns = self.last_log_time_ns.max(log_time_ns);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mcap_err(e))?;
        self.since_flush += 1;
        if self.since_flush >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Ends the current chunk and flushes it to the file.
    pub fn flush(&mut self) -> Result<(), McapLogError> {
        self.since_flush = 0;
        self.writer.flush().map_err(|e| self.mcap_err(e))
    }

    /// Logs one RGB frame (`height * width * 3` bytes).
    pub fn write_frame(
        &mut self,
        step: u64,
        log_time_ns: u64,
        width: u32,
        height: u32,
        rgb: &[u8],
    ) -> Result<(), McapLogError> {
        if rgb.len() != width as usize * height as usize * 3 {
            return Err(McapLogError::FrameSize {
                episode_id: self.episode_id,
                step,
                width,
                height,
                got: rgb.len(),
            });
        }
        let message = match self.frame_format {
            FrameFormat::Raw => proto::raw_image(log_time_ns, CAMERA_FRAME_ID, width, height, rgb),
            FrameFormat::Png => {
                let png =
                    png::encode_rgb(width, height, rgb, self.png_level).map_err(|source| {
                        McapLogError::Png {
                            episode_id: self.episode_id,
                            step,
                            source,
                        }
                    })?;
                proto::compressed_image(log_time_ns, CAMERA_FRAME_ID, "png", &png)
            }
        };
        self.write(self.frame_channel, log_time_ns, &message)
    }

    pub fn write_step(
        &mut self,
        log_time_ns: u64,
        record: &StepRecord,
    ) -> Result<(), McapLogError> {
        let json = serde_json::to_vec(record).unwrap_or_default();
        self.write(self.step_channel, log_time_ns, &json)
    }

    /// Writes the final metrics, the summary section and the footer.
    pub fn finish(mut self, final_metrics: &Value) -> Result<PathBuf, McapLogError> {
        let json = serde_json::to_vec(final_metrics).unwrap_or_default();
        let at = self.last_log_time_ns;
        self.write(self.final_channel, at, &json)?;
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        Ok(self.path.clone())
    }
}
