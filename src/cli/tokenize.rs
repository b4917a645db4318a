//! `askact tokenize "TEXT"`: Qwen2 token ids and pieces, one per line.

use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The text to tokenize (quote it).
    pub text: String,
    /// A tokenizer.json to use instead of the Qwen2 one from setup.
    #[arg(long)]
    pub tokenizer: Option<PathBuf>,
    /// Print only the ids, space-separated.
    #[arg(long)]
    pub ids_only: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let tok = learner::tokenizer::Tokenizer::load_default(args.tokenizer.as_deref())?;
    let pieces = tok.pieces(&args.text).context("tokenizing")?;
    if args.ids_only {
        let ids: Vec<String> = pieces.iter().map(|p| p.id.to_string()).collect();
        println!("{}", ids.join(" "));
        return Ok(());
    }
    println!("{} tokens ({})", pieces.len(), tok.path().display());
    for (i, p) in pieces.iter().enumerate() {
        println!("{i:>4}  {:>6}  {:?}", p.id, p.piece);
    }
    Ok(())
}
