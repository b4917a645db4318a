//! safetensors ↔ tensors: reading (f32/f16/bf16, any Hugging Face file) and writing
//! f32, with every check done before any variable is touched, so a wrong or
//! truncated file names what is wrong and never reaches libtorch.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};
use tch::{Kind, Tensor};

#[derive(Debug, thiserror::Error)]
pub enum LoadWeightsError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not a valid safetensors file (truncated or corrupt?): {reason}")]
    Format { path: PathBuf, reason: String },
    #[error("{path}: tensor {name} is missing")]
    Missing { path: PathBuf, name: String },
    #[error("{path}: tensor {name} has shape {found:?}, the model expects {expected:?}")]
    Shape {
        path: PathBuf,
        name: String,
        expected: Vec<i64>,
        found: Vec<i64>,
    },
    #[error("{path}: tensor {name} has dtype {dtype}, only F32, F16, BF16 and I64 load")]
    Dtype {
        path: PathBuf,
        name: String,
        dtype: String,
    },
    #[error("{path}: tensor {name} is not part of this model (a checkpoint of another config?)")]
    Unexpected { path: PathBuf, name: String },
    #[error("{path}: metadata: {reason}")]
    Metadata { path: PathBuf, reason: String },
    #[error("{path}: copying {name}: {reason}")]
    Copy {
        path: PathBuf,
        name: String,
        reason: String,
    },
}

/// A whole safetensors file held in memory.
#[derive(Debug)]
pub struct WeightFile {
    pub path: PathBuf,
    bytes: Vec<u8>,
}

impl WeightFile {
    pub fn read(path: &Path) -> Result<Self, LoadWeightsError> {
        let bytes = std::fs::read(path).map_err(|source| LoadWeightsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        // Validate the header and every offset now: a truncated file fails here.
        SafeTensors::deserialize(&bytes).map_err(|e| LoadWeightsError::Format {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    fn parsed(&self) -> Result<SafeTensors<'_>, LoadWeightsError> {
        SafeTensors::deserialize(&self.bytes).map_err(|e| LoadWeightsError::Format {
            path: self.path.clone(),
            reason: e.to_string(),
        })
    }

    pub fn metadata(&self) -> Result<HashMap<String, String>, LoadWeightsError> {
        let (_, meta) =
            SafeTensors::read_metadata(&self.bytes).map_err(|e| LoadWeightsError::Format {
                path: self.path.clone(),
                reason: e.to_string(),
            })?;
        Ok(meta.metadata().clone().unwrap_or_default())
    }

    pub fn names(&self) -> Result<Vec<String>, LoadWeightsError> {
        Ok(self
            .parsed()?
            .names()
            .into_iter()
            .map(str::to_owned)
            .collect())
    }

    /// The tensor on the CPU after checking its shape: floats as f32, I64 as is.
    pub fn tensor(&self, name: &str, expected: &[i64]) -> Result<Tensor, LoadWeightsError> {
        let st = self.parsed()?;
        let view = st.tensor(name).map_err(|_| LoadWeightsError::Missing {
            path: self.path.clone(),
            name: name.to_owned(),
        })?;
        let found: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
        if found != expected {
            return Err(LoadWeightsError::Shape {
                path: self.path.clone(),
                name: name.to_owned(),
                expected: expected.to_vec(),
                found,
            });
        }
        let kind = match view.dtype() {
            Dtype::F32 => Kind::Float,
            Dtype::F16 => Kind::Half,
            Dtype::BF16 => Kind::BFloat16,
            Dtype::I64 => Kind::Int64,
            other => {
                return Err(LoadWeightsError::Dtype {
                    path: self.path.clone(),
                    name: name.to_owned(),
                    dtype: format!("{other:?}"),
                })
            }
        };
        let t = Tensor::f_from_data_size(view.data(), &found, kind).map_err(|e| {
            LoadWeightsError::Copy {
                path: self.path.clone(),
                name: name.to_owned(),
                reason: e.to_string(),
            }
        })?;
        Ok(if kind == Kind::Int64 {
            t
        } else {
            t.to_kind(Kind::Float)
        })
    }
}

/// How file names relate to model variables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExtraTensors {
    /// Our own checkpoints: a tensor the model lacks means another config.
    Refuse,
    /// Hugging Face files carry parts we do not build (e.g. a tied `lm_head`).
    Ignore,
}

/// Copies `file_prefix + name` into each of `vars`, all shapes checked first.
pub fn load_into(
    file: &WeightFile,
    vars: &BTreeMap<String, Tensor>,
    file_prefix: &str,
    extra: ExtraTensors,
) -> Result<(), LoadWeightsError> {
    let mut staged = Vec::with_capacity(vars.len());
    for (name, var) in vars {
        let key = format!("{file_prefix}{name}");
        staged.push((name, var, file.tensor(&key, &var.size())?));
    }
    if extra == ExtraTensors::Refuse {
        for key in file.names()? {
            if let Some(name) = key.strip_prefix(file_prefix) {
                if !vars.contains_key(name) {
                    return Err(LoadWeightsError::Unexpected {
                        path: file.path.clone(),
                        name: key,
                    });
                }
            }
        }
    }
    let _guard = tch::no_grad_guard();
    for (name, var, src) in staged {
        let mut dst = var.shallow_clone();
        dst.f_copy_(&src.to_device(var.device()))
            .map_err(|e| LoadWeightsError::Copy {
                path: file.path.clone(),
                name: name.clone(),
                reason: e.to_string(),
            })?;
    }
    Ok(())
}

/// Sorted variables of a var store.
pub fn sorted_vars(vs: &tch::nn::VarStore) -> BTreeMap<String, Tensor> {
    vs.variables().into_iter().collect()
}

/// Loads Hugging Face weights into a var store whose paths mirror the file's keys
/// (tensors the model does not build are ignored).
pub fn load_hf(vs: &tch::nn::VarStore, path: &Path) -> Result<(), LoadWeightsError> {
    let file = WeightFile::read(path)?;
    load_into(&file, &sorted_vars(vs), "", ExtraTensors::Ignore)
}

#[derive(Debug, thiserror::Error)]
pub enum SaveWeightsError {
    #[error("cannot convert tensor {name}: {reason}")]
    Convert { name: String, reason: String },
    #[error("cannot write {path}: {reason}")]
    Write { path: PathBuf, reason: String },
}

/// f32 little-endian bytes and shape of a tensor.
pub fn f32_bytes(name: &str, t: &Tensor) -> Result<(Vec<usize>, Vec<u8>), SaveWeightsError> {
    let view = F32View::new(name, t)?;
    Ok((view.shape.clone(), view.bytes()))
}

/// A tensor that becomes f32 little-endian bytes only when the writer reaches it, so a
/// checkpoint (model, Adam's moments, the reference policy: ~118 MB on rung 2) is written one
/// tensor at a time instead of being built whole in memory first.
pub struct F32View {
    tensor: Tensor,
    shape: Vec<usize>,
    numel: usize,
}

impl F32View {
    /// Checks what can fail (device, kind, layout) now, so that [`Self::bytes`] cannot.
    /// A CPU f32 contiguous tensor is not copied here: the view shares its storage.
    pub fn new(name: &str, t: &Tensor) -> Result<Self, SaveWeightsError> {
        let convert = |e: tch::TchError| SaveWeightsError::Convert {
            name: name.to_owned(),
            reason: e.to_string(),
        };
        let tensor = t
            .detach()
            .f_to_device(tch::Device::Cpu)
            .and_then(|t| t.f_to_kind(Kind::Float))
            .and_then(|t| t.f_contiguous())
            .map_err(convert)?;
        let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let numel = shape.iter().product();
        Ok(Self {
            tensor,
            shape,
            numel,
        })
    }

    fn bytes(&self) -> Vec<u8> {
        let mut bytes = vec![0u8; self.numel * 4];
        // Cannot fail: `new` made a contiguous CPU f32 tensor of `numel` elements, and `bytes`
        // holds exactly that many.
        self.tensor.copy_data_u8(&mut bytes, self.numel);
        if cfg!(target_endian = "big") {
            bytes.chunks_exact_mut(4).for_each(<[u8]>::reverse);
        }
        bytes
    }
}

impl safetensors::View for F32View {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Owned(self.bytes())
    }
    fn data_len(&self) -> usize {
        self.numel * 4
    }
}

/// Writes named f32 tensors plus string metadata; the file appears atomically (written
/// beside, then renamed) so a crash never leaves a half checkpoint. A non-zero `spread`
/// spreads the write over that time (16 pieces, a pause before each), so that a test can
/// kill the process in the middle of a write.
pub fn save_f32_spread(
    path: &Path,
    tensors: Vec<(String, F32View)>,
    metadata: HashMap<String, String>,
    spread: std::time::Duration,
) -> Result<(), SaveWeightsError> {
    let write_err = |reason: String| SaveWeightsError::Write {
        path: path.to_path_buf(),
        reason,
    };
    let tmp = path.with_extension("safetensors.tmp");
    let written = write_tmp(&tmp, tensors, metadata, spread).map_err(write_err);
    if written.is_err() {
        // A full disk: give back what the partial file took; the last whole file stays.
        let _ = std::fs::remove_file(&tmp);
    }
    written?;
    std::fs::rename(&tmp, path).map_err(|e| write_err(e.to_string()))?;
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        // The rename itself is durable once the directory is synced.
        if let Err(e) = std::fs::File::open(parent).and_then(|d| d.sync_all()) {
            tracing::debug!(dir = %parent.display(), "cannot sync the directory: {e}");
        }
    }
    Ok(())
}

/// Writes and syncs the temporary file, so a crash leaves the old file or the whole new one.
fn write_tmp(
    tmp: &Path,
    views: Vec<(String, F32View)>,
    metadata: HashMap<String, String>,
    spread: std::time::Duration,
) -> Result<(), String> {
    if spread.is_zero() {
        // Header first, then each tensor's bytes as it is reached: one tensor in memory.
        safetensors::serialize_to_file(views, Some(metadata), tmp).map_err(|e| e.to_string())?;
    } else {
        let bytes = safetensors::serialize(views, Some(metadata)).map_err(|e| e.to_string())?;
        write_spread(tmp, &bytes, spread).map_err(|e| e.to_string())?;
    }
    std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .map_err(|e| e.to_string())
}

fn write_spread(path: &Path, bytes: &[u8], spread: std::time::Duration) -> std::io::Result<()> {
    use std::io::Write;
    const PIECES: u32 = 16;
    let mut file = std::fs::File::create(path)?;
    for piece in bytes.chunks(bytes.len().div_ceil(PIECES as usize).max(1)) {
        std::thread::sleep(spread / PIECES);
        file.write_all(piece)?;
        file.flush()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A transposed (non-contiguous) tensor and an f64 one are written as their f32 values
    /// in row-major order, tensor by tensor, and read back equal, with the metadata.
    #[test]
    fn tensors_written_lazily_read_back_equal() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let transposed = Tensor::arange(6, (Kind::Float, tch::Device::Cpu))
            .view([2, 3])
            .transpose(0, 1);
        assert!(!transposed.is_contiguous());
        let double = Tensor::from_slice(&[0.5f64, -1.25, 3.0]);
        let tensors = vec![
            ("a".to_owned(), F32View::new("a", &transposed).unwrap()),
            ("b".to_owned(), F32View::new("b", &double).unwrap()),
        ];
        let meta = HashMap::from([("k".to_owned(), "v".to_owned())]);
        save_f32_spread(&path, tensors, meta, std::time::Duration::ZERO).unwrap();

        let file = WeightFile::read(&path).unwrap();
        assert_eq!(file.metadata().unwrap()["k"], "v");
        let a = Vec::<f32>::try_from(file.tensor("a", &[3, 2]).unwrap().flatten(0, -1)).unwrap();
        assert_eq!(a, [0.0, 3.0, 1.0, 4.0, 2.0, 5.0]);
        let b = Vec::<f32>::try_from(file.tensor("b", &[3]).unwrap()).unwrap();
        assert_eq!(b, [0.5, -1.25, 3.0]);
        assert!(!path.with_extension("safetensors.tmp").exists());
    }
}
