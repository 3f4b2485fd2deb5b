//! Services: names, QoS and typed ports, built here once for every process.
//!
//! iceoryx2 checks an opener's settings against the creator's (the creator's win; an opener's are
//! minimums, and safe overflow must match), so every process must ask for the same values: they
//! come from the message type's [`Message::QOS`] and nowhere else. Choices, against iceoryx2's defaults:
//! - `max_publishers(1)` everywhere: one writer per topic; a second daemon cannot publish
//!   commands (its publisher is refused while the first lives).
//! - Safe overflow on: a slow or dead subscriber never blocks a publisher (the real-time loop
//!   must not block); the subscriber loses the oldest samples, which receivers detect from the
//!   frame and sequence numbers.
//! - Buffers deep enough to hold the samples of one scheduling hiccup; history 0 for poses and
//!   commands (a stale pose or command must never be replayed to a late subscriber), 1 for state
//!   and status (a late subscriber gets the current value at once).
//! - Each data topic has an event service `<topic>/event`; the publisher notifies after every
//!   send so receivers block on the listener ([`Receiver::wait_until`]) instead of polling.
//! - Pairing: every publisher is named `<node>-<token>`, the token being one run's
//!   [`PAIRING_ENV`] (the supervisor draws it at random). The safety-relevant receivers
//!   ([`Ipc::receiver_from`]: the plant's commands, the daemon's poses and feedback) take samples
//!   only from the publisher so named, so a stray process that grabs a free publisher slot (before
//!   start-up, or after the daemon died) is refused and counted, never acted on. The trust
//!   boundary is the Unix user: a process of the same user can read the token from the
//!   environment of ours, and iceoryx2's shared memory is the user's to write.

use std::cell::Cell;
use std::marker::PhantomData;

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::messages::Message;

/// Environment variable naming the iceoryx2 namespace (the file prefix of every resource), so
/// that separate systems on one host (a test next to a demo) never see each other.
pub const NAMESPACE_ENV: &str = "ROBOT_IPC_NAMESPACE";
pub const DEFAULT_NAMESPACE: &str = "robot";
/// Environment variable with the pairing token of one run of the system (empty if unset).
pub const PAIRING_ENV: &str = "ROBOT_PAIRING_TOKEN";

/// A failure to set up communication, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {detail}")]
pub struct IpcError {
    pub what: String,
    pub detail: String,
}

fn fail(what: impl Into<String>) -> impl FnOnce(&dyn std::fmt::Debug) -> IpcError {
    let what = what.into();
    move |e| IpcError { what, detail: format!("{e:?}") }
}

/// Quality of service of one topic, declared with its message type ([`crate::message!`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub buffer: usize,
    pub history: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

impl Qos {
    /// Room for the processes, the telemetry node, a recorder and a few `robot-tool echo`s.
    pub const fn new(buffer: usize, history: usize) -> Self {
        Qos { buffer, history, max_subscribers: 8, max_nodes: 16 }
    }
}

/// The buffer of a recording subscriber ([`Ipc::recording_receiver_from`]): a quarter second of
/// the fastest topic (1 kHz), so a recorder descheduled for a VM pause loses nothing, while every
/// other subscriber keeps its topic's own [`Qos::buffer`]. It is the service's maximum, so it
/// sizes every publisher's sample pool (iceoryx2 provisions each of the 8 subscriber slots at the
/// maximum): for the largest message (192 bytes) about 400 KB a topic, mapped and locked
/// (`mlockall`) by every process that opens the topic, and mapped by a subscriber when a new
/// publisher appears. Deeper costs the real-time processes memory and the publisher more samples
/// to reclaim after a recorder stall; shallower, recordings lost to a recorder's pause.
pub const RECORDING_BUFFER: usize = 256;

/// The iceoryx2 configuration of the namespace in [`NAMESPACE_ENV`] (default `robot`). Built in
/// code so no config file is needed; every process computes the same one.
pub fn config() -> Result<Config, IpcError> {
    let namespace = std::env::var(NAMESPACE_ENV).unwrap_or_else(|_| DEFAULT_NAMESPACE.to_string());
    config_for(&namespace)
}

pub fn config_for(namespace: &str) -> Result<Config, IpcError> {
    let valid = !namespace.is_empty()
        && namespace.len() <= 32
        && namespace.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if !valid {
        return Err(IpcError {
            what: format!("{NAMESPACE_ENV}={namespace:?}"),
            detail: "must be 1-32 characters of [A-Za-z0-9_-]".into(),
        });
    }
    let mut cfg = Config::default();
    cfg.global.prefix =
        FileName::new(format!("{namespace}_").as_bytes()).map_err(|e| fail("iceoryx2 prefix")(&e))?;
    Ok(cfg)
}

/// A process's connection to the system: one iceoryx2 node.
pub struct Ipc {
    node: Node<ipc::Service>,
    config: Config,
    name: String,
    token: String,
}

/// The name of the publishers of node `node` in the run paired by `token`.
fn writer_name(node: &str, token: &str) -> String {
    format!("{node}-{token}")
}

impl Ipc {
    /// Creates the node. Signal handling is left to the process (ctrlc), so iceoryx2 installs no
    /// handlers of its own. Creating a node also removes what dead nodes left behind.
    pub fn new(node_name: &str) -> Result<Self, IpcError> {
        Self::with_config(node_name, config()?, std::env::var(PAIRING_ENV).unwrap_or_default())
    }

    /// A node in a given namespace, whatever the environment says (test harnesses).
    pub fn in_namespace(node_name: &str, namespace: &str) -> Result<Self, IpcError> {
        Self::with_config(node_name, config_for(namespace)?, std::env::var(PAIRING_ENV).unwrap_or_default())
    }

    /// A node in a given namespace, paired by `token` (test harnesses standing in for a process).
    pub fn paired(node_name: &str, namespace: &str, token: &str) -> Result<Self, IpcError> {
        Self::with_config(node_name, config_for(namespace)?, token.to_string())
    }

    fn with_config(node_name: &str, config: Config, token: String) -> Result<Self, IpcError> {
        let node = NodeBuilder::new()
            .name(&NodeName::new(node_name).map_err(|e| fail(format!("node name {node_name}"))(&e))?)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| fail(format!("creating iceoryx2 node {node_name}"))(&e))?;
        Ok(Self { node, config, name: node_name.to_string(), token })
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    fn data_service_builder<T: Message>(
        &self,
    ) -> Result<iceoryx2::service::builder::publish_subscribe::Builder<T, (), ipc::Service>, IpcError> {
        let q = T::QOS;
        Ok(self
            .node
            .service_builder(&service_name(T::TOPIC)?)
            .publish_subscribe::<T>()
            .max_publishers(1)
            .max_subscribers(q.max_subscribers)
            .max_nodes(q.max_nodes)
            .subscriber_max_buffer_size(RECORDING_BUFFER.max(q.buffer))
            .history_size(q.history)
            .enable_safe_overflow(true))
    }

    fn data_service<T: Message>(
        &self,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>, IpcError>
    {
        self.data_service_builder::<T>()?
            .open_or_create()
            .map_err(|e| fail(format!("opening service {}", T::TOPIC))(&e))
    }

    /// How many publishers topic `T` has now (0 while its service does not exist). A process is
    /// ready when its own publisher is up: a subscriber creates the service too, so the
    /// service's existence says nothing about its writer.
    pub fn publishers<T: Message>(&self) -> Result<usize, IpcError> {
        match self.data_service_builder::<T>()?.open() {
            Ok(service) => Ok(service.dynamic_config().number_of_publishers()),
            Err(_) if !service_exists(&self.config, T::TOPIC)? => Ok(0),
            Err(e) => Err(fail(format!("opening service {}", T::TOPIC))(&e)),
        }
    }

    fn event_service<T: Message>(
        &self,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
        let q = T::QOS;
        let name = event_topic(T::TOPIC);
        self.node
            .service_builder(&service_name(&name)?)
            .event()
            .max_notifiers(1)
            .max_listeners(q.max_subscribers)
            .max_nodes(q.max_nodes)
            .open_or_create()
            .map_err(|e| fail(format!("opening service {name}"))(&e))
    }

    /// The one writer of topic `T`. Fails while another process holds it.
    pub fn sender<T: Message>(&self) -> Result<Sender<T>, IpcError> {
        let name = writer_name(&self.name, &self.token);
        let port_name = PortName::new(&name).map_err(|e| fail(format!("publisher name {name}"))(&e))?;
        let publisher = self
            .data_service::<T>()?
            .publisher_builder()
            .name(&port_name)
            .create()
            .map_err(|e| fail(format!("publishing on {} (is another writer running?)", T::TOPIC))(&e))?;
        let notifier = self
            .event_service::<T>()?
            .notifier_builder()
            .create()
            .map_err(|e| fail(format!("notifying on {} (is another writer running?)", T::TOPIC))(&e))?;
        Ok(Sender { publisher, notifier })
    }

    /// A reader of topic `T` from any publisher (tools, recorders), with the listener to wait on.
    pub fn receiver<T: Message>(&self) -> Result<Receiver<T>, IpcError> {
        self.receiver_with::<T>(None, T::QOS.buffer)
    }

    /// [`Ipc::receiver`] with the deep [`RECORDING_BUFFER`]: a test's recorder, which sees every
    /// publisher (rogue ones included) and must not lose what it asserts on.
    pub fn recording_receiver<T: Message>(&self) -> Result<Receiver<T>, IpcError> {
        self.receiver_with::<T>(None, RECORDING_BUFFER)
    }

    /// [`Ipc::receiver_from`] with the deep [`RECORDING_BUFFER`] (the recorder): it may fall a
    /// quarter second behind before it loses the oldest samples.
    pub fn recording_receiver_from<T: Message>(&self, writer: &str) -> Result<Receiver<T>, IpcError> {
        self.receiver_with::<T>(Some(writer_name(writer, &self.token)), RECORDING_BUFFER)
    }

    /// A reader of topic `T` that takes samples only from node `writer` of this run (the
    /// publisher named `<writer>-<token>`); samples of any other publisher are dropped and
    /// counted ([`Receiver::refused`]).
    pub fn receiver_from<T: Message>(&self, writer: &str) -> Result<Receiver<T>, IpcError> {
        self.receiver_with::<T>(Some(writer_name(writer, &self.token)), T::QOS.buffer)
    }

    fn receiver_with<T: Message>(
        &self,
        writer: Option<String>,
        buffer: usize,
    ) -> Result<Receiver<T>, IpcError> {
        let service = self.data_service::<T>()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| fail(format!("subscribing to {}", T::TOPIC))(&e))?;
        let listener = self
            .event_service::<T>()?
            .listener_builder()
            .create()
            .map_err(|e| fail(format!("listening on {}", T::TOPIC))(&e))?;
        let pairing = writer.map(|expected| Pairing {
            expected,
            service,
            trusted: Cell::new(None),
            distrusted: Cell::new(None),
            refused: Cell::new(0),
        });
        Ok(Receiver { subscriber, listener, pairing, _t: PhantomData })
    }
}

/// The name of the wake-up event service of a data topic.
pub fn event_topic(topic: &str) -> String {
    format!("{topic}/event")
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| fail(format!("service name {name}"))(&e))
}

/// Writes `T` and wakes its receivers.
pub struct Sender<T: Message> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
}

impl<T: Message> Sender<T> {
    /// Copies `msg` into shared memory, delivers it and notifies. Never blocks (safe overflow).
    /// Returns the number of subscribers reached.
    pub fn send(&self, msg: &T) -> Result<usize, IpcError> {
        let delivered =
            self.publisher.send_copy(*msg).map_err(|e| fail(format!("sending on {}", T::TOPIC))(&e))?;
        self.notifier.notify().map_err(|e| fail(format!("notifying on {}", T::TOPIC))(&e))?;
        Ok(delivered)
    }
}

/// Reads `T`; block for the next one with [`Receiver::wait_until`].
pub struct Receiver<T: Message> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    pairing: Option<Pairing<T>>,
    _t: PhantomData<T>,
}

/// Which publisher a paired receiver takes samples from. The publisher's name is looked up once
/// per new publisher id (the last trusted and the last refused are remembered), so the steady
/// state is one comparison per sample.
struct Pairing<T: Message> {
    expected: String,
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    trusted: Cell<Option<UniquePublisherId>>,
    distrusted: Cell<Option<UniquePublisherId>>,
    refused: Cell<u64>,
}

impl<T: Message> Pairing<T> {
    fn admits(&self, id: UniquePublisherId) -> bool {
        if self.trusted.get() == Some(id) {
            return true;
        }
        if self.distrusted.get() == Some(id) {
            return false;
        }
        let mut named_right = false;
        self.service.dynamic_config().list_publishers(|d| {
            if d.publisher_id == id {
                named_right = d.publisher_name.as_str() == self.expected;
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        if named_right {
            self.trusted.set(Some(id))
        } else {
            self.distrusted.set(Some(id))
        }
        named_right
    }
}

impl<T: Message> Receiver<T> {
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Consumes pending wake-ups, so that a WaitSet does not fire again for them.
    pub fn drain_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// The next sample, if any; a paired receiver skips (and counts) samples of any publisher
    /// but its paired one.
    pub fn receive(&self) -> Result<Option<T>, IpcError> {
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    if let Some(p) = &self.pairing
                        && !p.admits(sample.header().publisher_id())
                    {
                        p.refused.set(p.refused.get() + 1);
                        continue;
                    }
                    return Ok(Some(*sample.payload()));
                }
                Ok(None) => return Ok(None),
                Err(e) => return Err(fail(format!("receiving on {}", T::TOPIC))(&e)),
            }
        }
    }

    /// Samples refused because another publisher than the paired one sent them.
    pub fn refused(&self) -> u64 {
        self.pairing.as_ref().map_or(0, |p| p.refused.get())
    }

    /// Whether a sample is waiting (for busy-polling without taking it).
    pub fn has_samples(&self) -> Result<bool, IpcError> {
        self.subscriber.has_samples().map_err(|e| fail(format!("polling {}", T::TOPIC))(&e))
    }

    /// Blocks until a wake-up arrives or the absolute `CLOCK_MONOTONIC` time `deadline_ns`
    /// passes; returns whether a wake-up came (pending wake-ups are consumed).
    ///
    /// This polls the listener's file descriptor (the one iceoryx2's WaitSet selects on) with a
    /// nanosecond timeout. Measured here, a WaitSet rounds its timeout up to a whole millisecond
    /// (a 700 us wait returned 366 us late at the median, `ppoll` 62 us, mostly timer slack) and
    /// allocates on every wake-up; `Listener::timed_wait` returned 7.3 ms late.
    pub fn wait_until(&self, deadline_ns: u64) -> Result<bool, IpcError> {
        // SAFETY: the descriptor is owned by the listener, which outlives this call.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let woken = crate::clock::wait_readable_until(fd, deadline_ns)
            .map_err(|e| IpcError { what: format!("waiting on {}", T::TOPIC), detail: e.to_string() })?;
        if woken {
            self.drain_events();
        }
        Ok(woken)
    }
}

/// Whether the data service of `topic` exists in the namespace (a process is ready when its
/// services exist).
pub fn service_exists(config: &Config, topic: &str) -> Result<bool, IpcError> {
    ipc::Service::does_exist(&service_name(topic)?, config, MessagingPattern::PublishSubscribe)
        .map_err(|e| fail(format!("looking up {topic}"))(&e))
}

/// Removes the namespace's global management segment (a few bytes of shared memory that iceoryx2
/// keeps per namespace after the last node is gone) when no node of the namespace exists, dead or
/// alive. Returns whether it removed it. Without this, every namespace a test or run used stays
/// in `/dev/shm` for good.
pub fn remove_namespace_if_empty(config: &Config) -> Result<bool, IpcError> {
    let mut nodes = 0;
    Node::<ipc::Service>::list(config, |_| {
        nodes += 1;
        CallbackProgression::Continue
    })
    .map_err(|e| fail("listing nodes")(&e))?;
    if nodes > 0 {
        return Ok(false);
    }
    // SAFETY: no node of the namespace exists, so no process uses the segment; a process that
    // starts now recreates it.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(config) }
        .map_err(|e| fail("removing the namespace's management segment")(&e))
}
