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

fn err<E: std::error::Error + Send + Sync + 'static>(
    service: &str,
    operation: &'static str,
) -> impl FnOnce(E) -> SimError + use<E> {
    let f = ocellus_capture::ipc::IpcError::on(service, operation);
    move |e| SimError::Ipc(f(e))
}

type WorldService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, SimWorldMessage, ()>;
type CommandService<S> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, SimCommandMessage, ()>;

fn world_service<S: Service>(node: &Node<S>, rig: &str) -> Result<WorldService<S>, SimError> {
    let name = world_service_name(rig);
    let service_name = ServiceName::new(&name).map_err(err(&name, "service name"))?;
    node.service_builder(&service_name)
        .publish_subscribe::<SimWorldMessage>()
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(WORLD_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(WORLD_BUFFER)
        .history_size(0)
        .open_or_create()
        .map_err(err(&name, "open_or_create"))
}

fn command_service<S: Service>(node: &Node<S>, rig: &str) -> Result<CommandService<S>, SimError> {
    let name = command_service_name(rig);
    let service_name = ServiceName::new(&name).map_err(err(&name, "service name"))?;
    node.service_builder(&service_name)
        .publish_subscribe::<SimCommandMessage>()
        .enable_safe_overflow(true)
        .max_publishers(COMMAND_MAX_PUBLISHERS)
        .max_subscribers(2)
        .subscriber_max_buffer_size(COMMAND_BUFFER)
        .history_size(0)
        .open_or_create()
        .map_err(err(&name, "open_or_create"))
}

/// The world's publisher (the sim world process).
pub struct WorldPublisher<S: Service> {
    publisher: Publisher<S, SimWorldMessage, ()>,
    name: String,
}

impl<S: Service> std::fmt::Debug for WorldPublisher<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldPublisher")
            .field("service", &self.name)
            .finish()
    }
}

impl<S: Service> WorldPublisher<S> {
    /// Opens (or creates) the rig's world service and its publisher.
    pub fn create(node: &Node<S>, rig: &str) -> Result<Self, SimError> {
        let name = world_service_name(rig);
        let publisher = world_service(node, rig)?
            .publisher_builder()
            .create()
            .map_err(err(&name, "create publisher"))?;
        Ok(Self { publisher, name })
    }

    /// Publishes one world state (copied into the loaned sample; no allocation).
    pub fn publish(&self, msg: &SimWorldMessage) -> Result<(), SimError> {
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

/// A subscriber to the world state (cameras, servo truth, tests).
pub struct WorldSubscriber<S: Service> {
    subscriber: Subscriber<S, SimWorldMessage, ()>,
    name: String,
}

impl<S: Service> std::fmt::Debug for WorldSubscriber<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldSubscriber")
            .field("service", &self.name)
            .finish()
    }
}

impl<S: Service> WorldSubscriber<S> {
    /// Opens (or creates) the rig's world service and a subscriber.
    pub fn create(node: &Node<S>, rig: &str) -> Result<Self, SimError> {
        let name = world_service_name(rig);
        let subscriber = world_service(node, rig)?
            .subscriber_builder()
            .create()
            .map_err(err(&name, "create subscriber"))?;
        Ok(Self { subscriber, name })
    }

    /// Calls `f` on every state received since the last call, oldest first. Returns how
    /// many there were.
    pub fn drain(&self, mut f: impl FnMut(&SimWorldMessage)) -> Result<usize, SimError> {
        let mut n = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(err(&self.name, "receive"))?
        {
            f(sample.payload());
            n += 1;
        }
        Ok(n)
    }

    /// The newest state received since the last call, if any (older ones are dropped).
    pub fn latest(&self, out: &mut SimWorldMessage) -> Result<bool, SimError> {
        Ok(self.drain(|m| *out = *m)? > 0)
    }
}

/// A command sender (the servo side of the simulated link).
pub struct CommandPublisher<S: Service> {
    publisher: Publisher<S, SimCommandMessage, ()>,
    name: String,
}

impl<S: Service> std::fmt::Debug for CommandPublisher<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CommandPublisher")
            .field("service", &self.name)
            .finish()
    }
}

impl<S: Service> CommandPublisher<S> {
    /// Opens (or creates) the rig's command service and a publisher.
    pub fn create(node: &Node<S>, rig: &str) -> Result<Self, SimError> {
        let name = command_service_name(rig);
        let publisher = command_service(node, rig)?
            .publisher_builder()
            .create()
            .map_err(err(&name, "create publisher"))?;
        Ok(Self { publisher, name })
    }

    /// Sends one command.
    pub fn send(&self, msg: &SimCommandMessage) -> Result<(), SimError> {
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

/// The world's command receiver.
pub struct CommandSubscriber<S: Service> {
    subscriber: Subscriber<S, SimCommandMessage, ()>,
    name: String,
}

impl<S: Service> std::fmt::Debug for CommandSubscriber<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CommandSubscriber")
            .field("service", &self.name)
            .finish()
    }
}

impl<S: Service> CommandSubscriber<S> {
    /// Opens (or creates) the rig's command service and a subscriber.
    pub fn create(node: &Node<S>, rig: &str) -> Result<Self, SimError> {
        let name = command_service_name(rig);
        let subscriber = command_service(node, rig)?
            .subscriber_builder()
            .create()
            .map_err(err(&name, "create subscriber"))?;
        Ok(Self { subscriber, name })
    }

    /// Calls `f` on every command received since the last call, oldest first.
    pub fn drain(
        &self,
        mut f: impl FnMut(&SimCommandMessage) -> Result<(), SimError>,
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
}
