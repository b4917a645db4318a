//! A minimal PNG encoder for 8-bit RGB frames (zlib via flate2, "Sub" row filter), enough
//! for `foxglove.CompressedImage` frames without another image dependency.

use std::io::Write;

use flate2::write::ZlibEncoder;

const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
/// PNG row filter type 1: each byte minus the byte one pixel to its left.
const FILTER_SUB: u8 = 1;

#[derive(Debug, thiserror::Error)]
pub enum PngEncodeError {
    #[error("frame of {width}x{height} RGB needs {expected} bytes, got {got}")]
    WrongSize {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("frame of {width}x{height} is empty")]
    Empty { width: u32, height: u32 },
    #[error("zlib compression failed: {0}")]
    Deflate(std::io::Error),
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let mut crc = crc32fast::Hasher::new();
    crc.update(kind);
    crc.update(data);
    out.extend_from_slice(&crc.finalize().to_be_bytes());
}

/// Encodes packed RGB rows (`height * width * 3` bytes) as a PNG.
pub fn encode_rgb(
    width: u32,
    height: u32,
    rgb: &[u8],
    level: u32,
) -> Result<Vec<u8>, PngEncodeError> {
    if width == 0 || height == 0 {
        return Err(PngEncodeError::Empty { width, height });
    }
    let row_bytes = width as usize * 3;
    let expected = row_bytes * height as usize;
    if rgb.len() != expected {
        return Err(PngEncodeError::WrongSize {
            width,
            height,
            expected,
            got: rgb.len(),
        });
    }
    let mut ihdr = Vec::with_capacity(13);
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    // Bit depth 8, colour type 2 (RGB), deflate, adaptive filtering, no interlace.
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);

    let mut zlib = ZlibEncoder::new(
        Vec::with_capacity(expected / 2),
        flate2::Compression::new(level.min(9)),
    );
    let mut filtered = vec![0u8; row_bytes + 1];
    filtered[0] = FILTER_SUB;
    for row in rgb.chunks_exact(row_bytes) {
        filtered[1..4].copy_from_slice(&row[..3]);
        for i in 3..row_bytes {
            filtered[1 + i] = row[i].wrapping_sub(row[i - 3]);
        }
        zlib.write_all(&filtered).map_err(PngEncodeError::Deflate)?;
    }
    let idat = zlib.finish().map_err(PngEncodeError::Deflate)?;

    let mut out = Vec::with_capacity(idat.len() + 64);
    out.extend_from_slice(&SIGNATURE);
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &idat);
    chunk(&mut out, b"IEND", &[]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    /// Reads back what [`encode_rgb`] writes (one IDAT, Sub filter), checking every CRC.
    fn decode(png: &[u8]) -> (u32, u32, Vec<u8>) {
        assert_eq!(&png[..8], &SIGNATURE);
        let mut at = 8;
        let (mut width, mut height, mut idat) = (0, 0, Vec::new());
        while at < png.len() {
            let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
            let kind = &png[at + 4..at + 8];
            let data = &png[at + 8..at + 8 + len];
            let crc = u32::from_be_bytes(png[at + 8 + len..at + 12 + len].try_into().unwrap());
            let mut hasher = crc32fast::Hasher::new();
            hasher.update(kind);
            hasher.update(data);
            assert_eq!(hasher.finalize(), crc);
            match kind {
                b"IHDR" => {
                    width = u32::from_be_bytes(data[..4].try_into().unwrap());
                    height = u32::from_be_bytes(data[4..8].try_into().unwrap());
                    assert_eq!(&data[8..], &[8, 2, 0, 0, 0]);
                }
                b"IDAT" => idat.extend_from_slice(data),
                _ => {}
            }
            at += 12 + len;
        }
        let mut raw = Vec::new();
        flate2::read::ZlibDecoder::new(&idat[..])
            .read_to_end(&mut raw)
            .unwrap();
        let row_bytes = width as usize * 3;
        let mut rgb = Vec::new();
        for row in raw.chunks_exact(row_bytes + 1) {
            assert_eq!(row[0], FILTER_SUB);
            let start = rgb.len();
            for i in 0..row_bytes {
                let left = if i >= 3 { rgb[start + i - 3] } else { 0 };
                rgb.push(row[1 + i].wrapping_add(left));
            }
        }
        (width, height, rgb)
    }

    #[test]
    fn png_round_trips() {
        let (w, h) = (5u32, 4u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 37 % 251) as u8).collect();
        let png = encode_rgb(w, h, &rgb, 6).unwrap();
        assert_eq!(decode(&png), (w, h, rgb));
    }

    #[test]
    fn wrong_sizes_are_errors() {
        assert!(matches!(
            encode_rgb(2, 2, &[0; 11], 1),
            Err(PngEncodeError::WrongSize { expected: 12, .. })
        ));
        assert!(matches!(
            encode_rgb(0, 2, &[], 1),
            Err(PngEncodeError::Empty { .. })
        ));
    }
}
