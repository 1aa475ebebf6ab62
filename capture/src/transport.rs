//! Frame transport over iceoryx2: one publish-subscribe service per camera carrying the
//! pixels as a `[u8]` payload with a [`FrameHeader`] user header, paired with an event service
//! of the same name that is notified after every frame (for `WaitSet`/listener wake-ups).
//!
//! * Names: `ocellus/<rig>/cam/<camera>/frames` ([`frames_service_name`]).
//! * Settings: [`open_frame_services`] is the only place that opens or creates the two
//!   services, with one set of settings for publishers and subscribers alike, so an opener
//!   never asks for more than the creator made.
//! * Memory: the publisher's shared memory is allocated statically
//!   ([`AllocationStrategy::Static`]) with the exact frame size of its [`FrameGeometry`];
//!   nothing of ours allocates per frame. iceoryx2 0.10 itself allocates one small
//!   reference-counted block on the heap per loan (`ChunkMutSharedState::new`, freed when
//!   the sample is sent; `engine/tests/no_allocation.rs` counts it on the sim link's typed
//!   loan, and the frame publisher's slice loan goes through the same constructor).
//! * Overflow: the service overflows safely: a slow subscriber loses its *oldest* buffered
//!   frame and never blocks the camera. [`FrameSubscriber`] hands out the newest frame and
//!   counts the ones it never saw from gaps in the sequence numbers.
//!
//! Everything is generic over the iceoryx2 [`Service`] type: production uses `ipc::Service`
//! across processes, tests `local::Service` or an isolated [`config_with_prefix`].

use core::fmt;
use core::time::Duration;
use std::time::Instant;

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{AllocationStrategy, FileName, SemanticString, ServiceName};
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::Service;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use ocellus_clock::monotonic_ns;

use crate::image::{ImageError, ImageView, PixelFormat};
use crate::ipc::{IpcError, open_or_create_patiently};
use crate::wire::{FRAME_HEADER_MAGIC, FRAME_HEADER_VERSION, FrameHeader};

/// Publishers per frame service: one capture process per camera.
pub const FRAME_MAX_PUBLISHERS: usize = 1;
/// Subscribers per frame service: fusion, recorder, a viewer and a Python client.
pub const FRAME_MAX_SUBSCRIBERS: usize = 4;
/// Frames buffered per subscriber: the newest and the one before it (frame-set assembly may
/// pair a camera's previous frame); older ones are overwritten (safe overflow).
pub const FRAME_SUBSCRIBER_BUFFER: usize = 2;
/// Frames a subscriber may hold at once: frame-set assembly holds a camera's frames of
/// up to three pending sets while draining the newest.
pub const FRAME_SUBSCRIBER_MAX_BORROWED: usize = 4;
/// No history: a late subscriber does not want a stale frame.
pub const FRAME_HISTORY: usize = 0;

/// Everything that can go wrong in the frame transport; each variant names the camera (and
/// the service where there is one).
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A rig or camera name that cannot be part of a service name.
    #[error("invalid {what} name {value:?} for a frame service: {reason}")]
    InvalidName {
        /// `"rig"` or `"camera"`.
        what: &'static str,
        /// The rejected name.
        value: String,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// An iceoryx2 call failed (the service name carries the rig and the camera).
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A frame handed to a publisher does not have the service's geometry.
    #[error(
        "camera {camera:?}, service {service:?}: frame is {got}, the publisher sends {expected}"
    )]
    FrameMismatch {
        /// Camera name.
        camera: String,
        /// Service name.
        service: String,
        /// The publisher's geometry.
        expected: FrameGeometry,
        /// What the frame was.
        got: String,
    },
    /// A received frame's header is not a current Ocellus header or disagrees with its payload.
    #[error("camera {camera:?}, service {service:?}: bad frame header: {reason}")]
    BadHeader {
        /// Camera name.
        camera: String,
        /// Service name.
        service: String,
        /// What is wrong.
        reason: String,
    },
    /// An iceoryx2 configuration value (the file prefix) was rejected.
    #[error("invalid iceoryx2 {what} {value:?}")]
    InvalidConfig {
        /// The setting.
        what: &'static str,
        /// The rejected value.
        value: String,
    },
    /// Creating the iceoryx2 node failed.
    #[error("iceoryx2 node creation failed: {source}")]
    Node {
        /// The iceoryx2 error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// Size and layout of the frames of one camera; the payload of every frame is
/// `stride · height` bytes. A value that exists is valid (non-empty, stride covers a row,
/// payload length fits the header's `u32`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameGeometry {
    width: u32,
    height: u32,
    stride: u32,
    format: PixelFormat,
}

impl FrameGeometry {
    /// Tightly packed rows (`stride = width · bytes_per_pixel`).
    pub fn new(width: u32, height: u32, format: PixelFormat) -> Result<Self, ImageError> {
        let row = u64::from(width) * format.bytes_per_pixel() as u64;
        let stride = u32::try_from(row).map_err(|_| ImageError::InvalidSize {
            width,
            height,
            format,
        })?;
        Self::with_stride(width, height, stride, format)
    }

    /// Rows `stride` bytes apart.
    pub fn with_stride(
        width: u32,
        height: u32,
        stride: u32,
        format: PixelFormat,
    ) -> Result<Self, ImageError> {
        let invalid = ImageError::InvalidSize {
            width,
            height,
            format,
        };
        if width == 0 || height == 0 || (format == PixelFormat::Yuyv && !width.is_multiple_of(2)) {
            return Err(invalid);
        }
        let row_bytes = width as usize * format.bytes_per_pixel();
        if (stride as usize) < row_bytes {
            return Err(ImageError::StrideTooShort {
                stride: stride as usize,
                row_bytes,
            });
        }
        if u32::try_from(u64::from(stride) * u64::from(height)).is_err() {
            return Err(invalid);
        }
        Ok(Self {
            width,
            height,
            stride,
            format,
        })
    }

    /// The geometry of an image view.
    pub fn of_image(image: &ImageView<'_>) -> Result<Self, ImageError> {
        let stride = u32::try_from(image.stride()).map_err(|_| ImageError::InvalidSize {
            width: image.width(),
            height: image.height(),
            format: image.format(),
        })?;
        Self::with_stride(image.width(), image.height(), stride, image.format())
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Bytes from one row to the next.
    pub fn stride(&self) -> u32 {
        self.stride
    }

    /// Pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }

    /// Payload bytes of one frame, `stride · height`.
    pub fn payload_len(&self) -> usize {
        self.stride as usize * self.height as usize
    }
}

impl fmt::Display for FrameGeometry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}x{} {:?} (stride {}, {} bytes)",
            self.width,
            self.height,
            self.format,
            self.stride,
            self.payload_len()
        )
    }
}

/// Longest rig or camera name: 64 characters, so that every service name built from them
/// (`ocellus/<rig>/cam/<camera>/frames` and the like) stays within iceoryx2's 255 bytes.
pub const MAX_NAME_LEN: usize = 64;

fn check_name_part(what: &'static str, value: &str) -> Result<(), TransportError> {
    let reason = if value.is_empty() {
        Some("it is empty")
    } else if value.len() > MAX_NAME_LEN {
        Some("it is longer than 64 characters")
    } else if value.contains('/') {
        Some("it contains '/'")
    } else if !value
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
    {
        Some("only ASCII letters, digits, '_', '-' and '.' are allowed")
    } else {
        None
    };
    match reason {
        Some(reason) => Err(TransportError::InvalidName {
            what,
            value: value.to_owned(),
            reason,
        }),
        None => Ok(()),
    }
}

/// The frame service name of a camera, `ocellus/<rig>/cam/<camera>/frames`; the paired event
/// service has the same name. Names may use ASCII letters, digits, `_`, `-` and `.`.
pub fn frames_service_name(rig: &str, camera: &str) -> Result<String, TransportError> {
    check_name_part("rig", rig)?;
    check_name_part("camera", camera)?;
    Ok(format!("ocellus/{rig}/cam/{camera}/frames"))
}

/// An iceoryx2 configuration whose shared-memory and file names all start with `prefix`, so
/// that services under it never meet services of another prefix (one per test, one per
/// benchmark run). A prefix is a file name fragment such as `"ocellus_test_42_"`.
pub fn config_with_prefix(prefix: &str) -> Result<Config, TransportError> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(prefix.as_bytes()).map_err(|_| TransportError::InvalidConfig {
            what: "global.prefix",
            value: prefix.to_owned(),
        })?;
    Ok(config)
}

/// Creates an iceoryx2 node with `config` and removes the stale resources of dead nodes (a
/// capture process killed with SIGKILL leaves its shared memory behind; the next start frees
/// it here).
pub fn create_node<S: Service>(config: &Config) -> Result<Node<S>, TransportError> {
    quiet_global_config();
    let node = NodeBuilder::new()
        .config(config)
        .create::<S>()
        .map_err(|e| TransportError::Node {
            source: Box::new(e),
        })?;
    let cleanup = node.try_cleanup_dead_nodes();
    tracing::debug!(?cleanup, "iceoryx2 dead-node cleanup");
    remove_stale_service_creations(config, STALE_CREATION_AGE);
    restrict_domain_counter(&config.global.prefix.to_string());
    Ok(node)
}

/// How old a service description still "in creation" must be before
/// [`create_node`] takes it for a dead creator's: creating one takes milliseconds (0.36 s
/// with a slow `fsync` on a busy disk, more on a slower one), and a process of a live run
/// may be creating one at the moment another process starts. (The launcher, once all of
/// its run's processes are gone, removes them at any age.)
pub const STALE_CREATION_AGE: std::time::Duration = std::time::Duration::from_secs(10);

/// Removes the domain's service descriptions that a creator left unfinished, older than
/// `min_age`; returns how many.
///
/// iceoryx2 0.10 writes a service's description (`<root>/services/<prefix><hash>.service`)
/// with mode 0600 and makes it read-only (0400) once the service exists. A process killed
/// in between (a run stopped during start-up, a SIGKILL) leaves the 0600 file, its node
/// never knew the service, so dead-node cleanup does not remove it, and every later open
/// or create of that service in the domain fails with "hangs in creation". The creator
/// is gone once the file is older than any creation takes.
pub fn remove_stale_service_creations(config: &Config, min_age: std::time::Duration) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let prefix = config.global.prefix.to_string();
    let suffix = config
        .global
        .service
        .static_config_storage_suffix
        .to_string();
    let dir = std::path::PathBuf::from(config.global.service_dir().to_string());
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.filter_map(Result::ok) {
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.starts_with(&prefix) || !name.ends_with(&suffix) {
            continue;
        }
        // Not followed: a symlink planted in the directory is not ours to judge.
        let Ok(meta) = e.path().symlink_metadata() else {
            continue;
        };
        let unfinished = meta.is_file() && meta.permissions().mode() & 0o200 != 0;
        let old = meta
            .modified()
            .ok()
            .and_then(|m| m.elapsed().ok())
            .is_some_and(|age| age >= min_age);
        if unfinished && old && std::fs::remove_file(e.path()).is_ok() {
            tracing::warn!(
                file = %e.path().display(),
                "removed an iceoryx2 service description its creator left unfinished \
                 (a process killed while it created the service)"
            );
            removed += 1;
        }
    }
    removed
}

/// Ocellus gives every node its configuration (`Config::default()` with the rig's
/// `[transport]` prefix) and reads no iceoryx2 config file. iceoryx2 still falls back to
/// its global configuration when it cleans up a dead node whose details are gone, and the
/// first such use searches for config files and warns "No config file was loaded" on
/// every `run`. Initialise it once, with iceoryx2's logging held at errors meanwhile.
pub fn quiet_global_config() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        use iceoryx2::prelude::{LogLevel, set_log_level, set_log_level_from_env_or};
        set_log_level(LogLevel::Error);
        let _ = Config::global_config();
        set_log_level_from_env_or(LogLevel::Info);
    });
}

/// iceoryx2 0.10 creates the domain's node counter (`/dev/shm/<prefix>…_node.<version>.
/// global_mgmt`) world-writable (0666), with a predictable name: another user could then
/// corrupt it and stop every later run. Same-user only, like every other file of the
/// domain (best effort: a counter another user made cannot be changed, only reported).
fn restrict_domain_counter(prefix: &str) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    let me = rustix::process::geteuid().as_raw();
    for e in dir.filter_map(Result::ok) {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(prefix) && name.ends_with(".global_mgmt")) {
            continue;
        }
        let Ok(meta) = std::fs::symlink_metadata(e.path()) else {
            continue;
        };
        if !meta.file_type().is_file() {
            continue;
        }
        if meta.uid() != me {
            tracing::warn!(file = %e.path().display(), owner = meta.uid(),
                "the iceoryx2 domain's node counter belongs to another user; use another --iox-prefix");
        } else if meta.mode() & 0o077 != 0 {
            let _ = std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(0o600));
        }
    }
}

/// The pair of services of one camera, opened or created by [`open_frame_services`].
#[derive(Debug)]
pub struct FrameServices<S: Service> {
    camera: String,
    name: String,
    frames: PubSubFactory<S, [u8], FrameHeader>,
    events: EventFactory<S>,
}

impl<S: Service> FrameServices<S> {
    /// Camera name.
    pub fn camera(&self) -> &str {
        &self.camera
    }

    /// Service name (shared by the pub-sub and the event service).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The publish-subscribe service of the frames.
    pub fn frames(&self) -> &PubSubFactory<S, [u8], FrameHeader> {
        &self.frames
    }

    /// The event service notified after every frame.
    pub fn events(&self) -> &EventFactory<S> {
        &self.events
    }

    fn err<E: std::error::Error + Send + Sync + 'static>(
        &self,
        operation: &'static str,
    ) -> impl FnOnce(E) -> TransportError + '_ {
        move |e| IpcError::new(self.name.as_str(), operation, e).into()
    }
}

/// Opens or creates the frame service of `camera` in `rig` and its paired event service, with
/// the one set of settings of this module (the `FRAME_*` constants, safe overflow). Publishers
/// and subscribers both come through here.
pub fn open_frame_services<S: Service>(
    node: &Node<S>,
    rig: &str,
    camera: &str,
) -> Result<FrameServices<S>, TransportError> {
    let name = frames_service_name(rig, camera)?;
    let service_name = ServiceName::new(&name).map_err(IpcError::on(&name, "service name"))?;
    let frames = open_or_create_patiently(|| {
        node.service_builder(&service_name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .enable_safe_overflow(true)
            .max_publishers(FRAME_MAX_PUBLISHERS)
            .max_subscribers(FRAME_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(FRAME_SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(FRAME_SUBSCRIBER_MAX_BORROWED)
            .history_size(FRAME_HISTORY)
            .open_or_create()
    })
    .map_err(IpcError::on(&name, "open_or_create frame service"))?;
    let events = open_or_create_patiently(|| {
        node.service_builder(&service_name)
            .event()
            .max_notifiers(FRAME_MAX_PUBLISHERS)
            .max_listeners(FRAME_MAX_SUBSCRIBERS)
            .open_or_create()
    })
    .map_err(IpcError::on(&name, "open_or_create event service"))?;
    Ok(FrameServices {
        camera: camera.to_owned(),
        name,
        frames,
        events,
    })
}

/// Stamps of one frame that the source knows (the publish stamp is taken at send time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameStamps {
    /// Mid-exposure time, ns of `CLOCK_MONOTONIC`.
    pub exposure_mid_ns: u64,
    /// This camera's offset from the rig's common trigger schedule, signed ns.
    pub trigger_offset_ns: i64,
}

/// Publishes the frames of one camera: static shared memory of the exact frame size, a
/// sequence number per frame, an event notification after each send. Never blocks on a slow
/// subscriber.
#[derive(Debug)]
pub struct FramePublisher<S: Service> {
    camera: String,
    service: String,
    camera_index: u32,
    geometry: FrameGeometry,
    next_sequence: u64,
    publisher: Publisher<S, [u8], FrameHeader>,
    notifier: Notifier<S>,
}

impl<S: Service> FramePublisher<S> {
    /// Opens the services of `camera` in `rig` and creates the publisher for frames of
    /// `geometry`.
    pub fn create(
        node: &Node<S>,
        rig: &str,
        camera: &str,
        camera_index: u32,
        geometry: FrameGeometry,
    ) -> Result<Self, TransportError> {
        let services = open_frame_services(node, rig, camera)?;
        Self::new(&services, camera_index, geometry)
    }

    /// Creates the publisher on opened services.
    pub fn new(
        services: &FrameServices<S>,
        camera_index: u32,
        geometry: FrameGeometry,
    ) -> Result<Self, TransportError> {
        let publisher = services
            .frames
            .publisher_builder()
            .initial_max_slice_len(geometry.payload_len())
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(services.err("create publisher"))?;
        let notifier = services
            .events
            .notifier_builder()
            .create()
            .map_err(services.err("create notifier"))?;
        Ok(Self {
            camera: services.camera.clone(),
            service: services.name.clone(),
            camera_index,
            geometry,
            next_sequence: 0,
            publisher,
            notifier,
        })
    }

    /// Camera name.
    pub fn camera(&self) -> &str {
        &self.camera
    }

    /// The geometry every frame must have.
    pub fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    /// Sequence number the next frame will carry.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence
    }

    fn iox_err<E: std::error::Error + Send + Sync + 'static>(
        &self,
        operation: &'static str,
    ) -> impl FnOnce(E) -> TransportError + '_ {
        move |e| IpcError::new(self.service.as_str(), operation, e).into()
    }

    /// Copies `image` (one copy, straight into shared memory) and publishes it. The image
    /// must have exactly the publisher's geometry, stride included.
    pub fn publish(
        &mut self,
        image: &ImageView<'_>,
        stamps: FrameStamps,
    ) -> Result<FrameHeader, TransportError> {
        let got = FrameGeometry::of_image(image).ok();
        if got != Some(self.geometry) {
            return Err(TransportError::FrameMismatch {
                camera: self.camera.clone(),
                service: self.service.clone(),
                expected: self.geometry,
                got: format!(
                    "{}x{} {:?} (stride {})",
                    image.width(),
                    image.height(),
                    image.format(),
                    image.stride()
                ),
            });
        }
        let len = self.geometry.payload_len();
        let data = image.data();
        let loan = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(self.iox_err("loan"))?;
        let sample = match data.get(..len) {
            Some(pixels) => loan.write_from_slice(pixels),
            // A view may end right after the last pixel of its last row, short of a full
            // stride; pad the rest of the row with zeros (slow path, byte by byte).
            None => loan.write_from_fn(|i| data.get(i).copied().unwrap_or(0)),
        };
        self.send_sample(sample, stamps)
    }

    /// Loans the shared-memory buffer of the next frame so that the source can write the
    /// pixels in place (zero-copy); the buffer starts zeroed. Send it with [`FrameLoan::send`].
    pub fn loan(&mut self) -> Result<FrameLoan<'_, S>, TransportError> {
        let len = self.geometry.payload_len();
        let sample = self
            .publisher
            .loan_slice(len)
            .map_err(self.iox_err("loan"))?;
        Ok(FrameLoan {
            publisher: self,
            sample,
        })
    }

    fn send_sample(
        &mut self,
        mut sample: SampleMut<S, [u8], FrameHeader>,
        stamps: FrameStamps,
    ) -> Result<FrameHeader, TransportError> {
        let g = self.geometry;
        let header = sample.user_header_mut();
        *header = FrameHeader {
            magic: FRAME_HEADER_MAGIC,
            version: FRAME_HEADER_VERSION,
            camera_index: self.camera_index,
            pixel_format: g.format as u32,
            sequence: self.next_sequence,
            width: g.width,
            height: g.height,
            stride: g.stride,
            // Fits: checked by `FrameGeometry::with_stride`.
            payload_len: g.stride * g.height,
            exposure_mid_ns: stamps.exposure_mid_ns,
            publish_ns: monotonic_ns(),
            trigger_offset_ns: stamps.trigger_offset_ns,
            reserved: [0; 2],
        };
        let sent = *header;
        sample.send().map_err(self.iox_err("send"))?;
        self.next_sequence += 1;
        self.notifier.notify().map_err(self.iox_err("notify"))?;
        Ok(sent)
    }
}

/// A loaned frame buffer in shared memory; write the pixels, then [`send`](FrameLoan::send).
/// Dropping it without sending returns the buffer.
#[derive(Debug)]
pub struct FrameLoan<'a, S: Service> {
    publisher: &'a mut FramePublisher<S>,
    sample: SampleMut<S, [u8], FrameHeader>,
}

impl<S: Service> FrameLoan<'_, S> {
    /// The frame's pixel bytes, `stride · height` of them, row `y` at `y · stride`.
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }

    /// Stamps the header (publish stamp = now), sends the frame and notifies the event
    /// service. Returns the header that was sent.
    pub fn send(self, stamps: FrameStamps) -> Result<FrameHeader, TransportError> {
        self.publisher.send_sample(self.sample, stamps)
    }
}

/// Counters of a [`FrameSubscriber`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SubscriberStats {
    /// Frames handed out.
    pub frames: u64,
    /// Frames between consecutive handed-out frames that this subscriber never handed out:
    /// overwritten in its buffer while it was slow, or superseded by a newer frame in
    /// [`FrameSubscriber::receive_latest`]. Counted from sequence-number gaps.
    pub dropped: u64,
    /// Of `dropped`, frames that did arrive but were skipped for a newer one.
    pub superseded: u64,
}

/// A received frame: header and pixels in shared memory, held until dropped.
#[derive(Debug)]
pub struct Frame<S: Service> {
    sample: Sample<S, [u8], FrameHeader>,
}

impl<S: Service> Frame<S> {
    /// The frame's header.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }

    /// The pixel bytes, `stride · height`.
    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }

    /// The pixels as an image view.
    pub fn image(&self) -> Result<ImageView<'_>, ImageError> {
        let h = self.header();
        let format = h.format().ok_or(ImageError::InvalidSize {
            width: h.width,
            height: h.height,
            format: PixelFormat::Gray8,
        })?;
        ImageView::new(self.pixels(), h.width, h.height, h.stride as usize, format)
    }
}

/// Receives the frames of one camera, newest first; never slows the publisher.
#[derive(Debug)]
pub struct FrameSubscriber<S: Service> {
    camera: String,
    service: String,
    subscriber: Subscriber<S, [u8], FrameHeader>,
    listener: Listener<S>,
    // Cells so that receiving takes `&self`: a `WaitSet` keeps the listener borrowed
    // while the owner receives.
    last_sequence: std::cell::Cell<Option<u64>>,
    stats: std::cell::Cell<SubscriberStats>,
}

impl<S: Service> FrameSubscriber<S> {
    /// Opens the services of `camera` in `rig` and creates the subscriber and its listener.
    pub fn create(node: &Node<S>, rig: &str, camera: &str) -> Result<Self, TransportError> {
        let services = open_frame_services(node, rig, camera)?;
        Self::new(&services)
    }

    /// Creates the subscriber and its listener on opened services.
    pub fn new(services: &FrameServices<S>) -> Result<Self, TransportError> {
        let subscriber = services
            .frames
            .subscriber_builder()
            .create()
            .map_err(services.err("create subscriber"))?;
        let listener = services
            .events
            .listener_builder()
            .create()
            .map_err(services.err("create listener"))?;
        Ok(Self {
            camera: services.camera.clone(),
            service: services.name.clone(),
            subscriber,
            listener,
            last_sequence: std::cell::Cell::new(None),
            stats: std::cell::Cell::new(SubscriberStats::default()),
        })
    }

    /// Camera name.
    pub fn camera(&self) -> &str {
        &self.camera
    }

    /// The event listener, to attach to a `WaitSet` (it is woken after every frame).
    pub fn listener(&self) -> &Listener<S> {
        &self.listener
    }

    /// Counters so far.
    pub fn stats(&self) -> SubscriberStats {
        self.stats.get()
    }

    fn iox_err<E: std::error::Error + Send + Sync + 'static>(
        &self,
        operation: &'static str,
    ) -> impl FnOnce(E) -> TransportError + '_ {
        move |e| IpcError::new(self.service.as_str(), operation, e).into()
    }

    /// The newest buffered frame, releasing every older one; `Ok(None)` if nothing new has
    /// arrived. Holds at most one sample while draining, so a caller may keep its previous
    /// frame. Does not wait.
    pub fn receive_latest(&self) -> Result<Option<Frame<S>>, TransportError> {
        let mut latest: Option<Sample<S, [u8], FrameHeader>> = None;
        let mut arrived = 0u64;
        while self
            .subscriber
            .has_samples()
            .map_err(self.iox_err("has_samples"))?
        {
            // Release the older sample before taking the next one.
            drop(latest.take());
            latest = self.subscriber.receive().map_err(self.iox_err("receive"))?;
            arrived += u64::from(latest.is_some());
        }
        let Some(sample) = latest else {
            return Ok(None);
        };
        let header = *sample.user_header();
        if !header.is_current() {
            return Err(self.bad_header(format!(
                "magic {:#010x} version {} (expected {:#010x} version {})",
                header.magic, header.version, FRAME_HEADER_MAGIC, FRAME_HEADER_VERSION
            )));
        }
        if header.payload_len as usize != sample.payload().len() {
            return Err(self.bad_header(format!(
                "payload_len {} but the payload has {} bytes",
                header.payload_len,
                sample.payload().len()
            )));
        }
        let superseded = arrived.saturating_sub(1);
        let mut stats = self.stats.get();
        match self.last_sequence.get() {
            Some(last) if header.sequence > last => {
                let gap = header.sequence - last - 1;
                stats.dropped += gap;
                stats.superseded += superseded.min(gap);
            }
            // First frame, or the publisher restarted its sequence: a new baseline.
            _ => {}
        }
        self.last_sequence.set(Some(header.sequence));
        stats.frames += 1;
        self.stats.set(stats);
        Ok(Some(Frame { sample }))
    }

    /// Like [`receive_latest`](Self::receive_latest), but waits on the event service up to
    /// `timeout` for a frame to arrive. `Ok(None)` on timeout.
    pub fn wait_latest(&self, timeout: Duration) -> Result<Option<Frame<S>>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            // Consume pending notifications first so the wait below sleeps until a new one.
            self.listener
                .try_wait(|_| {})
                .map_err(self.iox_err("listener try_wait"))?;
            if let Some(frame) = self.receive_latest()? {
                return Ok(Some(frame));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            match self.listener.timed_wait(|_| {}, left) {
                // A signal (SIGCONT after a SIGSTOP, …) ended the wait early: look again.
                Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(self.iox_err("listener timed_wait")(e)),
            }
        }
    }

    fn bad_header(&self, reason: String) -> TransportError {
        TransportError::BadHeader {
            camera: self.camera.clone(),
            service: self.service.clone(),
            reason,
        }
    }
}
