//! The sim world's two iceoryx2 services, opened in this one place with one set of
//! settings: `ocellus/<rig>/sim/world` (the world state, published by the sim world once
//! per integration step) and `ocellus/<rig>/sim/command` (commands from actuators to the
//! world's entities).
//!
//! Both are polled by time-driven consumers (the synthetic cameras sample the world at
//! their exposure times; the world applies commands at its next step), so they have no
//! paired event service: a notification at 1 kHz that nobody waits for would only cost.
//! Generic over the iceoryx2 service flavour: the capture process's scene provider must be
//! `Send` and uses `ipc_threadsafe::Service`; the world and servo use `ipc::Service`. Both
//! flavours meet in the same shared memory.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;

use crate::sim::SimError;
use crate::wire::sim::{SimCommandMessage, SimWorldMessage};

/// Name of a rig's world-state service.
pub fn world_service_name(rig: &str) -> String {
    format!("ocellus/{rig}/sim/world")
}

/// Name of a rig's command service.
pub fn command_service_name(rig: &str) -> String {
    format!("ocellus/{rig}/sim/command")
}

/// Subscribers the world service admits (up to 8 cameras, servos, tests).
pub const WORLD_MAX_SUBSCRIBERS: usize = 16;
/// World states a subscriber buffers (64 ms at 1 kHz: more than a camera period).
pub const WORLD_BUFFER: usize = 64;
/// Command senders (one per servo loop or vehicle).
pub const COMMAND_MAX_PUBLISHERS: usize = 8;
/// Commands the world buffers between two steps.
pub const COMMAND_BUFFER: usize = 32;

fn err<'a, E: std::error::Error + Send + Sync + 'static>(
    service: &'a str,
    operation: &'static str,
) -> impl FnOnce(E) -> SimError + use<'a, E> {
    let f = ocellus_capture::ipc::IpcError::on(service, operation);
    move |e| SimError::Ipc(f(e))
}

/// One of the sim's two message types and how its service is opened (the limits above).
pub trait SimTopic: Copy + std::fmt::Debug + ZeroCopySend + 'static {
    /// What the ports are called in `Debug` output.
    const PORTS: (&'static str, &'static str);
    /// The rig's service name for this message.
    fn service_name(rig: &str) -> String;
    /// `(max_publishers, max_subscribers, subscriber buffer)`.
    const LIMITS: (usize, usize, usize);
}

impl SimTopic for SimWorldMessage {
    const PORTS: (&'static str, &'static str) = ("WorldPublisher", "WorldSubscriber");
    fn service_name(rig: &str) -> String {
        world_service_name(rig)
    }
    // One world, every camera process, servo and test.
    const LIMITS: (usize, usize, usize) = (1, WORLD_MAX_SUBSCRIBERS, WORLD_BUFFER);
}

impl SimTopic for SimCommandMessage {
    const PORTS: (&'static str, &'static str) = ("CommandPublisher", "CommandSubscriber");
    fn service_name(rig: &str) -> String {
        command_service_name(rig)
    }
    // Every servo loop or vehicle link, one world (and a spare for tests).
    const LIMITS: (usize, usize, usize) = (COMMAND_MAX_PUBLISHERS, 2, COMMAND_BUFFER);
}

type TopicService<S, T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, T, ()>;

fn open<S: Service, T: SimTopic>(
    node: &Node<S>,
    rig: &str,
) -> Result<(TopicService<S, T>, String), SimError> {
    let name = T::service_name(rig);
    let service_name = ServiceName::new(&name).map_err(err(&name, "service name"))?;
    let (publishers, subscribers, buffer) = T::LIMITS;
    let service = ocellus_capture::ipc::open_or_create_patiently(|| {
        node.service_builder(&service_name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .max_publishers(publishers)
            .max_subscribers(subscribers)
            .subscriber_max_buffer_size(buffer)
            .history_size(0)
            .open_or_create()
    })
    .map_err(err(&name, "open_or_create"))?;
    Ok((service, name))
}

/// A sender of one sim topic: [`WorldPublisher`] (the sim world process) or
/// [`CommandPublisher`] (the servo side of the simulated link).
pub struct SimPublisher<S: Service, T: SimTopic> {
    publisher: Publisher<S, T, ()>,
    name: String,
}

/// The world's publisher (the sim world process).
pub type WorldPublisher<S> = SimPublisher<S, SimWorldMessage>;
/// A command sender (the servo side of the simulated link).
pub type CommandPublisher<S> = SimPublisher<S, SimCommandMessage>;

impl<S: Service, T: SimTopic> std::fmt::Debug for SimPublisher<S, T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct(T::PORTS.0)
            .field("service", &self.name)
            .finish()
    }
}

impl<S: Service, T: SimTopic> SimPublisher<S, T> {
    /// Opens (or creates) the rig's service for `T` and a publisher.
    pub fn create(node: &Node<S>, rig: &str) -> Result<Self, SimError> {
        let (service, name) = open::<S, T>(node, rig)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(err(&name, "create publisher"))?;
        Ok(Self { publisher, name })
    }

    /// Publishes one message (copied into the loaned sample; the one heap block per send
    /// is iceoryx2 0.10's own, inside `loan_uninit`).
    pub fn send(&self, msg: &T) -> Result<(), SimError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(err(&self.name, "loan"))?;
        sample
            .write_payload(*msg)
            .send()
            .map_err(err(&self.name, "send"))?;
        Ok(())
    }
}

/// A receiver of one sim topic: [`WorldSubscriber`] (cameras, servo truth, tests) or
/// [`CommandSubscriber`] (the world's command receiver).
pub struct SimSubscriber<S: Service, T: SimTopic> {
    subscriber: Subscriber<S, T, ()>,
    name: String,
}

/// A subscriber to the world state (cameras, servo truth, tests).
pub type WorldSubscriber<S> = SimSubscriber<S, SimWorldMessage>;
/// The world's command receiver.
pub type CommandSubscriber<S> = SimSubscriber<S, SimCommandMessage>;

impl<S: Service, T: SimTopic> std::fmt::Debug for SimSubscriber<S, T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct(T::PORTS.1)
            .field("service", &self.name)
            .finish()
    }
}

impl<S: Service, T: SimTopic> SimSubscriber<S, T> {
    /// Opens (or creates) the rig's service for `T` and a subscriber.
    pub fn create(node: &Node<S>, rig: &str) -> Result<Self, SimError> {
        let (service, name) = open::<S, T>(node, rig)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(err(&name, "create subscriber"))?;
        Ok(Self { subscriber, name })
    }

    /// Calls `f` on every message received since the last call, oldest first, stopping
    /// at the first error `f` returns. Returns how many there were.
    pub fn try_drain(
        &self,
        mut f: impl FnMut(&T) -> Result<(), SimError>,
    ) -> Result<usize, SimError> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(err(&self.name, "receive"))?
        {
            f(sample.payload())?;
            n += 1;
        }
        Ok(n)
    }

    /// Calls `f` on every message received since the last call, oldest first. Returns
    /// how many there were.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> Result<usize, SimError> {
        self.try_drain(|m| {
            f(m);
            Ok(())
        })
    }

    /// The newest message received since the last call, if any (older ones are dropped).
    pub fn latest(&self, out: &mut T) -> Result<bool, SimError> {
        Ok(self.drain(|m| *out = *m)? > 0)
    }
}
