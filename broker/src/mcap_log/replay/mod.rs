//! Reading an episode log back (`askact replay`): the timeline of steps, frame export
//! (PNG files, an animated GIF), and re-simulation that checks every frame and step
//! record bit for bit against the world and renderer rebuilt from the logged spec.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_json::Value;

mod verify;

pub use verify::*;

use super::{
    proto, EpisodeMeta, StepRecord, EPISODE_TOPIC, FINAL_TOPIC, FRAME_TOPIC, METADATA_NAME,
    STEP_TOPIC,
};

/// One logged camera frame, decoded to packed RGB.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFrame {
    /// Episode steps taken when the frame was drawn (0: the first view).
    pub step: u64,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// What one episode file holds.
#[derive(Debug, Clone, Default)]
pub struct EpisodeLog {
    pub path: PathBuf,
    pub meta: EpisodeMeta,
    pub steps: Vec<StepRecord>,
    pub frames: Vec<LoggedFrame>,
    pub final_metrics: Option<Value>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Why reading stopped before the data-end record (a crashed writer), if it did.
    pub torn: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReadLogError {
    #[error("cannot read {path}: {error}")]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{path} is not an MCAP file: {reason}")]
    NotMcap { path: PathBuf, reason: String },
    #[error("{path} holds no askact episode (no {EPISODE_TOPIC} message): {reason}")]
    NoEpisode { path: PathBuf, reason: String },
    #[error("{path}: {topic} message {index} is unreadable: {reason}")]
    BadMessage {
        path: PathBuf,
        topic: String,
        index: usize,
        reason: String,
    },
}

/// The messages and metadata of a file read linearly, up to the last whole chunk.
#[derive(Default)]
struct RawLog {
    topics: BTreeMap<u16, String>,
    /// (channel id, log time, data) in file order.
    messages: Vec<(u16, u64, Vec<u8>)>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    data_end: bool,
}

impl RawLog {
    fn add(&mut self, record: mcap::records::Record<'_>) -> Result<(), mcap::McapError> {
        use mcap::records::Record;
        match record {
            Record::Channel(c) => {
                self.topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                self.messages
                    .push((header.channel_id, header.log_time, data.into_owned()));
            }
            Record::Chunk { header, data } => {
                // Keep a chunk only when all of it decodes (a torn chunk adds nothing).
                let mut inner = RawLog::default();
                super::summary::for_each_chunk_record(&header, &data, |r| inner.add(r))?;
                self.topics.append(&mut inner.topics);
                self.messages.append(&mut inner.messages);
            }
            Record::Metadata(m) => {
                self.metadata.insert(m.name, m.metadata);
            }
            Record::DataEnd(_) => self.data_end = true,
            _ => {}
        }
        Ok(())
    }
}

fn read_raw(path: &Path) -> Result<(RawLog, Option<String>), ReadLogError> {
    let buf = std::fs::read(path).map_err(|error| ReadLogError::Read {
        path: path.to_path_buf(),
        error,
    })?;
    if !buf.starts_with(mcap::MAGIC) {
        return Err(ReadLogError::NotMcap {
            path: path.to_path_buf(),
            reason: "it does not start with the MCAP magic bytes".into(),
        });
    }
    let mut raw = RawLog::default();
    let mut torn = None;
    let reader = mcap::read::LinearReader::new_with_options(
        &buf,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(|e| ReadLogError::NotMcap {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    for record in reader {
        if let Err(err) = record.and_then(|r| raw.add(r)) {
            torn = Some(err.to_string());
            break;
        }
        if raw.data_end {
            break;
        }
    }
    if torn.is_none() && !raw.data_end {
        torn = Some("the file ends before its data-end record".into());
    }
    Ok((raw, torn))
}

fn decode_frame(data: &[u8], step_period_ns: u64, log_time: u64) -> Result<LoggedFrame, String> {
    let step = log_time.checked_div(step_period_ns).unwrap_or(0);
    if let Some(raw) = proto::decode_raw_image(data).filter(|r| r.encoding == "rgb8") {
        let expected = raw.width as usize * raw.height as usize * 3;
        if raw.data.len() != expected {
            return Err(format!(
                "RawImage of {}x{} holds {} bytes, not {expected}",
                raw.width,
                raw.height,
                raw.data.len()
            ));
        }
        return Ok(LoggedFrame {
            step,
            width: raw.width,
            height: raw.height,
            rgb: raw.data.to_vec(),
        });
    }
    let image = proto::decode_compressed_image(data)
        .ok_or("neither a foxglove.RawImage (rgb8) nor a CompressedImage")?;
    if image.format != "png" {
        return Err(format!("frame format {:?} is not png", image.format));
    }
    let (width, height, rgb) = decode_png(image.data)?;
    Ok(LoggedFrame {
        step,
        width,
        height,
        rgb,
    })
}

fn decode_png(data: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
    let mut reader = png::Decoder::new(std::io::Cursor::new(data))
        .read_info()
        .map_err(|e| format!("PNG: {e}"))?;
    let size = reader
        .output_buffer_size()
        .ok_or("PNG: the image is too large")?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("PNG: {e}"))?;
    if info.color_type != png::ColorType::Rgb || info.bit_depth != png::BitDepth::Eight {
        return Err(format!(
            "PNG is {:?} {:?}, not 8-bit RGB",
            info.color_type, info.bit_depth
        ));
    }
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

/// Reads an episode file (also one torn by a crash, up to its last whole chunk).
pub fn read_episode(path: &Path) -> Result<EpisodeLog, ReadLogError> {
    let (raw, torn) = read_raw(path)?;
    let bad = |topic: &str, index: usize, reason: String| ReadLogError::BadMessage {
        path: path.to_path_buf(),
        topic: topic.to_string(),
        index,
        reason,
    };
    let topic_of = |id: u16| raw.topics.get(&id).map_or("", String::as_str);
    let meta_data = raw
        .messages
        .iter()
        .find(|(c, _, _)| topic_of(*c) == EPISODE_TOPIC)
        .map(|(_, _, d)| d.as_slice())
        .or_else(|| {
            raw.metadata
                .get(METADATA_NAME)
                .and_then(|m| m.get("episode"))
                .map(String::as_bytes)
        })
        .ok_or_else(|| ReadLogError::NoEpisode {
            path: path.to_path_buf(),
            reason: torn.clone().unwrap_or_else(|| "none was written".into()),
        })?;
    let meta: EpisodeMeta = serde_json::from_slice(meta_data)
        .map_err(|e| bad(EPISODE_TOPIC, 0, format!("episode metadata JSON: {e}")))?;
    let mut log = EpisodeLog {
        path: path.to_path_buf(),
        torn,
        metadata: raw.metadata.clone(),
        ..EpisodeLog::default()
    };
    let (mut n_frames, mut n_steps) = (0, 0);
    for (channel, log_time, data) in &raw.messages {
        match topic_of(*channel) {
            FRAME_TOPIC => {
                let frame = decode_frame(data, meta.step_period_ns, *log_time)
                    .map_err(|e| bad(FRAME_TOPIC, n_frames, e))?;
                log.frames.push(frame);
                n_frames += 1;
            }
            STEP_TOPIC => {
                let record = serde_json::from_slice(data)
                    .map_err(|e| bad(STEP_TOPIC, n_steps, format!("step record JSON: {e}")))?;
                log.steps.push(record);
                n_steps += 1;
            }
            FINAL_TOPIC => {
                log.final_metrics = Some(
                    serde_json::from_slice(data)
                        .map_err(|e| bad(FINAL_TOPIC, 0, format!("JSON: {e}")))?,
                );
            }
            _ => {}
        }
    }
    log.meta = meta;
    Ok(log)
}

fn terms_text(terms: &Option<sim::RewardTerms>) -> String {
    let Some(t) = terms else {
        return "-".into();
    };
    let parts: Vec<String> = [
        ("success", t.success),
        ("subgoal", t.subgoal),
        ("useful", t.useful),
        ("over_budget", t.over_budget),
        ("step", t.step),
    ]
    .iter()
    .filter(|(_, v)| *v != 0.0)
    .map(|(name, v)| format!("{name} {v:+}"))
    .collect();
    parts.join(", ")
}

fn clip(text: &str, chars: usize) -> String {
    if text.chars().count() <= chars {
        return text.to_string();
    }
    let mut out: String = text.chars().take(chars.saturating_sub(1)).collect();
    out.push('…');
    out
}

/// The `askact replay FILE` view: the episode's identity, then one line per step.
pub fn timeline(log: &EpisodeLog) -> String {
    let m = &log.meta;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "episode {} (actor {}, env {}), seed {}, split {}, pool entry {} of {} (seed {}), K {}, budget {}",
        m.episode_id,
        m.actor_id,
        m.env_id,
        m.seed,
        if m.split.is_empty() { "-" } else { &m.split },
        m.pool_index,
        m.pool_size,
        m.pool_seed,
        m.k,
        m.question_budget
    );
    let instruction = m
        .episode_spec
        .get("instruction")
        .and_then(Value::as_str)
        .unwrap_or("(spec not in the log)");
    let _ = writeln!(out, "instruction: {instruction}");
    let _ = writeln!(
        out,
        "spec: {}; {} frames {}x{}; {} steps",
        m.spec_status,
        log.frames.len(),
        m.image_width,
        m.image_height,
        log.steps.len()
    );
    let _ = writeln!(
        out,
        "{:>4}  {:<44} {:<5} {:<28} {:>8}  {:<30} verdict",
        "step", "action", "valid", "answer", "reward", "terms"
    );
    for s in &log.steps {
        let verdict = match &s.judge {
            Some(j) => format!(
                "{} ({:?}{}, {:.1} ms)",
                if j.verdict.useful {
                    "useful"
                } else {
                    "not useful"
                },
                j.source,
                if j.fallback { ", fallback" } else { "" },
                j.round_trip_us.max(j.latency_us) as f64 / 1000.0
            )
            .to_lowercase(),
            None => String::new(),
        };
        let end = match (s.success, s.truncated, s.done) {
            (true, _, _) => "  [success]",
            (_, true, _) => "  [truncated]",
            (_, _, true) => "  [done]",
            _ => "",
        };
        let _ = writeln!(
            out,
            "{:>4}  {:<44} {:<5} {:<28} {:>8.3}  {:<30} {verdict}{end}",
            s.step,
            clip(&s.action, 44),
            if s.valid { "yes" } else { "no" },
            clip(s.answer.as_deref().unwrap_or(""), 28),
            s.reward,
            clip(&terms_text(&s.terms), 30),
        );
    }
    if let Some(metrics) = &log.final_metrics {
        let _ = writeln!(out, "final: {metrics}");
    }
    if let Some(reason) = &log.torn {
        let _ = writeln!(out, "torn: read up to the last whole chunk ({reason})");
    }
    out
}

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("the log holds no frames")]
    NoFrames,
    #[error("cannot write {path}: {error}")]
    Write {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("frame of step {step}: {error}")]
    Png {
        step: u64,
        error: super::png::PngEncodeError,
    },
    #[error("frames differ in size ({first} and {other}); a GIF needs one size")]
    MixedSizes { first: String, other: String },
    #[error(transparent)]
    Gif(#[from] super::gif::GifEncodeError),
}

/// Writes each frame as `DIR/frame-SSSS.png` (SSSS: the episode step); returns the paths.
pub fn export_frames(log: &EpisodeLog, dir: &Path) -> Result<Vec<PathBuf>, ExportError> {
    if log.frames.is_empty() {
        return Err(ExportError::NoFrames);
    }
    std::fs::create_dir_all(dir).map_err(|error| ExportError::Write {
        path: dir.to_path_buf(),
        error,
    })?;
    let mut paths = Vec::with_capacity(log.frames.len());
    for frame in &log.frames {
        let png =
            super::png::encode_rgb(frame.width, frame.height, &frame.rgb, 6).map_err(|error| {
                ExportError::Png {
                    step: frame.step,
                    error,
                }
            })?;
        let path = dir.join(format!("frame-{:04}.png", frame.step));
        std::fs::write(&path, png).map_err(|error| ExportError::Write {
            path: path.clone(),
            error,
        })?;
        paths.push(path);
    }
    Ok(paths)
}

/// Writes the frames as one looping GIF, one frame per step period.
pub fn export_gif(log: &EpisodeLog, path: &Path) -> Result<(), ExportError> {
    let first = log.frames.first().ok_or(ExportError::NoFrames)?;
    if let Some(other) = log
        .frames
        .iter()
        .find(|f| (f.width, f.height) != (first.width, first.height))
    {
        return Err(ExportError::MixedSizes {
            first: format!("{}x{}", first.width, first.height),
            other: format!("{}x{}", other.width, other.height),
        });
    }
    let delay_cs = (log.meta.step_period_ns / 10_000_000).clamp(2, u64::from(u16::MAX)) as u16;
    let frames: Vec<Vec<u8>> = log.frames.iter().map(|f| f.rgb.clone()).collect();
    let gif = super::gif::encode_rgb_frames(first.width, first.height, &frames, delay_cs)?;
    std::fs::write(path, gif).map_err(|error| ExportError::Write {
        path: path.to_path_buf(),
        error,
    })
}

#[derive(Debug, thiserror::Error)]
pub enum RewriteError {
    #[error(transparent)]
    Read(#[from] ReadLogError),
    #[error("cannot create {path}: {error}")]
    Create {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("writing {path}: {error}")]
    Mcap {
        path: PathBuf,
        error: mcap::McapError,
    },
}

/// Copies an MCAP file message by message, letting `edit(topic, index within the topic,
/// data)` change each payload on the way (tests tamper with logs this way). Metadata
/// records are copied too.
pub fn rewrite_messages(
    input: &Path,
    output: &Path,
    mut edit: impl FnMut(&str, usize, &mut Vec<u8>),
) -> Result<(), RewriteError> {
    let buf = std::fs::read(input).map_err(|error| ReadLogError::Read {
        path: input.to_path_buf(),
        error,
    })?;
    let not_mcap = |e: mcap::McapError| ReadLogError::NotMcap {
        path: input.to_path_buf(),
        reason: e.to_string(),
    };
    let (raw, _) = read_raw(input)?;
    let mcap_err = |error| RewriteError::Mcap {
        path: output.to_path_buf(),
        error,
    };
    let file = std::fs::File::create(output).map_err(|error| RewriteError::Create {
        path: output.to_path_buf(),
        error,
    })?;
    let mut writer = mcap::WriteOptions::new()
        .profile("")
        .compression_threads(0)
        .create(std::io::BufWriter::new(file))
        .map_err(mcap_err)?;
    for (name, fields) in &raw.metadata {
        writer
            .write_metadata(&mcap::records::Metadata {
                name: name.clone(),
                metadata: fields.clone(),
            })
            .map_err(mcap_err)?;
    }
    let mut per_topic: BTreeMap<String, usize> = BTreeMap::new();
    for message in mcap::MessageStream::new(&buf).map_err(not_mcap)? {
        let mut message = message.map_err(not_mcap)?;
        let index = per_topic.entry(message.channel.topic.clone()).or_default();
        let mut data = message.data.into_owned();
        edit(&message.channel.topic, *index, &mut data);
        *index += 1;
        message.data = data.into();
        writer.write(&message).map_err(mcap_err)?;
    }
    writer.finish().map_err(mcap_err)?;
    Ok(())
}
