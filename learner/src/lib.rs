//! The learner role: the tch VLA policy, the Qwen2 tokenizer, grammar-constrained
//! decoding, and PPO with GAE.

pub mod tokenizer;
