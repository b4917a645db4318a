//! Property-based fuzzing of the episode-log reader: a real episode file (each frame
//! format and chunk compression) with bytes flipped, spans overwritten or the tail cut,
//! read by `summarize`, `read_episode`, the timeline and the GIF export. Each reads the
//! file or returns a typed error; none panics. `PROPTEST_CASES` sets the number of
//! cases; failures are saved under `proptest-regressions/` and replayed first.

use std::path::Path;
use std::sync::OnceLock;

use proptest::prelude::*;

use super::replay::{export_gif, read_episode, timeline};
use super::tests::write_episode;
use super::*;

/// One seed file per frame format and compression, written once.
fn seed_files() -> &'static Vec<Vec<u8>> {
    static FILES: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    FILES.get_or_init(|| {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let mut out = Vec::new();
        for frame_format in [FrameFormat::Raw, FrameFormat::Png] {
            for compression in [
                ChunkCompression::Zstd,
                ChunkCompression::Lz4,
                ChunkCompression::None,
            ] {
                let cfg = McapLogConfig {
                    frame_format,
                    compression,
                    // Several chunks, so a cut or a flip can land between them.
                    flush_every_messages: 3,
                    ..McapLogConfig::default()
                };
                let sub = dir.path().join(format!("{frame_format:?}-{compression:?}"));
                std::fs::create_dir_all(&sub).expect("a seed directory");
                let path = write_episode(&sub, &cfg, 5);
                out.push(std::fs::read(path).expect("read the seed file"));
            }
        }
        out
    })
}

/// What damages a file on disk: flipped bytes, a span overwritten (e.g. with zeros or
/// a length field's 0xff), and a cut tail.
#[derive(Debug, Clone)]
struct Damage {
    flips: Vec<(proptest::sample::Index, u8)>,
    span: Option<(proptest::sample::Index, usize, u8)>,
    cut: Option<proptest::sample::Index>,
}

fn damage() -> impl Strategy<Value = Damage> {
    (
        proptest::collection::vec((any::<proptest::sample::Index>(), 1..=255u8), 0..6),
        proptest::option::of((any::<proptest::sample::Index>(), 1..64usize, any::<u8>())),
        proptest::option::weighted(0.3, any::<proptest::sample::Index>()),
    )
        .prop_map(|(flips, span, cut)| Damage { flips, span, cut })
}

fn apply(seed: &[u8], d: &Damage) -> Vec<u8> {
    let mut bytes = seed.to_vec();
    for (at, xor) in &d.flips {
        bytes[at.index(seed.len())] ^= xor;
    }
    if let Some((at, len, value)) = &d.span {
        let start = at.index(seed.len());
        let end = (start + len).min(bytes.len());
        bytes[start..end].fill(*value);
    }
    if let Some(cut) = &d.cut {
        bytes.truncate(cut.index(seed.len()));
    }
    bytes
}

/// Reads a file every way `askact replay` does; an error says which reader gave it.
fn read_all(path: &Path, out: &Path) -> Result<(), (&'static str, String)> {
    summarize(path).map_err(|e| ("summarize", e.to_string()))?;
    let log = read_episode(path).map_err(|e| ("read", e.to_string()))?;
    let _ = timeline(&log);
    export_gif(&log, &out.join("episode.gif")).map_err(|e| ("gif", e.to_string()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn damaged_episode_logs_read_or_fail_with_a_typed_error(
        which in any::<proptest::sample::Index>(),
        d in damage(),
    ) {
        let seed = which.get(seed_files());
        let dir = tempfile::tempdir().expect("a temporary directory");
        let path = dir.path().join("episode.mcap");
        std::fs::write(&path, apply(seed, &d)).expect("write the damaged file");
        if let Err((reader, e)) = read_all(&path, dir.path()) {
            // A reader's error names the file; the GIF export's says what it lacked.
            prop_assert!(reader == "gif" || e.contains("episode.mcap"), "{reader}: {e}");
        }
    }
}

#[test]
fn every_seed_file_reads_whole() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    for (i, seed) in seed_files().iter().enumerate() {
        let path = dir.path().join(format!("seed-{i}.mcap"));
        std::fs::write(&path, seed).expect("write");
        read_all(&path, dir.path()).expect("an undamaged seed reads");
        let log = read_episode(&path).expect("read");
        assert_eq!((log.frames.len(), log.steps.len()), (5, 5), "seed {i}");
        assert!(log.torn.is_none(), "seed {i}");
    }
}

/// Where the first record with `opcode` starts: the records after the 8 magic bytes are
/// opcode (1), length (8, little-endian), body.
fn first_record(bytes: &[u8], opcode: u8) -> usize {
    let mut at = 8;
    while bytes[at] != opcode {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("8 bytes"));
        at += 9 + usize::try_from(len).expect("a record length");
    }
    at
}

/// The first crash fuzzing found: a chunk header's uncompressed size damaged to a huge
/// value made the chunk reader allocate it (28 PB) and abort the process.
#[test]
fn a_chunk_claiming_a_huge_size_is_refused_not_allocated() {
    let mut bytes = seed_files()[0].clone();
    let at = first_record(&bytes, 0x06);
    // Chunk body: start time (8), end time (8), then the uncompressed size (8).
    bytes[at + 25..at + 33].copy_from_slice(&(1u64 << 54).to_le_bytes());
    let dir = tempfile::tempdir().expect("a temporary directory");
    let path = dir.path().join("episode.mcap");
    std::fs::write(&path, &bytes).expect("write");
    let summary = summarize(&path).expect("the summary section is whole");
    assert!(summary.complete);
    // The first chunk holds the episode record, so nothing before it reads.
    let err = read_episode(&path).expect_err("the first chunk is unreadable");
    assert!(
        err.to_string()
            .contains("chunk (de)compressed length exceeds limit"),
        "{err}"
    );
}

/// The second: a metadata index whose offset plus length overflows made the mcap crate's
/// `read::metadata` panic; the summary now skips an index that points outside the file.
#[test]
fn a_metadata_index_pointing_outside_the_file_is_skipped() {
    let mut bytes = seed_files()[0].clone();
    // Metadata index body: offset (8), length (8), name.
    let at = first_record(&bytes, 0x0d);
    bytes[at + 9..at + 17].copy_from_slice(&(u64::MAX - 4).to_le_bytes());
    let dir = tempfile::tempdir().expect("a temporary directory");
    let path = dir.path().join("episode.mcap");
    std::fs::write(&path, &bytes).expect("write");
    let summary = summarize(&path).expect("the rest of the summary reads");
    assert!(summary.metadata.is_empty(), "{:?}", summary.metadata);
    assert_eq!(
        read_episode(&path)
            .expect("the data section is whole")
            .frames
            .len(),
        5
    );
}

fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut bytes = vec![op];
    bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
    bytes.extend_from_slice(body);
    bytes
}

/// A chunk nested inside a chunk (which the crate's reader would inflate with whatever
/// allocation it claims) is refused by opcode; a private record is skipped; a record cut
/// short ends the chunk with an error.
#[test]
fn a_chunk_holds_only_schemas_channels_and_messages() {
    let header = |data: &[u8]| mcap::records::ChunkHeader {
        message_start_time: 0,
        message_end_time: 0,
        uncompressed_size: data.len() as u64,
        uncompressed_crc: 0,
        compression: String::new(),
        compressed_size: data.len() as u64,
    };
    let mut nested_body = vec![0u8; 16];
    nested_body.extend_from_slice(&(1u64 << 54).to_le_bytes());
    let nested = record(mcap::records::op::CHUNK, &nested_body);
    let err = summary::for_each_chunk_record(&header(&nested), &nested, |_| Ok(()))
        .expect_err("a nested chunk");
    assert!(err.to_string().contains("opcode 0x06"), "{err}");

    let seed = &seed_files()[2]; // raw frames, uncompressed chunks
    let mut whole = Vec::new();
    let mut records = 0;
    for rec in mcap::read::LinearReader::new(seed).expect("a whole file") {
        if let mcap::records::Record::Chunk { header, data } = rec.expect("a record") {
            whole = data.to_vec();
            summary::for_each_chunk_record(&header, &data, |_| {
                records += 1;
                Ok(())
            })
            .expect("a whole chunk reads");
            break;
        }
    }
    assert!(records > 0);
    let mut with_private = record(0x80, b"not for us");
    with_private.extend_from_slice(&whole);
    let mut again = 0;
    summary::for_each_chunk_record(&header(&with_private), &with_private, |_| {
        again += 1;
        Ok(())
    })
    .expect("a private record is skipped");
    assert_eq!(again, records);
    let cut = &whole[..whole.len() - 3];
    let err = summary::for_each_chunk_record(&header(cut), cut, |_| Ok(()))
        .expect_err("a record cut short");
    assert!(matches!(err, mcap::McapError::UnexpectedEoc), "{err}");
}
