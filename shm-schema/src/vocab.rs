//! The vocabulary of the token ids on the wire: where the Qwen2 `tokenizer.json` that
//! both the actor (which encodes) and the learner (which embeds) load is looked for, so
//! the two sides cannot disagree on the file.

use std::path::{Path, PathBuf};

/// Why no tokenizer could be loaded; one type for the actor and the learner, which load
/// the same file.
#[derive(Debug, thiserror::Error)]
pub enum TokenizerLoadError {
    #[error(
        "no Qwen2 tokenizer.json (looked for {looked}); run `make setup` to create \
         {DEFAULT_TOKENIZER_RELATIVE}, or name a tokenizer.json (actor.tokenizer, --tokenizer)"
    )]
    NotFound { looked: String },
    #[error("cannot load the tokenizer file {path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

/// The first existing file of [`candidates`].
pub fn find(configured: Option<&Path>) -> Result<PathBuf, TokenizerLoadError> {
    let candidates = candidates(configured);
    match candidates.iter().find(|p| p.is_file()) {
        Some(path) => Ok(path.clone()),
        None => Err(TokenizerLoadError::NotFound {
            looked: candidates
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        }),
    }
}

/// Where `scripts/setup` writes the Qwen2 tokenizer, relative to the repository.
pub const DEFAULT_TOKENIZER_RELATIVE: &str = "assets/qwen2/tokenizer.json";

/// Where to look: the configured path alone, or `$ASKACT_TOKENIZER`, then the setup
/// location under the current directory and under the source checkout.
pub fn candidates(configured: Option<&Path>) -> Vec<PathBuf> {
    if let Some(path) = configured {
        return vec![path.to_path_buf()];
    }
    let mut out = Vec::new();
    if let Some(env) = std::env::var_os("ASKACT_TOKENIZER") {
        out.push(PathBuf::from(env));
    }
    out.push(PathBuf::from(DEFAULT_TOKENIZER_RELATIVE));
    out.push(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(DEFAULT_TOKENIZER_RELATIVE),
    );
    out
}
