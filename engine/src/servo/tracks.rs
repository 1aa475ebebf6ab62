//! [`TracksClient`]: a servo's subscription to the fusion stage's `tracks` service.
//!
//! Generic over the iceoryx2 service flavour; `ipc::Service` (the default) is what the
//! servo processes use, `local::Service` serves in-process tests of the fusion stage.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;

use ocellus_capture::ipc::IpcError;

use crate::fusion::stage::{open_tracks_service, tracks_service_name};
use crate::servo::session::SessionError;
use crate::wire::{TRACKS_MAGIC, TRACKS_VERSION, TracksMessage};

/// The newest tracks, polled by a fixed-rate servo loop.
pub struct TracksClient<S: Service = ipc::Service> {
    subscriber: Subscriber<S, TracksMessage, ()>,
    service: String,
    received: std::cell::Cell<u64>,
}

impl<S: Service> std::fmt::Debug for TracksClient<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TracksClient")
            .field("service", &self.service)
            .field("received", &self.received.get())
            .finish()
    }
}

impl<S: Service> TracksClient<S> {
    /// Subscribes to rig `rig`'s tracks.
    pub fn create(node: &Node<S>, rig: &str) -> Result<Self, SessionError> {
        let service = tracks_service_name(rig);
        let subscriber = open_tracks_service(node, rig)?
            .subscriber_builder()
            .create()
            .map_err(IpcError::on(&service, "create subscriber"))?;
        Ok(TracksClient {
            subscriber,
            service,
            received: std::cell::Cell::new(0),
        })
    }

    /// Receives everything new and returns the newest message, if any arrived since the
    /// last call. A message with a foreign magic or version is an error (a mismatched
    /// publisher), never silently used.
    pub fn latest(&self) -> Result<Option<TracksMessage>, SessionError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(IpcError::on(&self.service, "receive"))?
        {
            let m = *sample.payload();
            if m.magic != TRACKS_MAGIC || m.version != TRACKS_VERSION {
                return Err(SessionError::Foreign {
                    service: self.service.clone(),
                    magic: m.magic,
                    version: m.version,
                });
            }
            self.received.set(self.received.get() + 1);
            newest = Some(m);
        }
        Ok(newest)
    }

    /// Messages received so far.
    pub fn received(&self) -> u64 {
        self.received.get()
    }
}
