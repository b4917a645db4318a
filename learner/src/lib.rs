//! The learner role: the tch VLA policy, the Qwen2 tokenizer, grammar-constrained
//! decoding, and PPO with GAE.

pub mod agent;
pub mod bench;
pub mod checkpoint;
pub mod cputime;
pub mod denormal;
pub mod evaluate;
pub mod gather_env;
pub mod metrics;
pub mod optim;
pub mod policy;
pub mod ppo;
pub mod replay_env;
pub mod retention;
pub mod run;
pub mod sim_source;
pub mod tb;
pub mod tokenizer;
pub mod toy;
pub mod train;
pub mod trie;
pub mod weights;

pub use run::{run, LearnerConfig};
