//! The Qwen2 tokenizer (a Hugging Face `tokenizer.json`), shared by the policy, the
//! action trie and `askact tokenize`.

use std::path::{Path, PathBuf};

/// Where `scripts/setup` writes the converted Qwen2 tokenizer, relative to the repo
/// (one search order for the actors' wire ids and the learner).
pub use shm_schema::vocab::DEFAULT_TOKENIZER_RELATIVE;

/// Qwen2's special tokens (ids 151643..=151645 follow the 151,643 BPE ranks).
pub const ENDOFTEXT_ID: u32 = 151_643;
pub const IM_START_ID: u32 = 151_644;
pub const IM_END_ID: u32 = 151_645;

pub use shm_schema::vocab::TokenizerLoadError;

#[derive(Debug, thiserror::Error)]
#[error("tokenizer failed on {text:?}: {reason}")]
pub struct EncodeError {
    pub text: String,
    pub reason: String,
}

/// One token: its id and the text piece it stands for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenPiece {
    pub id: u32,
    pub piece: String,
}

pub struct Tokenizer {
    inner: tokenizers::Tokenizer,
    path: PathBuf,
}

impl std::fmt::Debug for Tokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tokenizer")
            .field("path", &self.path)
            .finish()
    }
}

impl Tokenizer {
    /// Loads any Hugging Face `tokenizer.json`.
    pub fn load(path: &Path) -> Result<Self, TokenizerLoadError> {
        let inner =
            tokenizers::Tokenizer::from_file(path).map_err(|e| TokenizerLoadError::Invalid {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        Ok(Self {
            inner,
            path: path.to_path_buf(),
        })
    }

    /// Finds the tokenizer: an explicit path, then `$ASKACT_TOKENIZER`, then the
    /// setup location under the current directory and under the source checkout.
    pub fn load_default(explicit: Option<&Path>) -> Result<Self, TokenizerLoadError> {
        Self::load(&shm_schema::vocab::find(explicit)?)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// Token ids of `text`, with no special tokens added.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>, EncodeError> {
        self.inner
            .encode(text, false)
            .map(|enc| enc.get_ids().to_vec())
            .map_err(|e| EncodeError {
                text: text.to_owned(),
                reason: e.to_string(),
            })
    }

    /// Ids plus the decoded text of each single token (what a person debugging a
    /// prompt wants to see, rather than byte-level BPE symbols).
    pub fn pieces(&self, text: &str) -> Result<Vec<TokenPiece>, EncodeError> {
        let ids = self.encode(text)?;
        ids.iter()
            .map(|&id| {
                let piece = self.inner.decode(&[id], false).map_err(|e| EncodeError {
                    text: text.to_owned(),
                    reason: e.to_string(),
                })?;
                Ok(TokenPiece { id, piece })
            })
            .collect()
    }

    pub fn decode(&self, ids: &[u32]) -> Result<String, EncodeError> {
        self.inner.decode(ids, false).map_err(|e| EncodeError {
            text: format!("{ids:?}"),
            reason: e.to_string(),
        })
    }

    pub fn token_to_id(&self, token: &str) -> Option<u32> {
        self.inner.token_to_id(token)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn qwen() -> Option<Tokenizer> {
        // The converted tokenizer exists after `make setup`; `make test` runs it first.
        Tokenizer::load_default(None).ok()
    }

    #[test]
    fn paper_example_tokenizes_as_in_the_paper() {
        let tok = qwen().expect("run `make setup` to build assets/qwen2/tokenizer.json");
        // The paper's appendix: "pick red bowl" is [29245, 2518, 19212] in Qwen-2.
        assert_eq!(
            tok.encode("pick red bowl").unwrap(),
            vec![29245, 2518, 19212]
        );
    }

    #[test]
    fn special_tokens_match_qwen2() {
        let tok = qwen().expect("run `make setup`");
        assert_eq!(tok.token_to_id("<|endoftext|>"), Some(ENDOFTEXT_ID));
        assert_eq!(tok.token_to_id("<|im_start|>"), Some(IM_START_ID));
        assert_eq!(tok.token_to_id("<|im_end|>"), Some(IM_END_ID));
        assert_eq!(tok.vocab_size(), 151_646);
        let ids = tok.encode("<|im_start|>user\nhi<|im_end|>").unwrap();
        assert_eq!(ids.first(), Some(&IM_START_ID));
        assert_eq!(ids.last(), Some(&IM_END_ID));
    }

    #[test]
    fn round_trips_text_with_unicode_and_digits() {
        let tok = qwen().expect("run `make setup`");
        let text = "ask(\"Is the red cup on the light table?\") 12 ünïcode ✓\n\n  x";
        let ids = tok.encode(text).unwrap();
        assert_eq!(tok.decode(&ids).unwrap(), text);
        // Qwen2 splits digits one by one.
        assert_eq!(tok.encode("12").unwrap().len(), 2);
    }

    #[test]
    fn missing_file_is_a_clear_error() {
        let err =
            Tokenizer::load_default(Some(Path::new("/nonexistent/tokenizer.json"))).unwrap_err();
        assert!(err.to_string().contains("make setup"), "{err}");
    }
}
