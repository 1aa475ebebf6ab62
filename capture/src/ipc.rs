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
    /// into any error that has `#[from] IpcError`).
    pub fn on<E: Error + Send + Sync + 'static>(
        service: &str,
        operation: &'static str,
    ) -> impl FnOnce(E) -> IpcError + use<E> {
        let service = service.to_owned();
        move |e| IpcError::new(service, operation, e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
