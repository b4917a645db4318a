//! The Qwen2 token ids an actor puts on the wire (instruction at episode start, the
//! user's answer on the step that carries it), so the learner need not tokenize.
//!
//! The ids are the encoding of the full text with no special tokens added, even when
//! the text field itself was cut at [`shm_schema::MAX_TEXT_BYTES`]. When the ids do not
//! fit their field, the field holds the first ones and the obs carries
//! `obs_flags::INSTRUCTION_TOKENS_TRUNCATED` / `ANSWER_TOKENS_TRUNCATED` (and
//! `TEXT_TRUNCATED`).

use std::path::{Path, PathBuf};

pub use shm_schema::vocab::TokenizerLoadError;

#[derive(Debug, thiserror::Error)]
#[error("the tokenizer failed on {text:?}: {reason}")]
pub struct TokenizeError {
    pub text: String,
    pub reason: String,
}

/// A Hugging Face `tokenizer.json` (the same file the learner loads).
pub struct WireTokenizer {
    inner: tokenizers::Tokenizer,
    path: PathBuf,
}

impl std::fmt::Debug for WireTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WireTokenizer")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl WireTokenizer {
    /// Loads the first existing file of [`shm_schema::vocab::candidates`].
    pub fn load(configured: Option<&Path>) -> Result<WireTokenizer, TokenizerLoadError> {
        let path = shm_schema::vocab::find(configured)?;
        let inner =
            tokenizers::Tokenizer::from_file(&path).map_err(|e| TokenizerLoadError::Invalid {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        Ok(WireTokenizer { inner, path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Token ids of `text`, no special tokens added.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>, TokenizeError> {
        self.inner
            .encode(text, false)
            .map(|enc| enc.get_ids().to_vec())
            .map_err(|e| TokenizeError {
                text: text.to_string(),
                reason: e.to_string(),
            })
    }

    pub fn decode(&self, ids: &[u32]) -> Result<String, TokenizeError> {
        self.inner.decode(ids, false).map_err(|e| TokenizeError {
            text: format!("{ids:?}"),
            reason: e.to_string(),
        })
    }

    /// Writes the ids of `text` into a fixed token field; returns true if they did not
    /// all fit (the field then holds the first ones) or the text could not be encoded
    /// (the field is then empty; logged here).
    pub fn fill<const N: usize>(&self, buf: &mut [u32; N], len: &mut u32, text: &str) -> bool {
        match self.encode(text) {
            Ok(ids) => shm_schema::write_tokens(buf, len, &ids),
            Err(err) => {
                tracing::warn!(%err, "sending the text without token ids");
                *len = 0;
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn qwen() -> WireTokenizer {
        WireTokenizer::load(None)
            .expect("run `scripts/setup` to create assets/qwen2/tokenizer.json")
    }

    #[test]
    fn encodes_as_the_learner_does() {
        // The paper's appendix: "pick red bowl" is [29245, 2518, 19212] in Qwen-2.
        assert_eq!(
            qwen().encode("pick red bowl").unwrap(),
            vec![29245, 2518, 19212]
        );
    }

    #[test]
    fn fill_flags_ids_that_do_not_fit() {
        let tok = qwen();
        let text = "Put the small red cup from the kitchen counter into the sink, please.";
        let full = tok.encode(text).unwrap();
        assert!(full.len() > 4);
        let mut buf = [0u32; 4];
        let mut len = 0;
        assert!(tok.fill(&mut buf, &mut len, text));
        assert_eq!(&buf[..len as usize], &full[..4]);
        let mut big = [0u32; 64];
        assert!(!tok.fill(&mut big, &mut len, text));
        assert_eq!(tok.decode(&big[..len as usize]).unwrap(), text);
    }

    #[test]
    fn missing_file_names_the_file_and_setup() {
        let err = WireTokenizer::load(Some(Path::new("/nonexistent/tok.json"))).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("/nonexistent/tok.json"), "{msg}");
        assert!(msg.contains("make setup"), "{msg}");
    }

    #[test]
    fn unreadable_file_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokenizer.json");
        std::fs::write(&path, b"{ not json").unwrap();
        let err = WireTokenizer::load(Some(&path)).unwrap_err();
        assert!(matches!(err, TokenizerLoadError::Invalid { .. }), "{err}");
        assert!(err.to_string().contains("tokenizer.json"));
    }
}
