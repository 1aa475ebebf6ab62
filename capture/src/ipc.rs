//! [`IpcError`]: a failed iceoryx2 call, the one error type every crate of Ocellus uses at
//! its iceoryx2 seams (frame transport, fusion stage, tracks clients, the sim world).
//!
//! It names the service and what was attempted, and keeps iceoryx2's own error as its
//! [`source`](std::error::Error::source) (typed, not flattened to a string), so `main`
//! prints the whole chain:
//!
//! ```text
//! Error: iceoryx2 open_or_create frame service failed on service "ocellus/lab/cam/c0/frames"
//!
//! Caused by:
//!     ServiceInCorruptedState
//! ```

use std::error::Error;

/// An iceoryx2 operation that failed on a service.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 {operation} failed on service {service:?}")]
pub struct IpcError {
    /// The service name (or, before a service exists, what is being set up: a node's
    /// iceoryx2 prefix, a WaitSet's rig).
    pub service: String,
    /// What was attempted (`"open_or_create"`, `"send"`, `"create WaitSet"`, …).
    pub operation: &'static str,
    /// iceoryx2's error.
    #[source]
    pub source: Box<dyn Error + Send + Sync>,
}

impl IpcError {
    /// `operation` on `service` failed with `source`.
    pub fn new(
        service: impl Into<String>,
        operation: &'static str,
        source: impl Error + Send + Sync + 'static,
    ) -> Self {
        IpcError {
            service: service.into(),
            operation,
            source: Box::new(source),
        }
    }

    /// A `map_err` adaptor: `.map_err(IpcError::on(&name, "send"))?` (with `?` converting
    /// into any error that has `#[from] IpcError`). It borrows the name and copies it only
    /// when there is an error: the success path of a per-frame call allocates nothing.
    pub fn on<'a, E: Error + Send + Sync + 'static>(
        service: &'a str,
        operation: &'static str,
    ) -> impl FnOnce(E) -> IpcError + use<'a, E> {
        move |e| IpcError::new(service, operation, e)
    }
}

/// How long [`open_or_create_patiently`] keeps trying while another process is still
/// creating the service. The creator holds a service "in creation" until it has written
/// and `fsync`ed the service's description under `/tmp/iceoryx2` (iceoryx2 0.10,
/// `StaticStorage::unlock`). On a disk busy with writeback that fsync is slow: 0.15–0.36 s
/// here while 6 GB were being written, and more on a slower disk. With 3 s of patience one
/// start in three of `tests/run_servo.rs` once failed on a loaded machine with the sim
/// world's service "hanging in creation" (a slow fsync is the likely cause; it was not
/// caught in the act). A creator that crashed half-way is reported after this long.
pub const CREATION_PATIENCE: std::time::Duration = std::time::Duration::from_secs(15);

/// An iceoryx2 open-or-create error that says "another process is creating this service
/// right now" (retry), as opposed to a real refusal (wrong type, permissions, limits).
pub trait InCreation {
    /// Whether the service was caught half-made by another process.
    fn in_creation(&self) -> bool;
}

impl InCreation
    for iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError
{
    fn in_creation(&self) -> bool {
        use iceoryx2::service::builder::publish_subscribe::{
            PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
            PublishSubscribeOpenOrCreateError as E,
        };
        matches!(
            self,
            E::SystemInFlux
                | E::PublishSubscribeOpenError(O::HangsInCreation)
                | E::PublishSubscribeCreateError(
                    C::HangsInCreation | C::IsBeingCreatedByAnotherInstance
                )
        )
    }
}

impl InCreation for iceoryx2::service::builder::event::EventOpenOrCreateError {
    fn in_creation(&self) -> bool {
        use iceoryx2::service::builder::event::{
            EventCreateError as C, EventOpenError as O, EventOpenOrCreateError as E,
        };
        matches!(
            self,
            E::SystemInFlux
                | E::EventOpenError(O::HangsInCreation)
                | E::EventCreateError(C::IsBeingCreatedByAnotherInstance)
        )
    }
}

/// Runs `attempt` (a service builder's `open_or_create`) again while it fails only because
/// another process is creating the same service at that moment, for up to
/// [`CREATION_PATIENCE`]. iceoryx2 0.10 opens a half-made service's type definition
/// without waiting and reports `HangsInCreation` at once, so processes of one rig that
/// start together (the sim world and a servo, two cameras) would otherwise fail at random
/// on a loaded machine.
pub fn open_or_create_patiently<T, E: InCreation>(
    mut attempt: impl FnMut() -> Result<T, E>,
) -> Result<T, E> {
    let deadline = std::time::Instant::now() + CREATION_PATIENCE;
    loop {
        match attempt() {
            Err(e) if e.in_creation() && std::time::Instant::now() < deadline => {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            other => return other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Flaky(bool);
    impl InCreation for Flaky {
        fn in_creation(&self) -> bool {
            self.0
        }
    }

    #[test]
    fn retries_only_while_another_process_is_creating_the_service() {
        let mut calls = 0;
        let r: Result<u32, Flaky> = open_or_create_patiently(|| {
            calls += 1;
            if calls < 3 { Err(Flaky(true)) } else { Ok(7) }
        });
        assert!(matches!(r, Ok(7)));
        assert_eq!(calls, 3);
        let mut calls = 0;
        let r: Result<u32, Flaky> = open_or_create_patiently(|| {
            calls += 1;
            Err(Flaky(false))
        });
        assert!(r.is_err());
        assert_eq!(calls, 1, "a real refusal is not retried");
    }

    #[test]
    fn names_the_service_and_keeps_the_cause_as_source() {
        let cause = std::io::Error::other("no space");
        let e = IpcError::on("ocellus/r/tracks", "loan")(cause);
        assert_eq!(
            e.to_string(),
            "iceoryx2 loan failed on service \"ocellus/r/tracks\""
        );
        assert_eq!(
            e.source().map(|s| s.to_string()).as_deref(),
            Some("no space")
        );
    }
}
