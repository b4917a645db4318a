//! The env-actor role: runs M envs (world + renderer), publishes observation frames
//! in place into loaned iceoryx2 samples, and applies the learner's actions.
