//! `askact replay --summary`'s tally of a log: channels, schemas, message counts, with a
//! linear scan when the summary section is missing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The largest uncompressed chunk a reader inflates. The writer closes a chunk near
/// `chunk_size_bytes` (capped at half this) plus one message, so a header claiming more is
/// damage.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// Calls `f` on each record of one chunk. The chunk is inflated here rather than by the
/// mcap crate's chunk reader, which allocates whatever size a damaged header or a damaged
/// record length inside the chunk claims (fuzzing found 28 PB and 216 PB requests, which
/// abort the process). Here the header's size is checked against [`MAX_CHUNK_BYTES`], the
/// inflated bytes against the header's size and CRC, and each record's length against the
/// bytes left.
pub(crate) fn for_each_chunk_record(
    header: &mcap::records::ChunkHeader,
    data: &[u8],
    f: impl FnMut(mcap::records::Record<'_>) -> Result<(), mcap::McapError>,
) -> Result<(), mcap::McapError> {
    use std::io::Read;
    let claimed = header.uncompressed_size;
    // Only an inflated chunk is allocated; an uncompressed one is already in memory.
    let size = match usize::try_from(claimed) {
        Ok(size) if claimed <= MAX_CHUNK_BYTES || header.compression.is_empty() => size,
        _ => return Err(mcap::McapError::ChunkTooLarge(claimed)),
    };
    let decompression = |e: std::io::Error| mcap::McapError::DecompressionError(e.to_string());
    let inflated = match header.compression.as_str() {
        "" => std::borrow::Cow::Borrowed(data),
        "zstd" => zstd::bulk::decompress(data, size)
            .map_err(decompression)?
            .into(),
        "lz4" => {
            let mut out = Vec::with_capacity(size);
            lz4::Decoder::new(data)
                .map_err(decompression)?
                .take(claimed.saturating_add(1))
                .read_to_end(&mut out)
                .map_err(decompression)?;
            out.into()
        }
        other => return Err(mcap::McapError::UnsupportedCompression(other.to_string())),
    };
    if inflated.len() != size {
        return Err(mcap::McapError::DecompressionError(format!(
            "the chunk inflates to {} bytes, its header says {size}",
            inflated.len()
        )));
    }
    let calculated = crc32fast::hash(&inflated);
    if header.uncompressed_crc != 0 && calculated != header.uncompressed_crc {
        return Err(mcap::McapError::BadChunkCrc {
            saved: header.uncompressed_crc,
            calculated,
        });
    }
    chunk_records(&inflated, f)
}

/// The records of an inflated chunk, read here too: the crate's linear reader would inflate
/// a chunk nested inside this one with its own allocation. Only schemas, channels and
/// messages belong in a chunk; another known record there is damage, and an unknown or
/// private opcode is skipped, as the format asks of readers.
fn chunk_records(
    mut rest: &[u8],
    mut f: impl FnMut(mcap::records::Record<'_>) -> Result<(), mcap::McapError>,
) -> Result<(), mcap::McapError> {
    use mcap::records::op;
    while !rest.is_empty() {
        let (op, body, tail) = split_record(rest).ok_or(mcap::McapError::UnexpectedEoc)?;
        match op {
            op::SCHEMA | op::CHANNEL | op::MESSAGE => f(mcap::read::parse_record(op, body)?)?,
            op if op > op::DATA_END => {}
            op => {
                return Err(mcap::McapError::DecompressionError(format!(
                    "the chunk holds a record of opcode {op:#04x}; only schemas, channels and \
                     messages belong in a chunk"
                )))
            }
        }
        rest = tail;
    }
    Ok(())
}

/// One record's opcode, body and what follows it, or `None` if the bytes end inside it.
fn split_record(bytes: &[u8]) -> Option<(u8, &[u8], &[u8])> {
    let (&op, rest) = bytes.split_first()?;
    let len = rest.get(..8)?;
    let len = usize::try_from(u64::from_le_bytes(len.try_into().ok()?)).ok()?;
    let rest = &rest[8..];
    (len <= rest.len()).then(|| (op, &rest[..len], &rest[len..]))
}

/// One channel of a log, with its message count.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
pub struct ChannelSummary {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub messages: u64,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
pub struct SchemaSummary {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data_bytes: usize,
}

/// What [`summarize`] found in a file.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
pub struct McapSummary {
    /// The file has its summary section and footer (it was closed properly).
    pub complete: bool,
    pub channels: Vec<ChannelSummary>,
    pub schemas: Vec<SchemaSummary>,
    pub messages: u64,
    pub chunks: u64,
    pub start_time_ns: u64,
    pub end_time_ns: u64,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// For a torn file: why linear reading stopped (after the last full chunk).
    pub stopped_at: Option<String>,
}

impl std::fmt::Display for McapSummary {
    /// The `askact replay --info` view: state, then channels with schemas and counts.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = if self.complete {
            "complete (summary and index present)".to_string()
        } else {
            format!(
                "torn, read up to the last whole chunk ({})",
                self.stopped_at.as_deref().unwrap_or("unknown end")
            )
        };
        writeln!(f, "file:     {state}")?;
        writeln!(
            f,
            "messages: {} in {} chunks, log time {:.3} s .. {:.3} s",
            self.messages,
            self.chunks,
            self.start_time_ns as f64 / 1e9,
            self.end_time_ns as f64 / 1e9
        )?;
        writeln!(
            f,
            "{:>4}  {:<16} {:>8}  {:<10} schema",
            "id", "topic", "messages", "encoding"
        )?;
        for c in &self.channels {
            writeln!(
                f,
                "{:>4}  {:<16} {:>8}  {:<10} {} ({})",
                c.id, c.topic, c.messages, c.message_encoding, c.schema_name, c.schema_encoding
            )?;
        }
        for (name, fields) in &self.metadata {
            let keys: Vec<&str> = fields.keys().map(String::as_str).collect();
            writeln!(f, "metadata {name}: {}", keys.join(", "))?;
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SummarizeError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file: {source}")]
    NotMcap {
        path: PathBuf,
        source: mcap::McapError,
    },
}

/// Channels, schemas and message counts of a log. Uses the summary section when the file
/// has one; otherwise reads linearly up to the last complete chunk (a crashed writer).
pub fn summarize(path: &Path) -> Result<McapSummary, SummarizeError> {
    let buf = std::fs::read(path).map_err(|source| SummarizeError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    if !buf.starts_with(mcap::MAGIC) {
        return Err(SummarizeError::NotMcap {
            path: path.to_path_buf(),
            source: mcap::McapError::BadMagic,
        });
    }
    if let Ok(Some(summary)) = mcap::Summary::read(&buf) {
        if let Some(stats) = &summary.stats {
            let mut metadata = BTreeMap::new();
            for index in &summary.metadata_indexes {
                // mcap::read::metadata adds offset and length unchecked: a damaged index
                // overflows or slices backwards and panics (found by fuzzing).
                let in_file = index
                    .offset
                    .checked_add(index.length)
                    .is_some_and(|end| end <= buf.len() as u64);
                if !in_file {
                    continue;
                }
                if let Ok(record) = mcap::read::metadata(&buf, index) {
                    metadata.insert(record.name, record.metadata);
                }
            }
            let mut channels: Vec<ChannelSummary> = summary
                .channels
                .values()
                .map(|c| ChannelSummary {
                    id: c.id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    schema_name: c
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    schema_encoding: c
                        .schema
                        .as_ref()
                        .map(|s| s.encoding.clone())
                        .unwrap_or_default(),
                    messages: stats
                        .channel_message_counts
                        .get(&c.id)
                        .copied()
                        .unwrap_or(0),
                })
                .collect();
            channels.sort_by_key(|c| c.id);
            let mut schemas: Vec<SchemaSummary> = summary
                .schemas
                .values()
                .map(|s| SchemaSummary {
                    id: s.id,
                    name: s.name.clone(),
                    encoding: s.encoding.clone(),
                    data_bytes: s.data.len(),
                })
                .collect();
            schemas.sort_by_key(|s| s.id);
            return Ok(McapSummary {
                complete: true,
                channels,
                schemas,
                messages: stats.message_count,
                chunks: u64::from(stats.chunk_count),
                start_time_ns: stats.message_start_time,
                end_time_ns: stats.message_end_time,
                metadata,
                stopped_at: None,
            });
        }
    }
    Ok(summarize_linear(&buf))
}

#[derive(Default)]
struct LinearTally {
    schemas: BTreeMap<u16, SchemaSummary>,
    channels: BTreeMap<u16, ChannelSummary>,
    schema_of: BTreeMap<u16, u16>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    messages: u64,
    chunks: u64,
    start: Option<u64>,
    end: u64,
    data_end: bool,
}

impl LinearTally {
    fn add(&mut self, record: mcap::records::Record<'_>) -> Result<(), mcap::McapError> {
        use mcap::records::Record;
        match record {
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    SchemaSummary {
                        id: header.id,
                        name: header.name,
                        encoding: header.encoding,
                        data_bytes: data.len(),
                    },
                );
            }
            Record::Channel(c) => {
                self.schema_of.insert(c.id, c.schema_id);
                self.channels.entry(c.id).or_insert(ChannelSummary {
                    id: c.id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_name: String::new(),
                    schema_encoding: String::new(),
                    messages: 0,
                });
            }
            Record::Message { header, .. } => {
                self.messages += 1;
                self.start = Some(
                    self.start
                        .map_or(header.log_time, |s| s.min(header.log_time)),
                );
                self.end = self.end.max(header.log_time);
                if let Some(c) = self.channels.get_mut(&header.channel_id) {
                    c.messages += 1;
                }
            }
            Record::Chunk { header, data } => {
                // Tally the chunk only when all of it decodes.
                let mut inner = LinearTally {
                    schemas: std::mem::take(&mut self.schemas),
                    channels: std::mem::take(&mut self.channels),
                    schema_of: std::mem::take(&mut self.schema_of),
                    ..LinearTally::default()
                };
                let result = for_each_chunk_record(&header, &data, |r| inner.add(r));
                self.schemas = inner.schemas;
                self.channels = inner.channels;
                self.schema_of = inner.schema_of;
                result?;
                self.chunks += 1;
                self.messages += inner.messages;
                if let Some(s) = inner.start {
                    self.start = Some(self.start.map_or(s, |t| t.min(s)));
                }
                self.end = self.end.max(inner.end);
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

fn summarize_linear(buf: &[u8]) -> McapSummary {
    let mut tally = LinearTally::default();
    let mut stopped_at = None;
    match mcap::read::LinearReader::new_with_options(
        buf,
        mcap::read::Options::IgnoreEndMagic.into(),
    ) {
        Ok(reader) => {
            for record in reader {
                if let Err(err) = record.and_then(|r| tally.add(r)) {
                    stopped_at = Some(err.to_string());
                    break;
                }
                if tally.data_end {
                    break;
                }
            }
        }
        Err(err) => stopped_at = Some(err.to_string()),
    }
    if stopped_at.is_none() && !tally.data_end {
        stopped_at = Some("the file ends before its data-end record".to_string());
    }
    for (id, channel) in tally.channels.iter_mut() {
        if let Some(schema) = tally.schema_of.get(id).and_then(|s| tally.schemas.get(s)) {
            channel.schema_name = schema.name.clone();
            channel.schema_encoding = schema.encoding.clone();
        }
    }
    McapSummary {
        complete: false,
        channels: tally.channels.into_values().collect(),
        schemas: tally.schemas.into_values().collect(),
        messages: tally.messages,
        chunks: tally.chunks,
        start_time_ns: tally.start.unwrap_or(0),
        end_time_ns: tally.end,
        metadata: tally.metadata,
        stopped_at,
    }
}
