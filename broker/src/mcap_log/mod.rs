//! MCAP episode logs: camera frames under Foxglove's well-known protobuf schemas
//! (`foxglove.RawImage`, or `foxglove.CompressedImage` as PNG), JSON step records, and
//! episode metadata enough to re-simulate. Files are chunked and indexed, and flushed every
//! few messages so that a crashed writer leaves a file readable up to its last full chunk.
//!
//! One file per episode. Log times are simulated time (step × step period), not wall
//! clock, so the same episode logs to the same bytes (judge latencies are the one
//! wall-clock field; [`McapLogConfig::wall_clock_fields`] turns them off).

pub mod gif;
pub mod png;
pub mod proto;
pub mod replay;

mod logger;
mod schema;
mod summary;
mod writer;

pub use logger::*;
pub use schema::*;
pub use summary::*;
pub use writer::*;

#[cfg(test)]
mod fuzz_tests;
#[cfg(test)]
mod tests;
