//! Hidden `askact probe-shm`: publishes or receives one sample over iceoryx2, to prove
//! shared memory works between two real processes.

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(value_enum)]
    pub role: Role,
    /// Service name (tests pass a unique one).
    #[arg(long)]
    pub service: String,
    /// Value to publish (publisher) or expect (subscriber).
    #[arg(long)]
    pub value: u64,
    /// Seconds to wait for the peer.
    #[arg(long, default_value_t = 30)]
    pub timeout_s: u64,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Role {
    Publish,
    Subscribe,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let _ = args;
    anyhow::bail!("not built yet")
}
