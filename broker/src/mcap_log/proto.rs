//! The few protobuf pieces the episode log needs, encoded by hand: Foxglove's `RawImage`
//! and `CompressedImage` messages, and the `FileDescriptorSet`s that describe them (the
//! schema data MCAP readers and Foxglove decode the messages with).

/// Wire types of the protobuf encoding.
const VARINT: u32 = 0;
const FIXED64: u32 = 1;
const LEN: u32 = 2;
const FIXED32: u32 = 5;

/// Appends protobuf fields to a buffer.
#[derive(Default)]
pub struct ProtoWriter {
    pub buf: Vec<u8>,
}

impl ProtoWriter {
    pub fn with_capacity(bytes: usize) -> ProtoWriter {
        ProtoWriter {
            buf: Vec::with_capacity(bytes),
        }
    }

    fn varint(&mut self, mut value: u64) {
        while value >= 0x80 {
            self.buf.push((value as u8) | 0x80);
            value >>= 7;
        }
        self.buf.push(value as u8);
    }

    fn key(&mut self, field: u32, wire_type: u32) {
        self.varint(u64::from((field << 3) | wire_type));
    }

    /// proto3 omits default values; so do we, as protoc-generated encoders do.
    pub fn uint(&mut self, field: u32, value: u64) {
        if value != 0 {
            self.key(field, VARINT);
            self.varint(value);
        }
    }

    pub fn int(&mut self, field: u32, value: i64) {
        // Negative int32/int64 are ten-byte varints of the two's complement.
        self.uint(field, value as u64);
    }

    pub fn fixed32(&mut self, field: u32, value: u32) {
        if value != 0 {
            self.key(field, FIXED32);
            self.buf.extend_from_slice(&value.to_le_bytes());
        }
    }

    pub fn bytes(&mut self, field: u32, value: &[u8]) {
        if !value.is_empty() {
            self.key(field, LEN);
            self.varint(value.len() as u64);
            self.buf.extend_from_slice(value);
        }
    }

    pub fn string(&mut self, field: u32, value: &str) {
        self.bytes(field, value.as_bytes());
    }

    /// An embedded message; written even when empty (presence matters for messages).
    pub fn message(&mut self, field: u32, body: &[u8]) {
        self.key(field, LEN);
        self.varint(body.len() as u64);
        self.buf.extend_from_slice(body);
    }
}

/// `google.protobuf.Timestamp` from nanoseconds.
fn timestamp(log_time_ns: u64) -> Vec<u8> {
    let mut t = ProtoWriter::default();
    t.int(1, (log_time_ns / 1_000_000_000) as i64);
    t.int(2, (log_time_ns % 1_000_000_000) as i64);
    t.buf
}

/// `foxglove.RawImage` of a packed RGB frame (`encoding = "rgb8"`).
pub fn raw_image(log_time_ns: u64, frame_id: &str, width: u32, height: u32, rgb: &[u8]) -> Vec<u8> {
    // One allocation of the frame's size plus a small header; the frame is copied once here.
    let mut m = ProtoWriter::with_capacity(rgb.len() + 64);
    m.message(1, &timestamp(log_time_ns));
    m.fixed32(2, width);
    m.fixed32(3, height);
    m.string(4, "rgb8");
    m.fixed32(5, width * 3);
    m.bytes(6, rgb);
    m.string(7, frame_id);
    m.buf
}

/// `foxglove.CompressedImage` (`format` is "png" or "jpeg").
pub fn compressed_image(log_time_ns: u64, frame_id: &str, format: &str, data: &[u8]) -> Vec<u8> {
    let mut m = ProtoWriter::with_capacity(data.len() + 64);
    m.message(1, &timestamp(log_time_ns));
    m.bytes(2, data);
    m.string(3, format);
    m.string(4, frame_id);
    m.buf
}

/// `google.protobuf.FieldDescriptorProto.Type` values used here.
#[derive(Clone, Copy)]
enum FieldType {
    Int64 = 3,
    Int32 = 5,
    Fixed32 = 7,
    String = 9,
    Message = 11,
    Bytes = 12,
}

struct Field {
    name: &'static str,
    json_name: &'static str,
    number: u32,
    kind: FieldType,
    type_name: Option<&'static str>,
}

const fn field(name: &'static str, json_name: &'static str, number: u32, kind: FieldType) -> Field {
    Field {
        name,
        json_name,
        number,
        kind,
        type_name: None,
    }
}

const TIMESTAMP_FIELD: Field = Field {
    name: "timestamp",
    json_name: "timestamp",
    number: 1,
    kind: FieldType::Message,
    type_name: Some(".google.protobuf.Timestamp"),
};

fn field_descriptor(f: &Field) -> Vec<u8> {
    const LABEL_OPTIONAL: u64 = 1;
    let mut d = ProtoWriter::default();
    d.string(1, f.name);
    d.uint(3, u64::from(f.number));
    d.uint(4, LABEL_OPTIONAL);
    d.uint(5, f.kind as u64);
    if let Some(type_name) = f.type_name {
        d.string(6, type_name);
    }
    d.string(10, f.json_name);
    d.buf
}

/// A `FileDescriptorProto` holding one message type.
fn file_descriptor(
    file_name: &str,
    package: &str,
    dependencies: &[&str],
    message: &str,
    fields: &[Field],
) -> Vec<u8> {
    let mut descriptor = ProtoWriter::default();
    descriptor.string(1, message);
    for f in fields {
        descriptor.message(2, &field_descriptor(f));
    }
    let mut file = ProtoWriter::default();
    file.string(1, file_name);
    file.string(2, package);
    for dependency in dependencies {
        file.string(3, dependency);
    }
    file.message(4, &descriptor.buf);
    file.string(12, "proto3");
    file.buf
}

fn timestamp_file() -> Vec<u8> {
    file_descriptor(
        "google/protobuf/timestamp.proto",
        "google.protobuf",
        &[],
        "Timestamp",
        &[
            field("seconds", "seconds", 1, FieldType::Int64),
            field("nanos", "nanos", 2, FieldType::Int32),
        ],
    )
}

fn descriptor_set(files: &[Vec<u8>]) -> Vec<u8> {
    let mut set = ProtoWriter::default();
    for file in files {
        set.message(1, file);
    }
    set.buf
}

/// Schema data of `foxglove.RawImage`: a `FileDescriptorSet` of Foxglove's
/// `foxglove/RawImage.proto` and its dependency `google/protobuf/timestamp.proto`.
pub fn raw_image_descriptor_set() -> Vec<u8> {
    let image = file_descriptor(
        "foxglove/RawImage.proto",
        "foxglove",
        &["google/protobuf/timestamp.proto"],
        "RawImage",
        &[
            TIMESTAMP_FIELD,
            field("frame_id", "frameId", 7, FieldType::String),
            field("width", "width", 2, FieldType::Fixed32),
            field("height", "height", 3, FieldType::Fixed32),
            field("encoding", "encoding", 4, FieldType::String),
            field("step", "step", 5, FieldType::Fixed32),
            field("data", "data", 6, FieldType::Bytes),
        ],
    );
    descriptor_set(&[timestamp_file(), image])
}

/// Schema data of `foxglove.CompressedImage` (see [`raw_image_descriptor_set`]).
pub fn compressed_image_descriptor_set() -> Vec<u8> {
    let image = file_descriptor(
        "foxglove/CompressedImage.proto",
        "foxglove",
        &["google/protobuf/timestamp.proto"],
        "CompressedImage",
        &[
            TIMESTAMP_FIELD,
            field("frame_id", "frameId", 4, FieldType::String),
            field("data", "data", 2, FieldType::Bytes),
            field("format", "format", 3, FieldType::String),
        ],
    );
    descriptor_set(&[timestamp_file(), image])
}

/// A decoded protobuf field: number and value (varint, fixed, or length-delimited bytes).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ProtoValue<'a> {
    Varint(u64),
    Fixed64(u64),
    Fixed32(u32),
    Bytes(&'a [u8]),
}

/// Splits one protobuf message into its fields; `None` if it is malformed. Used by the
/// replay tools to read frames back, and by tests.
pub fn decode_fields(mut buf: &[u8]) -> Option<Vec<(u32, ProtoValue<'_>)>> {
    fn varint(buf: &mut &[u8]) -> Option<u64> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let (&byte, rest) = buf.split_first()?;
            *buf = rest;
            value |= u64::from(byte & 0x7f) << shift;
            if byte < 0x80 {
                return Some(value);
            }
        }
        None
    }
    let mut fields = Vec::new();
    while !buf.is_empty() {
        let key = varint(&mut buf)?;
        let number = u32::try_from(key >> 3).ok()?;
        let value = match (key & 7) as u32 {
            VARINT => ProtoValue::Varint(varint(&mut buf)?),
            FIXED64 => {
                let (bytes, rest) = buf.split_at_checked(8)?;
                buf = rest;
                ProtoValue::Fixed64(u64::from_le_bytes(bytes.try_into().ok()?))
            }
            LEN => {
                let len = usize::try_from(varint(&mut buf)?).ok()?;
                let (bytes, rest) = buf.split_at_checked(len)?;
                buf = rest;
                ProtoValue::Bytes(bytes)
            }
            FIXED32 => {
                let (bytes, rest) = buf.split_at_checked(4)?;
                buf = rest;
                ProtoValue::Fixed32(u32::from_le_bytes(bytes.try_into().ok()?))
            }
            _ => return None,
        };
        fields.push((number, value));
    }
    Some(fields)
}

/// A decoded `foxglove.RawImage`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawImageView<'a> {
    pub log_time_ns: u64,
    pub frame_id: &'a str,
    pub width: u32,
    pub height: u32,
    pub encoding: &'a str,
    pub step: u32,
    pub data: &'a [u8],
}

/// Decodes a `foxglove.RawImage` message.
pub fn decode_raw_image(buf: &[u8]) -> Option<RawImageView<'_>> {
    let mut view = RawImageView {
        log_time_ns: 0,
        frame_id: "",
        width: 0,
        height: 0,
        encoding: "",
        step: 0,
        data: &[],
    };
    for (number, value) in decode_fields(buf)? {
        match (number, value) {
            (1, ProtoValue::Bytes(t)) => {
                for (n, v) in decode_fields(t)? {
                    match (n, v) {
                        (1, ProtoValue::Varint(s)) => view.log_time_ns += s * 1_000_000_000,
                        (2, ProtoValue::Varint(ns)) => view.log_time_ns += ns,
                        _ => {}
                    }
                }
            }
            (2, ProtoValue::Fixed32(w)) => view.width = w,
            (3, ProtoValue::Fixed32(h)) => view.height = h,
            (4, ProtoValue::Bytes(s)) => view.encoding = std::str::from_utf8(s).ok()?,
            (5, ProtoValue::Fixed32(s)) => view.step = s,
            (6, ProtoValue::Bytes(d)) => view.data = d,
            (7, ProtoValue::Bytes(s)) => view.frame_id = std::str::from_utf8(s).ok()?,
            _ => {}
        }
    }
    Some(view)
}

/// The fields of a `foxglove.CompressedImage` that replay needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompressedImageView<'a> {
    pub log_time_ns: u64,
    pub frame_id: &'a str,
    pub format: &'a str,
    pub data: &'a [u8],
}

pub fn decode_compressed_image(buf: &[u8]) -> Option<CompressedImageView<'_>> {
    let mut view = CompressedImageView {
        log_time_ns: 0,
        frame_id: "",
        format: "",
        data: &[],
    };
    for (number, value) in decode_fields(buf)? {
        match (number, value) {
            (1, ProtoValue::Bytes(t)) => {
                for (n, v) in decode_fields(t)? {
                    match (n, v) {
                        (1, ProtoValue::Varint(s)) => view.log_time_ns += s * 1_000_000_000,
                        (2, ProtoValue::Varint(ns)) => view.log_time_ns += ns,
                        _ => {}
                    }
                }
            }
            (2, ProtoValue::Bytes(d)) => view.data = d,
            (3, ProtoValue::Bytes(s)) => view.format = std::str::from_utf8(s).ok()?,
            (4, ProtoValue::Bytes(s)) => view.frame_id = std::str::from_utf8(s).ok()?,
            _ => {}
        }
    }
    Some(view)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bytes_of<'a>(fields: &[(u32, ProtoValue<'a>)], number: u32) -> Vec<&'a [u8]> {
        fields
            .iter()
            .filter_map(|(n, v)| match v {
                ProtoValue::Bytes(b) if *n == number => Some(*b),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn varints_match_the_protobuf_spec() {
        let mut w = ProtoWriter::default();
        w.uint(1, 150);
        // The example from the protobuf encoding guide: field 1 = 150 is 08 96 01.
        assert_eq!(w.buf, [0x08, 0x96, 0x01]);
        let mut w = ProtoWriter::default();
        w.int(2, -1);
        assert_eq!(w.buf.len(), 11);
        assert_eq!(
            decode_fields(&w.buf).unwrap(),
            [(2, ProtoValue::Varint(u64::MAX))]
        );
    }

    #[test]
    fn raw_image_round_trips() {
        let rgb: Vec<u8> = (0..2 * 3 * 3).map(|i| i as u8).collect();
        let msg = raw_image(3_000_000_123, "camera", 3, 2, &rgb);
        let view = decode_raw_image(&msg).unwrap();
        assert_eq!(
            view,
            RawImageView {
                log_time_ns: 3_000_000_123,
                frame_id: "camera",
                width: 3,
                height: 2,
                encoding: "rgb8",
                step: 9,
                data: &rgb,
            }
        );
    }

    #[test]
    fn descriptor_set_describes_raw_image() {
        let set = raw_image_descriptor_set();
        let files = decode_fields(&set).unwrap();
        let files: Vec<_> = bytes_of(&files, 1);
        assert_eq!(files.len(), 2);
        let image = decode_fields(files[1]).unwrap();
        assert_eq!(bytes_of(&image, 1), [b"foxglove/RawImage.proto".as_slice()]);
        assert_eq!(bytes_of(&image, 2), [b"foxglove".as_slice()]);
        assert_eq!(
            bytes_of(&image, 3),
            [b"google/protobuf/timestamp.proto".as_slice()]
        );
        assert_eq!(bytes_of(&image, 12), [b"proto3".as_slice()]);
        let message = decode_fields(bytes_of(&image, 4)[0]).unwrap();
        assert_eq!(bytes_of(&message, 1), [b"RawImage".as_slice()]);
        let fields: Vec<(String, u64, u64)> = bytes_of(&message, 2)
            .into_iter()
            .map(|f| {
                let f = decode_fields(f).unwrap();
                let name = String::from_utf8(bytes_of(&f, 1)[0].to_vec()).unwrap();
                let varint = |n: u32| {
                    f.iter()
                        .find_map(|(k, v)| match v {
                            ProtoValue::Varint(x) if *k == n => Some(*x),
                            _ => None,
                        })
                        .unwrap()
                };
                (name, varint(3), varint(5))
            })
            .collect();
        let expected = [
            ("timestamp", 1, 11),
            ("frame_id", 7, 9),
            ("width", 2, 7),
            ("height", 3, 7),
            ("encoding", 4, 9),
            ("step", 5, 7),
            ("data", 6, 12),
        ];
        assert_eq!(fields.len(), expected.len());
        for ((name, number, kind), (en, enumber, ekind)) in fields.iter().zip(expected) {
            assert_eq!((name.as_str(), *number, *kind), (en, enumber, ekind));
        }
        let timestamp = decode_fields(files[0]).unwrap();
        assert_eq!(
            bytes_of(&timestamp, 1),
            [b"google/protobuf/timestamp.proto".as_slice()]
        );
    }

    #[test]
    fn truncated_messages_do_not_decode() {
        let msg = raw_image(1, "camera", 3, 2, &[7; 18]);
        assert!(decode_raw_image(&msg[..msg.len() - 1]).is_none());
        assert!(decode_fields(&[0x80]).is_none());
    }
}
