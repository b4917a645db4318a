//! A minimal animated-GIF encoder for `askact replay --gif`: RGB frames quantised to a
//! fixed 6×7×6 colour cube (no dithering: a debugging view, not a photo), LZW-packed.

use std::collections::HashMap;

/// Levels per channel of the fixed palette (6 × 7 × 6 = 252 colours).
const LEVELS: [u32; 3] = [6, 7, 6];
const MIN_CODE_SIZE: u8 = 8;
const CLEAR: u16 = 1 << MIN_CODE_SIZE;
const END: u16 = CLEAR + 1;
const MAX_CODES: u16 = 4096;

#[derive(Debug, thiserror::Error)]
pub enum GifEncodeError {
    #[error("GIF frames must be 1..=65535 pixels wide and high, got {width}x{height}")]
    Size { width: u32, height: u32 },
    #[error("frame {index} has {got} bytes, {width}x{height} RGB needs {expected}")]
    FrameBytes {
        index: usize,
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("an animation needs at least one frame")]
    NoFrames,
}

fn palette() -> Vec<u8> {
    let mut table = Vec::with_capacity(256 * 3);
    for r in 0..LEVELS[0] {
        for g in 0..LEVELS[1] {
            for b in 0..LEVELS[2] {
                for (level, n) in [(r, LEVELS[0]), (g, LEVELS[1]), (b, LEVELS[2])] {
                    table.push((level * 255 / (n - 1)) as u8);
                }
            }
        }
    }
    table.resize(256 * 3, 0);
    table
}

fn index_of(rgb: &[u8]) -> u8 {
    let level = |v: u8, n: u32| (u32::from(v) * (n - 1) + 127) / 255;
    let (r, g, b) = (
        level(rgb[0], LEVELS[0]),
        level(rgb[1], LEVELS[1]),
        level(rgb[2], LEVELS[2]),
    );
    (r * LEVELS[1] * LEVELS[2] + g * LEVELS[2] + b) as u8
}

/// Packs codes LSB first, as GIF wants.
#[derive(Default)]
struct BitWriter {
    bytes: Vec<u8>,
    acc: u32,
    bits: u8,
}

impl BitWriter {
    fn put(&mut self, code: u16, size: u8) {
        self.acc |= u32::from(code) << self.bits;
        self.bits += size;
        while self.bits >= 8 {
            self.bytes.push(self.acc as u8);
            self.acc >>= 8;
            self.bits -= 8;
        }
    }

    fn finish(mut self) -> Vec<u8> {
        if self.bits > 0 {
            self.bytes.push(self.acc as u8);
        }
        self.bytes
    }
}

/// LZW as GIF uses it (variable code size from 9 to 12 bits, a clear code when full).
fn lzw(indices: &[u8]) -> Vec<u8> {
    let mut out = BitWriter::default();
    let mut dict: HashMap<(u16, u8), u16> = HashMap::new();
    let mut size = MIN_CODE_SIZE + 1;
    let mut next = END + 1;
    out.put(CLEAR, size);
    let Some((&first, rest)) = indices.split_first() else {
        out.put(END, size);
        return out.finish();
    };
    let mut current = u16::from(first);
    for &k in rest {
        if let Some(&code) = dict.get(&(current, k)) {
            current = code;
            continue;
        }
        out.put(current, size);
        // The decoder adds each entry one code later than we do, hence `>` not `>=`.
        dict.insert((current, k), next);
        next += 1;
        if next > (1 << size) && size < 12 {
            size += 1;
        }
        if next == MAX_CODES {
            out.put(CLEAR, size);
            dict.clear();
            size = MIN_CODE_SIZE + 1;
            next = END + 1;
        }
        current = u16::from(k);
    }
    out.put(current, size);
    // The decoder adds an entry after the last code too, which may widen the end code.
    if next < MAX_CODES && next + 1 > (1 << size) && size < 12 {
        size += 1;
    }
    out.put(END, size);
    out.finish()
}

/// Encodes packed RGB frames (`height * width * 3` bytes each) as a looping animation
/// showing each frame for `delay_cs` hundredths of a second.
pub fn encode_rgb_frames(
    width: u32,
    height: u32,
    frames: &[Vec<u8>],
    delay_cs: u16,
) -> Result<Vec<u8>, GifEncodeError> {
    let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
        return Err(GifEncodeError::Size { width, height });
    };
    if w == 0 || h == 0 {
        return Err(GifEncodeError::Size { width, height });
    }
    if frames.is_empty() {
        return Err(GifEncodeError::NoFrames);
    }
    let expected = width as usize * height as usize * 3;
    let mut out = Vec::new();
    out.extend_from_slice(b"GIF89a");
    out.extend_from_slice(&w.to_le_bytes());
    out.extend_from_slice(&h.to_le_bytes());
    // A global colour table of 2^(7+1) entries, 8 bits of colour resolution.
    out.extend_from_slice(&[0xF7, 0, 0]);
    out.extend_from_slice(&palette());
    // NETSCAPE2.0: loop forever.
    out.extend_from_slice(&[0x21, 0xFF, 0x0B]);
    out.extend_from_slice(b"NETSCAPE2.0");
    out.extend_from_slice(&[0x03, 0x01, 0x00, 0x00, 0x00]);
    for (index, rgb) in frames.iter().enumerate() {
        if rgb.len() != expected {
            return Err(GifEncodeError::FrameBytes {
                index,
                width,
                height,
                expected,
                got: rgb.len(),
            });
        }
        out.extend_from_slice(&[0x21, 0xF9, 0x04, 0x00]);
        out.extend_from_slice(&delay_cs.to_le_bytes());
        out.extend_from_slice(&[0x00, 0x00]);
        out.push(0x2C);
        out.extend_from_slice(&[0, 0, 0, 0]);
        out.extend_from_slice(&w.to_le_bytes());
        out.extend_from_slice(&h.to_le_bytes());
        out.push(0x00);
        out.push(MIN_CODE_SIZE);
        let indices: Vec<u8> = rgb.chunks_exact(3).map(index_of).collect();
        for block in lzw(&indices).chunks(255) {
            out.push(block.len() as u8);
            out.extend_from_slice(block);
        }
        out.push(0x00);
    }
    out.push(0x3B);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A straightforward GIF LZW decoder, to check the encoder against.
    fn unlzw(data: &[u8]) -> Vec<u8> {
        let mut table: Vec<Vec<u8>> = (0..=255u8).map(|b| vec![b]).collect();
        table.push(Vec::new());
        table.push(Vec::new());
        let (mut acc, mut bits, mut pos) = (0u32, 0u8, 0usize);
        let mut size = MIN_CODE_SIZE + 1;
        let mut prev: Option<Vec<u8>> = None;
        let mut out = Vec::new();
        loop {
            while bits < size {
                acc |= u32::from(data[pos]) << bits;
                pos += 1;
                bits += 8;
            }
            let code = (acc & ((1 << size) - 1)) as u16;
            acc >>= size;
            bits -= size;
            if code == CLEAR {
                table.truncate(END as usize + 1);
                size = MIN_CODE_SIZE + 1;
                prev = None;
                continue;
            }
            if code == END {
                return out;
            }
            let entry = match (table.get(code as usize), &prev) {
                (Some(e), _) => e.clone(),
                (None, Some(p)) => {
                    let mut e = p.clone();
                    e.push(p[0]);
                    e
                }
                (None, None) => panic!("code {code} before any string"),
            };
            if let Some(p) = prev {
                if table.len() < MAX_CODES as usize {
                    let mut added = p;
                    added.push(entry[0]);
                    table.push(added);
                    if table.len() == (1 << size) && size < 12 {
                        size += 1;
                    }
                }
            }
            out.extend_from_slice(&entry);
            prev = Some(entry);
        }
    }

    #[test]
    fn lzw_round_trips_short_repetitive_and_noisy_input() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let noisy: Vec<u8> = (0..40_000).map(|_| rng.random_range(0..252)).collect();
        let striped: Vec<u8> = (0..30_000).map(|i| ((i / 7) % 5) as u8).collect();
        for input in [vec![], vec![9], vec![1; 5000], striped, noisy] {
            assert_eq!(unlzw(&lzw(&input)), input);
        }
    }

    #[test]
    fn palette_keeps_primary_colours() {
        let table = palette();
        for rgb in [[0u8, 0, 0], [255, 255, 255], [255, 0, 0], [0, 0, 255]] {
            let i = index_of(&rgb) as usize;
            assert_eq!(&table[i * 3..i * 3 + 3], &rgb);
        }
    }

    #[test]
    fn animation_has_header_frames_and_trailer() {
        let frame = vec![200u8; 4 * 3 * 3];
        let gif = encode_rgb_frames(4, 3, &[frame.clone(), frame], 10).unwrap();
        assert!(gif.starts_with(b"GIF89a"));
        assert_eq!(gif.last(), Some(&0x3B));
        assert_eq!(gif.windows(2).filter(|w| w == &[0x21, 0xF9]).count(), 2);
        assert!(matches!(
            encode_rgb_frames(4, 3, &[vec![0; 5]], 10),
            Err(GifEncodeError::FrameBytes { index: 0, .. })
        ));
        assert!(matches!(
            encode_rgb_frames(4, 3, &[], 10),
            Err(GifEncodeError::NoFrames)
        ));
    }
}
