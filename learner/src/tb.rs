//! A minimal TensorBoard event-file writer: TFRecord framing (length, masked
//! CRC-32C of the length, payload, masked CRC-32C of the payload) around
//! hand-encoded `Event` protobufs carrying scalar `Summary` values.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// CRC-32C (Castagnoli), reflected polynomial 0x82F63B78.
pub fn crc32c(data: &[u8]) -> u32 {
    const fn table() -> [u32; 256] {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0x82F6_3B78 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    }
    static TABLE: [u32; 256] = table();
    let mut crc = !0u32;
    for &b in data {
        crc = TABLE[((crc ^ u32::from(b)) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// TFRecord's masked CRC.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, (u64::from(field) << 3) | u64::from(wire));
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// `Event { wall_time = 1 (double), step = 2 (int64), file_version = 3 | summary = 5 |
/// session_log = 7 }`.
fn event(wall_time: f64, step: i64, body: EventBody<'_>) -> Vec<u8> {
    let mut out = Vec::new();
    put_key(&mut out, 1, 1);
    out.extend_from_slice(&wall_time.to_le_bytes());
    put_key(&mut out, 2, 0);
    put_varint(&mut out, step as u64);
    match body {
        EventBody::FileVersion(v) => put_bytes(&mut out, 3, v.as_bytes()),
        EventBody::Scalars(values) => {
            // Summary { repeated Value value = 1 }, Value { tag = 1, simple_value = 2 (float) }.
            let mut summary = Vec::new();
            for (tag, v) in values {
                let mut value = Vec::new();
                put_bytes(&mut value, 1, tag.as_bytes());
                put_key(&mut value, 2, 5);
                value.extend_from_slice(&v.to_le_bytes());
                put_bytes(&mut summary, 1, &value);
            }
            put_bytes(&mut out, 5, &summary);
        }
        EventBody::SessionStart => {
            // SessionLog { status = 1 (enum): START = 1 }.
            let mut log = Vec::new();
            put_key(&mut log, 1, 0);
            put_varint(&mut log, 1);
            put_bytes(&mut out, 7, &log);
        }
    }
    out
}

enum EventBody<'a> {
    FileVersion(&'a str),
    Scalars(&'a [(&'a str, f32)]),
    SessionStart,
}

fn frame(record: &[u8]) -> Vec<u8> {
    let len = (record.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(record.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(record);
    out.extend_from_slice(&masked_crc32c(record).to_le_bytes());
    out
}

#[derive(Debug, thiserror::Error)]
#[error("tensorboard file {path}: {source}")]
pub struct TbError {
    pub path: PathBuf,
    pub source: std::io::Error,
}

#[derive(Debug)]
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

fn now_secs() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.<secs>.<host>` and writes the version record.
    pub fn create(dir: &Path) -> Result<Self, TbError> {
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "askact".into());
        let path = dir.join(format!("events.out.tfevents.{}.{host}", now_secs() as u64));
        let err = |source| TbError {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(err)?;
        let file = File::create(&path).map_err(err)?;
        let mut w = Self {
            path: path.clone(),
            out: BufWriter::new(file),
        };
        w.write_record(&event(
            now_secs(),
            0,
            EventBody::FileVersion("brain.Event:2"),
        ))?;
        w.flush()?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write_record(&mut self, record: &[u8]) -> Result<(), TbError> {
        self.out
            .write_all(&frame(record))
            .map_err(|source| TbError {
                path: self.path.clone(),
                source,
            })
    }

    /// Several scalars at one step, in one event.
    pub fn scalars(&mut self, step: i64, values: &[(&str, f32)]) -> Result<(), TbError> {
        self.write_record(&event(now_secs(), step, EventBody::Scalars(values)))
    }

    /// A session (re)start at `step`: TensorBoard's Python event loader drops every
    /// event of this run at `step` or later written before it (its purge of orphaned
    /// data). Its Rust data server ignores the record, but when a tag gets a point at a
    /// step it already passed, it drops that tag's points from there on, so a resumed run
    /// shows the rerun updates once in both; an eval at the checkpoint's own step, run
    /// again at the resume, may show twice.
    pub fn session_start(&mut self, step: i64) -> Result<(), TbError> {
        self.write_record(&event(now_secs(), step, EventBody::SessionStart))
    }

    pub fn flush(&mut self) -> Result<(), TbError> {
        self.out.flush().map_err(|source| TbError {
            path: self.path.clone(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn varint(buf: &[u8], pos: &mut usize) -> u64 {
        let mut v = 0u64;
        let mut shift = 0;
        loop {
            let b = buf[*pos];
            *pos += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return v;
            }
            shift += 7;
        }
    }

    /// A small protobuf reader: (field, wire, payload) triples.
    fn fields(buf: &[u8]) -> Vec<(u64, u64, Vec<u8>)> {
        let mut pos = 0;
        let mut out = Vec::new();
        while pos < buf.len() {
            let key = varint(buf, &mut pos);
            let (field, wire) = (key >> 3, key & 7);
            let payload = match wire {
                0 => {
                    let v = varint(buf, &mut pos);
                    v.to_le_bytes().to_vec()
                }
                1 => {
                    pos += 8;
                    buf[pos - 8..pos].to_vec()
                }
                2 => {
                    let len = varint(buf, &mut pos) as usize;
                    pos += len;
                    buf[pos - len..pos].to_vec()
                }
                5 => {
                    pos += 4;
                    buf[pos - 4..pos].to_vec()
                }
                other => panic!("wire type {other}"),
            };
            out.push((field, wire, payload));
        }
        out
    }

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn event_file_parses_back_with_valid_crcs() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::create(dir.path()).unwrap();
        w.scalars(
            7,
            &[
                ("charts/episodic_return", 1.5),
                ("losses/value_loss", -0.25),
            ],
        )
        .unwrap();
        w.scalars(8, &[("charts/SPS", 100.0)]).unwrap();
        w.flush().unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        let mut pos = 0;
        let mut events = Vec::new();
        while pos < bytes.len() {
            let len_bytes = &bytes[pos..pos + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
            let len_crc = u32::from_le_bytes(bytes[pos + 8..pos + 12].try_into().unwrap());
            assert_eq!(len_crc, masked_crc32c(len_bytes));
            let data = &bytes[pos + 12..pos + 12 + len];
            let data_crc =
                u32::from_le_bytes(bytes[pos + 12 + len..pos + 16 + len].try_into().unwrap());
            assert_eq!(data_crc, masked_crc32c(data));
            events.push(fields(data));
            pos += 16 + len;
        }
        assert_eq!(events.len(), 3);
        assert!(events[0]
            .iter()
            .any(|(f, _, p)| *f == 3 && p == b"brain.Event:2"));
        let step = events[1].iter().find(|(f, _, _)| *f == 2).unwrap();
        assert_eq!(u64::from_le_bytes(step.2.clone().try_into().unwrap()), 7);
        let summary = &events[1].iter().find(|(f, _, _)| *f == 5).unwrap().2;
        let values: Vec<(String, f32)> = fields(summary)
            .into_iter()
            .map(|(_, _, v)| {
                let inner = fields(&v);
                let tag = String::from_utf8(inner[0].2.clone()).unwrap();
                let val = f32::from_le_bytes(inner[1].2.clone().try_into().unwrap());
                (tag, val)
            })
            .collect();
        assert_eq!(
            values,
            vec![
                ("charts/episodic_return".into(), 1.5),
                ("losses/value_loss".into(), -0.25)
            ]
        );
    }

    #[test]
    fn a_session_start_is_a_session_log_with_status_start_at_its_step() {
        let record = event(1.0, 385, EventBody::SessionStart);
        let top = fields(&record);
        let step = top.iter().find(|(f, _, _)| *f == 2).unwrap();
        assert_eq!(u64::from_le_bytes(step.2.clone().try_into().unwrap()), 385);
        let (_, wire, log) = top.iter().find(|(f, _, _)| *f == 7).unwrap();
        assert_eq!(*wire, 2);
        let status = fields(log);
        assert_eq!(status.len(), 1);
        assert_eq!(status[0].0, 1);
        assert_eq!(
            u64::from_le_bytes(status[0].2.clone().try_into().unwrap()),
            1
        );
    }
}
