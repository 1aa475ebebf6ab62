//! [`SimScene`]: the synthetic cameras' view of the sim world. A [`SceneProvider`] that
//! subscribes to `ocellus/<rig>/sim/world`, keeps the last [`HISTORY`] world states and
//! answers "where are the markers at `t_ns`" by linear interpolation between the two
//! states around `t_ns`, so motion blur and per-camera trigger offsets see the motion the
//! world integrated, with no extra latency.
//!
//! A camera renders a frame only after its exposure ended plus the readout latency, so
//! the states around its exposure have normally arrived; when the world has fallen behind
//! (a stalled sim process) the newest state is held and the frame is counted as `held`.

use std::sync::Mutex;

use iceoryx2::prelude::*;
use nalgebra::Point3;
use ocellus_capture::synthetic::{Colour, Marker, SceneProvider};

use crate::sim::SimError;
use crate::sim::service::WorldSubscriber;
use crate::wire::sim::{
    SIM_COLOUR_OFF, SIM_COLOUR_RED, SIM_MAX_MARKERS, SimMarker, SimWorldMessage,
};

/// World states kept (128 ms at 1 kHz).
pub const HISTORY: usize = 128;

/// How long a query past the newest state waits for the world to catch up, ns. A real
/// camera images the world at its exposure time whatever happens; a simulated one must
/// wait until the (possibly stalled) sim process has integrated that far, else it would
/// render a stale world. Past this bound the newest state is held and counted.
pub const CATCH_UP_WAIT_NS: u64 = 50_000_000;

/// A query answered from a state older than this is counted as `held`.
pub const HOLD_TOLERANCE_NS: u64 = 1_000_000;

/// Counters of a [`SimScene`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimSceneStats {
    /// World states received.
    pub states: u64,
    /// Scene queries answered by interpolation.
    pub interpolated: u64,
    /// Queries past the newest state by more than [`HOLD_TOLERANCE_NS`] (world behind).
    pub held: u64,
    /// Queries before any world state had arrived (nothing rendered).
    pub empty: u64,
    /// Receive errors (logged; the history is kept).
    pub errors: u64,
}

#[derive(Clone, Copy)]
struct Snapshot {
    stamp_ns: u64,
    n: usize,
    markers: [SimMarker; SIM_MAX_MARKERS],
}

struct Inner {
    subscriber: WorldSubscriber<ipc_threadsafe::Service>,
    ring: Vec<Snapshot>,
    /// Index of the oldest snapshot; `len` valid ones follow (wrapping).
    head: usize,
    len: usize,
    stats: SimSceneStats,
    _node: Node<ipc_threadsafe::Service>,
}

impl Inner {
    fn at(&self, i: usize) -> &Snapshot {
        &self.ring[(self.head + i) % HISTORY]
    }

    fn pull(&mut self) {
        let Inner {
            subscriber,
            ring,
            head,
            len,
            stats,
            ..
        } = self;
        let result = subscriber.drain(|m| {
            stats.states += 1;
            Inner::push_into(ring, head, len, m);
        });
        if let Err(e) = result {
            self.stats.errors += 1;
            tracing::warn!(error = %e, "sim scene: receiving the world state failed");
        }
    }

    /// Appends a state (copied into the oldest slot once the ring is full). A stamp not
    /// newer than the newest (a restarted world) is ignored: time stays monotonic.
    fn push_into(ring: &mut [Snapshot], head: &mut usize, len: &mut usize, m: &SimWorldMessage) {
        if *len > 0 && m.stamp_ns <= ring[(*head + *len - 1) % HISTORY].stamp_ns {
            return;
        }
        let slot = if *len == HISTORY {
            let s = *head;
            *head = (*head + 1) % HISTORY;
            s
        } else {
            *len += 1;
            (*head + *len - 1) % HISTORY
        };
        let s = &mut ring[slot];
        s.stamp_ns = m.stamp_ns;
        s.n = m.markers().len();
        s.markers[..s.n].copy_from_slice(m.markers());
    }
}

/// The sim world as a [`SceneProvider`] (see the module docs).
pub struct SimScene {
    inner: Mutex<Inner>,
}

impl std::fmt::Debug for SimScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimScene")
            .field("stats", &self.stats())
            .finish()
    }
}

fn to_marker(m: &SimMarker, p: [f64; 3]) -> Marker {
    Marker {
        position_world_m: Point3::from(p),
        radius_m: m.radius_m,
        colour: match m.colour {
            SIM_COLOUR_RED => Colour::RED,
            SIM_COLOUR_OFF => Colour::grey(0.0),
            _ => Colour::WHITE,
        },
    }
}

impl SimScene {
    /// Subscribes to the world of rig `rig` through a node of its own with `config`.
    pub fn connect(config: &iceoryx2::config::Config, rig: &str) -> Result<Self, SimError> {
        ocellus_capture::transport::quiet_global_config();
        let node = NodeBuilder::new()
            .config(config)
            .create::<ipc_threadsafe::Service>()
            .map_err(ocellus_capture::ipc::IpcError::on(
                &crate::sim::service::world_service_name(rig),
                "create node",
            ))?;
        let subscriber = WorldSubscriber::create(&node, rig)?;
        let empty = Snapshot {
            stamp_ns: 0,
            n: 0,
            markers: [SimMarker::default(); SIM_MAX_MARKERS],
        };
        Ok(SimScene {
            inner: Mutex::new(Inner {
                subscriber,
                ring: vec![empty; HISTORY],
                head: 0,
                len: 0,
                stats: SimSceneStats::default(),
                _node: node,
            }),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> SimSceneStats {
        match self.inner.lock() {
            Ok(g) => g.stats,
            Err(p) => p.into_inner().stats,
        }
    }
}

impl SceneProvider for SimScene {
    fn markers_at(&self, t_ns: u64, out: &mut Vec<Marker>) {
        out.clear();
        let mut g = match self.inner.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        g.pull();
        if g.len == 0 {
            g.stats.empty += 1;
            return;
        }
        if g.at(g.len - 1).stamp_ns < t_ns {
            let deadline = ocellus_clock::monotonic_ns() + CATCH_UP_WAIT_NS;
            while g.at(g.len - 1).stamp_ns < t_ns && ocellus_clock::monotonic_ns() < deadline {
                std::thread::sleep(std::time::Duration::from_micros(200));
                g.pull();
            }
        }
        let newest = g.at(g.len - 1);
        if t_ns >= newest.stamp_ns {
            let held = t_ns - newest.stamp_ns > HOLD_TOLERANCE_NS;
            out.extend(
                newest.markers[..newest.n]
                    .iter()
                    .map(|m| to_marker(m, m.position_m)),
            );
            if held {
                g.stats.held += 1;
            } else {
                g.stats.interpolated += 1;
            }
            return;
        }
        // The first state after t (binary search over the ring's time order).
        let (mut lo, mut hi) = (0usize, g.len - 1);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if g.at(mid).stamp_ns > t_ns {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        if lo == 0 {
            // Older than the history: the oldest state is the best there is.
            g.stats.held += 1;
            let b = g.at(0);
            out.extend(b.markers[..b.n].iter().map(|m| to_marker(m, m.position_m)));
            return;
        }
        let (a, b) = (g.at(lo - 1), g.at(lo));
        let span = (b.stamp_ns - a.stamp_ns) as f64;
        let w = (t_ns - a.stamp_ns) as f64 / span;
        if a.n == b.n {
            for (ma, mb) in a.markers[..a.n].iter().zip(&b.markers[..b.n]) {
                let p =
                    [0, 1, 2].map(|k| ma.position_m[k] + w * (mb.position_m[k] - ma.position_m[k]));
                // Position between the states, colour of the state at or before `t`: a
                // light that switched on at state `b` is dark until `b`'s stamp.
                out.push(to_marker(ma, p));
            }
        } else {
            let s = if w < 0.5 { a } else { b };
            out.extend(s.markers[..s.n].iter().map(|m| to_marker(m, m.position_m)));
        }
        g.stats.interpolated += 1;
    }
}
