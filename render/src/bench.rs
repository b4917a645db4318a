//! Render throughput benchmark (filled in below).
