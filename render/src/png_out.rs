//! Writes RGB frames as PNG files, for people to look at.

use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum WritePngError {
    #[error("frame has {got} bytes, expected {expected} for {width}x{height} RGB")]
    FrameSize {
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("creating {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("encoding {path}: {source}")]
    Encode {
        path: String,
        source: png::EncodingError,
    },
}

/// Writes `rgb` (H·W·3, top row first) to `path`.
pub fn write_rgb_png(
    path: &Path,
    width: u32,
    height: u32,
    rgb: &[u8],
) -> Result<(), WritePngError> {
    let expected = width as usize * height as usize * 3;
    if rgb.len() != expected {
        return Err(WritePngError::FrameSize {
            width,
            height,
            expected,
            got: rgb.len(),
        });
    }
    let shown = path.display().to_string();
    let file = std::fs::File::create(path).map_err(|source| WritePngError::Create {
        path: shown.clone(),
        source,
    })?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let encode = |source| WritePngError::Encode {
        path: shown.clone(),
        source,
    };
    let mut writer = encoder.write_header().map_err(encode)?;
    writer.write_image_data(rgb).map_err(encode)?;
    writer.finish().map_err(encode)
}
