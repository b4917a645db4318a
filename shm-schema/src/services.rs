//! One builder per service and per port, so every process opens a service with identical
//! QoS. [`Transport`] bundles the run's node, isolated config and service names.
//!
//! Lossless by construction: safe overflow is off everywhere, every subscriber queue and
//! borrow limit holds all envs one actor can have in flight, the publisher loan pool is
//! sized from those limits by iceoryx2 itself, and the frame slice length is fixed per
//! publisher. A publisher blocked on a full queue retries (backpressure) and, while it
//! waits, sweeps dead nodes so a SIGKILLed subscriber can never block it forever.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue, AttributeVerifier};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use iceoryx2::waitset::WaitSetRunResult;
use serde::{Deserialize, Serialize};

use crate::config::{iceoryx_config, ConfigError};
use crate::judge::{JudgeClient, JudgeRequestHeader, JudgeResponseHeader, JudgeServer};
use crate::messages::{ActionMsg, Announce, ObsHeader, MAX_ACTORS, MAX_ENVS_PER_ACTOR};
use crate::names::{service_name, NameError, ServiceNames};
use crate::{Ipc, LAYOUT_VERSION};

pub type ObsService = publish_subscribe::PortFactory<Ipc, [u8], ObsHeader>;
pub type ObsPublisher = Publisher<Ipc, [u8], ObsHeader>;
pub type ObsSubscriber = Subscriber<Ipc, [u8], ObsHeader>;
pub type ActionService = publish_subscribe::PortFactory<Ipc, ActionMsg, ()>;
pub type ActionPublisher = Publisher<Ipc, ActionMsg, ()>;
pub type ActionSubscriber = Subscriber<Ipc, ActionMsg, ()>;
pub type AnnounceService = publish_subscribe::PortFactory<Ipc, Announce, ()>;
pub type AnnouncePublisher = Publisher<Ipc, Announce, ()>;
pub type AnnounceSubscriber = Subscriber<Ipc, Announce, ()>;
pub type JudgeService =
    request_response::PortFactory<Ipc, [u8], JudgeRequestHeader, [u8], JudgeResponseHeader>;
pub type InboxService = event::PortFactory<Ipc>;
pub type InboxListener = Listener<Ipc>;
pub type InboxNotifier = Notifier<Ipc>;

/// Event ids on the inbox services: what the notifier just did.
pub mod inbox_event {
    pub const OBS: usize = 1;
    pub const ANNOUNCE: usize = 2;
    pub const ACTION: usize = 3;
    pub const JUDGE_REQUEST: usize = 4;
    pub const JUDGE_RESPONSE: usize = 5;
}

/// The service attribute every askact service carries; an opener requires its own value.
const LAYOUT_ATTRIBUTE: &str = "askact.layout_version";
/// A blocked sender sweeps dead nodes at most this often.
const DEAD_NODE_SWEEP_INTERVAL: Duration = Duration::from_millis(20);
/// Judge JSON starts at this slice length; larger contexts grow the pool (power of two).
const JUDGE_INITIAL_BYTES: usize = 16 * 1024;

/// Transport settings shared by every process of a run (the launcher passes the same
/// values to all of them; QoS is derived from them, never set elsewhere).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransportConfig {
    /// iceoryx2 prefix isolating the run's shared memory (tests use a unique one each).
    pub prefix: String,
    /// Names the run's services.
    pub run_id: String,
    /// Actor processes the run may have at once.
    pub max_actors: usize,
    /// Envs one actor may run (sizes every queue, borrow limit and loan pool).
    pub max_envs_per_actor: usize,
    /// Subscribers of the obs and action services (learner, broker, spares for tools).
    pub max_subscribers: usize,
}

impl TransportConfig {
    /// Role configs leave their copy out of a written run config while it is the default
    /// (the launcher fills it from `[transport]`), so the file shows it once.
    pub fn is_default(&self) -> bool {
        *self == TransportConfig::default()
    }
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig {
            prefix: "default".to_string(),
            run_id: "run".to_string(),
            max_actors: 16,
            max_envs_per_actor: 8,
            max_subscribers: 3,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Name(#[from] NameError),
    #[error("max_actors must be 1..={MAX_ACTORS}, max_envs_per_actor 1..={MAX_ENVS_PER_ACTOR}, max_subscribers >= 1 (got {max_actors}, {max_envs_per_actor}, {max_subscribers})")]
    Limits {
        max_actors: usize,
        max_envs_per_actor: usize,
        max_subscribers: usize,
    },
    #[error("invalid iceoryx2 node name {name:?}")]
    NodeName { name: String },
    #[error("could not create the iceoryx2 node {name:?}: {reason}")]
    Node { name: String, reason: String },
}

#[derive(Debug, thiserror::Error)]
pub enum OpenServiceError {
    #[error(transparent)]
    Name(#[from] NameError),
    #[error("service {service} speaks wire layout version {found}, this process speaks {expected}: rebuild every askact process from the same source")]
    LayoutMismatch {
        service: String,
        found: String,
        expected: u32,
    },
    #[error("service {service} exists with other message types (another layout version?): rebuild every askact process from the same source")]
    IncompatibleTypes { service: String },
    #[error("service {service} exists with other QoS ({reason}): every process of a run must use the same transport config")]
    IncompatibleQos { service: String, reason: String },
    #[error("could not open service {service}: {reason}")]
    Open { service: String, reason: String },
}

#[derive(Debug, thiserror::Error)]
#[error("could not create a {port} port on {service}: {reason}")]
pub struct PortError {
    pub port: &'static str,
    pub service: String,
    pub reason: String,
}

/// How an open-or-create failed, across the three messaging patterns.
enum OpenFailure {
    Attributes,
    Types,
    Qos,
    Other,
}

fn classify_pubsub(err: &PublishSubscribeOpenOrCreateError) -> OpenFailure {
    use PublishSubscribeOpenError as E;
    match err {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(open) => match open {
            E::IncompatibleAttributes => OpenFailure::Attributes,
            E::IncompatibleTypes | E::IncompatibleMessagingPattern => OpenFailure::Types,
            E::DoesNotSupportRequestedMinBufferSize
            | E::DoesNotSupportRequestedMinHistorySize
            | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | E::DoesNotSupportRequestedAmountOfPublishers
            | E::DoesNotSupportRequestedAmountOfSubscribers
            | E::DoesNotSupportRequestedAmountOfNodes
            | E::IncompatibleOverflowBehavior => OpenFailure::Qos,
            _ => OpenFailure::Other,
        },
        _ => OpenFailure::Other,
    }
}

fn classify_reqres(err: &RequestResponseOpenOrCreateError) -> OpenFailure {
    use RequestResponseOpenError as E;
    match err {
        RequestResponseOpenOrCreateError::RequestResponseOpenError(open) => match open {
            E::IncompatibleAttributes => OpenFailure::Attributes,
            E::IncompatibleRequestOrResponseType | E::IncompatibleMessagingPattern => {
                OpenFailure::Types
            }
            E::DoesNotExist | E::InternalFailure | E::InsufficientPermissions => OpenFailure::Other,
            _ => OpenFailure::Qos,
        },
        _ => OpenFailure::Other,
    }
}

fn classify_event(err: &EventOpenOrCreateError) -> OpenFailure {
    use iceoryx2::service::builder::event::EventOpenError as E;
    match err {
        EventOpenOrCreateError::EventOpenError(open) => match open {
            E::IncompatibleAttributes => OpenFailure::Attributes,
            E::IncompatibleMessagingPattern => OpenFailure::Types,
            E::DoesNotSupportRequestedAmountOfListeners
            | E::DoesNotSupportRequestedAmountOfNotifiers
            | E::DoesNotSupportRequestedAmountOfNodes
            | E::DoesNotSupportRequestedMaxEventId => OpenFailure::Qos,
            _ => OpenFailure::Other,
        },
        _ => OpenFailure::Other,
    }
}

/// The run's iceoryx2 node, config and names: opens every service with the one QoS.
pub struct Transport {
    node: Node<Ipc>,
    config: Config,
    names: ServiceNames,
    settings: TransportConfig,
    layout_version: u32,
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport")
            .field("settings", &self.settings)
            .field("layout_version", &self.layout_version)
            .finish_non_exhaustive()
    }
}

impl Transport {
    /// Creates this process's node in the run's isolated iceoryx2 instance.
    pub fn new(settings: &TransportConfig, node_name: &str) -> Result<Transport, TransportError> {
        Self::with_layout_version(settings, node_name, LAYOUT_VERSION)
    }

    /// Like [`Transport::new`] but claiming another layout version: only for the test
    /// that proves a mismatched process is rejected.
    pub fn with_layout_version(
        settings: &TransportConfig,
        node_name: &str,
        layout_version: u32,
    ) -> Result<Transport, TransportError> {
        if !(1..=MAX_ACTORS).contains(&settings.max_actors)
            || !(1..=MAX_ENVS_PER_ACTOR).contains(&settings.max_envs_per_actor)
            || settings.max_subscribers == 0
        {
            return Err(TransportError::Limits {
                max_actors: settings.max_actors,
                max_envs_per_actor: settings.max_envs_per_actor,
                max_subscribers: settings.max_subscribers,
            });
        }
        let config = iceoryx_config(&settings.prefix)?;
        let names = ServiceNames::for_run(&settings.run_id)?;
        let name = NodeName::new(node_name).map_err(|_| TransportError::NodeName {
            name: node_name.to_string(),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|err| TransportError::Node {
                name: node_name.to_string(),
                reason: format!("{err:?}"),
            })?;
        Ok(Transport {
            node,
            config,
            names,
            settings: settings.clone(),
            layout_version,
        })
    }

    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// Whether a WaitSet wait that returned `result` means this process should stop:
    /// SIGINT or SIGTERM. iceoryx2 reports any signal that interrupts the wait (EINTR) as
    /// `Interrupt`, the SIGCONT that resumes a paused process too, so `Interrupt` alone
    /// is no reason to stop; the node's own termination check decides.
    pub fn stop_requested(&self, result: WaitSetRunResult) -> bool {
        match result {
            WaitSetRunResult::TerminationRequest => true,
            WaitSetRunResult::Interrupt => self.node.wait(Duration::ZERO).is_err(),
            _ => false,
        }
    }
    pub fn node_id(&self) -> u128 {
        self.node.id().value()
    }
    pub fn config(&self) -> &Config {
        &self.config
    }
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }
    pub fn settings(&self) -> &TransportConfig {
        &self.settings
    }
    pub fn layout_version(&self) -> u32 {
        self.layout_version
    }

    /// Drops the node and, when no other node of the run is alive, removes the run's
    /// leftover files (iceoryx2 keeps a management segment and directories otherwise).
    pub fn close(self) -> Result<crate::SweepReport, ConfigError> {
        let prefix = self.settings.prefix.clone();
        drop(self);
        crate::sweep_run_resources(&prefix)
    }

    /// Removes the resources of dead nodes of this run (a SIGKILLed peer's ports), which
    /// also unblocks anyone waiting on that peer.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// Requires (when opening) or defines (when creating) the layout version attribute.
    fn attributes(&self) -> AttributeVerifier {
        // The key and value are short ASCII, so these conversions cannot fail.
        let key = AttributeKey::new(LAYOUT_ATTRIBUTE.as_bytes()).expect("valid attribute key");
        let value = AttributeValue::new(self.layout_version.to_string().as_bytes())
            .expect("valid attribute value");
        AttributeVerifier::new()
            .require(&key, &value)
            .expect("one attribute fits")
    }

    fn open_error(
        &self,
        service: &str,
        pattern: MessagingPattern,
        failure: OpenFailure,
        reason: String,
    ) -> OpenServiceError {
        let service = service.to_string();
        match failure {
            OpenFailure::Attributes => OpenServiceError::LayoutMismatch {
                found: self.existing_layout(&service, pattern),
                service,
                expected: self.layout_version,
            },
            OpenFailure::Types => OpenServiceError::IncompatibleTypes { service },
            OpenFailure::Qos => OpenServiceError::IncompatibleQos { service, reason },
            OpenFailure::Other => OpenServiceError::Open { service, reason },
        }
    }

    /// The layout version an existing service was created with, for the error message.
    fn existing_layout(&self, service: &str, pattern: MessagingPattern) -> String {
        let unknown = || "unknown".to_string();
        let Ok(name) = service_name(service) else {
            return unknown();
        };
        let Ok(key) = AttributeKey::new(LAYOUT_ATTRIBUTE.as_bytes()) else {
            return unknown();
        };
        match Ipc::details(&name, &self.config, pattern) {
            Ok(Some(details)) => details
                .static_details
                .attributes()
                .key_value(&key, 0)
                .map(|v| v.to_string())
                .unwrap_or_else(|| "none (created outside askact's builders)".to_string()),
            _ => unknown(),
        }
    }

    fn backpressure_handler(&self) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send {
        let config = self.config.clone();
        let last_sweep_ms = AtomicU64::new(0);
        let last_warn_s = AtomicU64::new(0);
        move |info: &BackpressureInfo| {
            let elapsed_ms = info.elapsed_time.as_millis() as u64;
            let sweep_ms = DEAD_NODE_SWEEP_INTERVAL.as_millis() as u64;
            // `elapsed_time` restarts with every blocked send while the handler lives on:
            // a smaller value than the last sweep's is a new wait, not time gone backwards.
            let last = last_sweep_ms.load(Ordering::Relaxed);
            let since = if elapsed_ms < last {
                elapsed_ms
            } else {
                elapsed_ms - last
            };
            if elapsed_ms >= sweep_ms && since >= sweep_ms {
                last_sweep_ms.store(elapsed_ms, Ordering::Relaxed);
                // A dead receiver never drains its queue: removing its stale resources
                // disconnects it, which ends this retry loop.
                let _ = Node::<Ipc>::list(&config, |state| {
                    if let NodeState::Dead(view) = state {
                        let _ = view.try_remove_stale_resources();
                    }
                    CallbackProgression::Continue
                });
            }
            let elapsed_s = info.elapsed_time.as_secs();
            if elapsed_s >= 2 && elapsed_s != last_warn_s.swap(elapsed_s, Ordering::Relaxed) {
                tracing::warn!(
                    elapsed_s,
                    receiver = info.receiver_port_id,
                    "send blocked on a full queue (backpressure from a slow receiver)"
                );
            }
            BackpressureAction::Retry
        }
    }

    // ---- observation frames -------------------------------------------------------

    pub fn obs_service(&self) -> Result<ObsService, OpenServiceError> {
        let name = self.names.obs();
        let s = &self.settings;
        let verify = self.attributes();
        self.node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<[u8]>()
            .user_header::<ObsHeader>()
            // Pixel rows start 64-byte aligned, so the renderer's pack can use streaming stores.
            .payload_alignment(iceoryx2::prelude::Alignment::ALIGN_64)
            .enable_safe_overflow(false)
            .history_size(0)
            .max_publishers(s.max_actors)
            .max_subscribers(s.max_subscribers)
            .max_nodes(s.max_actors + s.max_subscribers + 4)
            .subscriber_max_buffer_size(s.max_envs_per_actor)
            .subscriber_max_borrowed_samples(s.max_envs_per_actor)
            .open_or_create_with_attributes(&verify)
            .map_err(|err| {
                self.open_error(
                    &name,
                    MessagingPattern::PublishSubscribe,
                    classify_pubsub(&err),
                    format!("{err:?}"),
                )
            })
    }

    /// One actor's frame publisher; every frame it loans is exactly `frame_bytes` long.
    pub fn obs_publisher(
        &self,
        service: &ObsService,
        frame_bytes: usize,
    ) -> Result<ObsPublisher, PortError> {
        service
            .publisher_builder()
            .initial_max_slice_len(frame_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(self.settings.max_envs_per_actor)
            .backpressure_strategy(
                iceoryx2::port::backpressure_strategy::BackpressureStrategy::RetryUntilDelivered,
            )
            .set_backpressure_handler(self.backpressure_handler())
            .create()
            .map_err(|err| PortError {
                port: "obs publisher",
                service: self.names.obs(),
                reason: format!("{err:?}"),
            })
    }

    pub fn obs_subscriber(&self, service: &ObsService) -> Result<ObsSubscriber, PortError> {
        service
            .subscriber_builder()
            .buffer_size(self.settings.max_envs_per_actor)
            .create()
            .map_err(|err| PortError {
                port: "obs subscriber",
                service: self.names.obs(),
                reason: format!("{err:?}"),
            })
    }

    // ---- actions ------------------------------------------------------------------

    pub fn action_service(&self, actor_id: u32) -> Result<ActionService, OpenServiceError> {
        let name = self.names.action(actor_id);
        let s = &self.settings;
        let verify = self.attributes();
        self.node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<ActionMsg>()
            .enable_safe_overflow(false)
            .history_size(0)
            .max_publishers(2)
            .max_subscribers(s.max_subscribers)
            .max_nodes(s.max_subscribers + 4)
            .subscriber_max_buffer_size(s.max_envs_per_actor)
            .subscriber_max_borrowed_samples(s.max_envs_per_actor)
            .open_or_create_with_attributes(&verify)
            .map_err(|err| {
                self.open_error(
                    &name,
                    MessagingPattern::PublishSubscribe,
                    classify_pubsub(&err),
                    format!("{err:?}"),
                )
            })
    }

    pub fn action_publisher(
        &self,
        service: &ActionService,
        actor_id: u32,
    ) -> Result<ActionPublisher, PortError> {
        service
            .publisher_builder()
            .max_loaned_samples(self.settings.max_envs_per_actor)
            .set_backpressure_handler(self.backpressure_handler())
            .create()
            .map_err(|err| PortError {
                port: "action publisher",
                service: self.names.action(actor_id),
                reason: format!("{err:?}"),
            })
    }

    pub fn action_subscriber(
        &self,
        service: &ActionService,
        actor_id: u32,
    ) -> Result<ActionSubscriber, PortError> {
        service
            .subscriber_builder()
            .buffer_size(self.settings.max_envs_per_actor)
            .create()
            .map_err(|err| PortError {
                port: "action subscriber",
                service: self.names.action(actor_id),
                reason: format!("{err:?}"),
            })
    }

    // ---- announcements ------------------------------------------------------------

    pub fn announce_service(&self) -> Result<AnnounceService, OpenServiceError> {
        let name = self.names.announce();
        let s = &self.settings;
        let verify = self.attributes();
        self.node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<Announce>()
            .enable_safe_overflow(false)
            // A learner that starts after the actors still learns about every one of them.
            .history_size(1)
            .max_publishers(s.max_actors)
            .max_subscribers(s.max_subscribers)
            .max_nodes(s.max_actors + s.max_subscribers + 4)
            .subscriber_max_buffer_size(4)
            .subscriber_max_borrowed_samples(2)
            .open_or_create_with_attributes(&verify)
            .map_err(|err| {
                self.open_error(
                    &name,
                    MessagingPattern::PublishSubscribe,
                    classify_pubsub(&err),
                    format!("{err:?}"),
                )
            })
    }

    pub fn announce_publisher(
        &self,
        service: &AnnounceService,
    ) -> Result<AnnouncePublisher, PortError> {
        service
            .publisher_builder()
            .max_loaned_samples(1)
            .set_backpressure_handler(self.backpressure_handler())
            .create()
            .map_err(|err| PortError {
                port: "announce publisher",
                service: self.names.announce(),
                reason: format!("{err:?}"),
            })
    }

    pub fn announce_subscriber(
        &self,
        service: &AnnounceService,
    ) -> Result<AnnounceSubscriber, PortError> {
        service
            .subscriber_builder()
            .buffer_size(4)
            .history_request(1)
            .create()
            .map_err(|err| PortError {
                port: "announce subscriber",
                service: self.names.announce(),
                reason: format!("{err:?}"),
            })
    }

    // ---- judge --------------------------------------------------------------------

    pub fn judge_service(&self) -> Result<JudgeService, OpenServiceError> {
        let name = self.names.judge();
        let s = &self.settings;
        let verify = self.attributes();
        self.node
            .service_builder(&service_name(&name)?)
            .request_response::<[u8], [u8]>()
            .request_user_header::<JudgeRequestHeader>()
            .response_user_header::<JudgeResponseHeader>()
            .enable_safe_overflow_for_requests(false)
            .enable_safe_overflow_for_responses(false)
            .enable_fire_and_forget_requests(true)
            .max_active_requests_per_client(s.max_envs_per_actor)
            .max_loaned_requests(s.max_envs_per_actor)
            .max_response_buffer_size(2)
            .max_servers(2)
            .max_clients(s.max_actors + 2)
            .max_nodes(s.max_actors + 6)
            .max_borrowed_responses_per_pending_response(2)
            .open_or_create_with_attributes(&verify)
            .map_err(|err| {
                self.open_error(
                    &name,
                    MessagingPattern::RequestResponse,
                    classify_reqres(&err),
                    format!("{err:?}"),
                )
            })
    }

    pub fn judge_client(&self, service: &JudgeService) -> Result<JudgeClient, PortError> {
        service
            .client_builder()
            .initial_max_slice_len(JUDGE_INITIAL_BYTES)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_active_requests(self.settings.max_envs_per_actor)
            .set_backpressure_handler(self.backpressure_handler())
            .create()
            .map_err(|err| PortError {
                port: "judge client",
                service: self.names.judge(),
                reason: format!("{err:?}"),
            })
    }

    pub fn judge_server(&self, service: &JudgeService) -> Result<JudgeServer, PortError> {
        service
            .server_builder()
            .initial_max_slice_len(1024)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .set_backpressure_handler(self.backpressure_handler())
            .create()
            .map_err(|err| PortError {
                port: "judge server",
                service: self.names.judge(),
                reason: format!("{err:?}"),
            })
    }

    // ---- wake-ups -----------------------------------------------------------------

    /// An inbox: an event service one process listens on and many notify.
    pub fn inbox_service(&self, name: &str) -> Result<InboxService, OpenServiceError> {
        let s = &self.settings;
        let verify = self.attributes();
        self.node
            .service_builder(&service_name(name)?)
            .event()
            .max_notifiers(s.max_actors + 4)
            .max_listeners(2)
            .max_nodes(s.max_actors + 6)
            .event_id_max_value(15)
            .open_or_create_with_attributes(&verify)
            .map_err(|err| {
                self.open_error(
                    name,
                    MessagingPattern::Event,
                    classify_event(&err),
                    format!("{err:?}"),
                )
            })
    }

    pub fn inbox_listener(
        &self,
        service: &InboxService,
        name: &str,
    ) -> Result<InboxListener, PortError> {
        service
            .listener_builder()
            .create()
            .map_err(|err| PortError {
                port: "listener",
                service: name.to_string(),
                reason: format!("{err:?}"),
            })
    }

    pub fn inbox_notifier(
        &self,
        service: &InboxService,
        name: &str,
    ) -> Result<InboxNotifier, PortError> {
        service
            .notifier_builder()
            .create()
            .map_err(|err| PortError {
                port: "notifier",
                service: name.to_string(),
                reason: format!("{err:?}"),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(tag: &str) -> TransportConfig {
        TransportConfig {
            prefix: format!("unit-{tag}-{}", std::process::id()),
            run_id: "unit".to_string(),
            max_actors: 4,
            max_envs_per_actor: 2,
            max_subscribers: 2,
        }
    }

    #[test]
    fn only_a_termination_signal_stops_a_wait_loop() {
        let t = Transport::new(&settings("stop"), "stop").unwrap();
        // An interrupted wait with no SIGINT or SIGTERM behind it (a SIGCONT): go on.
        assert!(!t.stop_requested(WaitSetRunResult::Interrupt));
        assert!(!t.stop_requested(WaitSetRunResult::AllEventsHandled));
        assert!(t.stop_requested(WaitSetRunResult::TerminationRequest));
    }

    #[test]
    fn layout_mismatch_is_a_clear_error() {
        let s = settings("layout");
        let ours = Transport::new(&s, "ours").unwrap();
        let _service = ours.obs_service().unwrap();
        let theirs = Transport::with_layout_version(&s, "theirs", LAYOUT_VERSION + 98).unwrap();
        let err = theirs.obs_service().unwrap_err();
        match &err {
            OpenServiceError::LayoutMismatch {
                found, expected, ..
            } => {
                assert_eq!(found, &LAYOUT_VERSION.to_string());
                assert_eq!(*expected, LAYOUT_VERSION + 98);
            }
            other => panic!("wrong error {other:?}"),
        }
        assert!(err.to_string().contains("layout version"));
        drop(_service);
        drop(ours);
        theirs.close().unwrap();
        assert!(crate::config::list_run_resources(&s.prefix).is_empty());
    }

    #[test]
    fn qos_mismatch_names_the_service() {
        let s = settings("qos");
        let ours = Transport::new(&s, "ours").unwrap();
        let _service = ours.obs_service().unwrap();
        let mut bigger = s.clone();
        bigger.max_envs_per_actor = 8;
        let theirs = Transport::new(&bigger, "theirs").unwrap();
        let err = theirs.obs_service().unwrap_err();
        assert!(
            matches!(err, OpenServiceError::IncompatibleQos { .. }),
            "{err:?}"
        );
        drop(_service);
        drop(ours);
        theirs.close().unwrap();
    }

    #[test]
    fn frame_round_trips_in_place() {
        let s = settings("frame");
        let transport = Transport::new(&s, "roundtrip").unwrap();
        let service = transport.obs_service().unwrap();
        let subscriber = transport.obs_subscriber(&service).unwrap();
        let publisher = transport.obs_publisher(&service, 12).unwrap();
        for seq in 0..2u64 {
            let mut sample = publisher.loan_slice_uninit(12).unwrap();
            // Every sample's pixels start 64-byte aligned (the renderer streams into them).
            assert_eq!(sample.payload_mut().as_ptr().align_offset(64), 0);
            sample.user_header_mut().seq = seq;
            for (i, byte) in sample.payload_mut().iter_mut().enumerate() {
                byte.write(i as u8 + seq as u8);
            }
            // SAFETY: every byte was written above.
            let sample = unsafe { sample.assume_init() };
            assert_eq!(sample.send().unwrap(), 1);
        }
        for seq in 0..2u64 {
            let sample = subscriber.receive().unwrap().unwrap();
            assert_eq!(sample.user_header().seq, seq);
            assert_eq!(sample.payload()[11], 11 + seq as u8);
        }
        assert!(subscriber.receive().unwrap().is_none());
        drop((subscriber, publisher, service));
        transport.close().unwrap();
        assert!(crate::config::list_run_resources(&s.prefix).is_empty());
    }

    /// The measured loss (4 lossless publishers into 1 subscriber lost 39 frames): a
    /// service created with iceoryx2's defaults overflows safely (drops the oldest) with a
    /// queue of 2, whatever the publishers want. Our builder refuses to open such a
    /// service instead of losing frames silently.
    #[test]
    fn default_qos_loses_frames_and_our_builder_refuses_it() {
        let s = settings("defaults");
        let transport = Transport::new(&s, "naive").unwrap();
        let name = service_name(&transport.names().obs()).unwrap();
        let naive = transport
            .node()
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<ObsHeader>()
            // The frames' alignment, so that only the QoS differs from askact's service.
            .payload_alignment(iceoryx2::prelude::Alignment::ALIGN_64)
            .open_or_create()
            .unwrap();
        let subscriber = naive.subscriber_builder().create().unwrap();
        let publisher = naive
            .publisher_builder()
            .initial_max_slice_len(4)
            .create()
            .unwrap();
        for seq in 0..10u64 {
            let mut sample = publisher.loan_slice_uninit(4).unwrap();
            sample.user_header_mut().seq = seq;
            for b in sample.payload_mut() {
                b.write(0);
            }
            // SAFETY: every byte was written above.
            unsafe { sample.assume_init() }.send().unwrap();
        }
        let mut received = Vec::new();
        while let Some(sample) = subscriber.receive().unwrap() {
            received.push(sample.user_header().seq);
        }
        assert_eq!(received, vec![8, 9], "defaults keep only the newest two");
        let err = transport.obs_service().unwrap_err();
        assert!(
            matches!(
                err,
                OpenServiceError::IncompatibleQos { .. } | OpenServiceError::LayoutMismatch { .. }
            ),
            "{err:?}"
        );
        drop((subscriber, publisher, naive));
        transport.close().unwrap();
    }
}
