//! Hidden `askact probe-shm`: publishes or receives one sample over iceoryx2, to prove
//! shared memory works between two real processes.

use std::time::{Duration, Instant};

use anyhow::Context;
use shm_schema::{iceoryx_config, sweep_dead_nodes, sweep_run_resources, Ipc};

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
    /// iceoryx2 prefix isolating this probe (tests pass a unique one).
    #[arg(long, default_value = "probe")]
    pub prefix: String,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Role {
    Publish,
    Subscribe,
}

/// How often each side looks for its peer while waiting (sleeping in between).
const POLL: Duration = Duration::from_millis(10);

pub fn run(args: Args) -> anyhow::Result<()> {
    use iceoryx2::port::update_connections::UpdateConnections;
    use iceoryx2::prelude::*;
    let config = iceoryx_config(&args.prefix).context("probe prefix")?;
    // Its peer may be creating its node right now: only dead nodes are swept here.
    sweep_dead_nodes(&args.prefix).context("sweeping stale probe resources")?;
    let node = NodeBuilder::new()
        .config(&config)
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("creating the iceoryx2 node: {e:?}"))?;
    let name = ServiceName::new(&args.service)
        .map_err(|e| anyhow::anyhow!("service name {:?}: {e:?}", args.service))?;
    // Same QoS on both sides: lossless, and history 1 so the subscriber may start later.
    let service = node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .enable_safe_overflow(false)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("opening service {}: {e:?}", args.service))?;
    let deadline = Instant::now() + Duration::from_secs(args.timeout_s);
    let result = match args.role {
        Role::Publish => {
            let publisher = service
                .publisher_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("creating the publisher: {e:?}"))?;
            publisher
                .send_copy(args.value)
                .map_err(|e| anyhow::anyhow!("sending: {e:?}"))?;
            // Stay alive (keeping the history) until a subscriber took it.
            loop {
                if service.dynamic_config().number_of_subscribers() > 0 {
                    let _ = publisher.update_connections();
                    std::thread::sleep(Duration::from_millis(200));
                    break Ok(());
                }
                if Instant::now() > deadline {
                    break Err(anyhow::anyhow!("no subscriber within {} s", args.timeout_s));
                }
                node.wait(POLL)
                    .map_err(|e| anyhow::anyhow!("interrupted: {e:?}"))?;
            }
        }
        Role::Subscribe => {
            let subscriber = service
                .subscriber_builder()
                .history_request(1)
                .create()
                .map_err(|e| anyhow::anyhow!("creating the subscriber: {e:?}"))?;
            loop {
                if let Some(sample) = subscriber
                    .receive()
                    .map_err(|e| anyhow::anyhow!("receiving: {e:?}"))?
                {
                    let got = *sample;
                    if got == args.value {
                        println!("received {got}");
                        break Ok(());
                    }
                    break Err(anyhow::anyhow!("received {got}, expected {}", args.value));
                }
                if Instant::now() > deadline {
                    break Err(anyhow::anyhow!(
                        "nothing received within {} s",
                        args.timeout_s
                    ));
                }
                node.wait(POLL)
                    .map_err(|e| anyhow::anyhow!("interrupted: {e:?}"))?;
            }
        }
    };
    drop(service);
    drop(node);
    sweep_run_resources(&args.prefix).context("sweeping probe resources")?;
    result
}
