//! Frame-set assembly: grouping each camera's frames of one trigger into a set by their
//! mid-exposure stamps.
//!
//! A frame joins the pending set whose reference stamp is within `tolerance_ns` of its own
//! (the reference is the first frame's stamp), else it opens a new set. A set is ready
//! when every camera has delivered, or when every missing camera has already delivered a
//! *later* frame (frames of one camera arrive in order, so the missing one will never
//! come), or when `deadline_ns` has passed since its first frame arrived. A ready set with
//! at least `min_cameras` frames is emitted (complete or partial); one with fewer is
//! dropped and counted. Sets are emitted in stamp order; a frame for a set that was
//! already emitted is late, dropped and counted. Nothing allocates after construction.

use arrayvec::ArrayVec;

/// Most cameras a rig may have.
pub const MAX_CAMERAS: usize = 16;

/// Most sets pending at once; beyond it the oldest is resolved early.
pub const MAX_PENDING: usize = 8;

/// Settings of the assembler.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AssemblyConfig {
    /// Number of cameras.
    pub cameras: usize,
    /// Largest stamp difference within one set, ns. Must exceed the spread of the rig's
    /// trigger offsets and stay below half the trigger period.
    pub tolerance_ns: u64,
    /// How long after a set's first frame arrived to wait for the rest, ns.
    pub deadline_ns: u64,
    /// Fewest frames a set needs to be emitted (≥ 2 to triangulate).
    pub min_cameras: usize,
}

/// Why the assembler settings are invalid.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AssemblyError {
    /// Camera count out of range.
    #[error("frame-set assembly: {cameras} cameras; 2 to {MAX_CAMERAS} are supported")]
    Cameras {
        /// Given count.
        cameras: usize,
    },
    /// `min_cameras` out of range.
    #[error("frame-set assembly: min_cameras = {min_cameras} must be within 1..={cameras}")]
    MinCameras {
        /// Given value.
        min_cameras: usize,
        /// Camera count.
        cameras: usize,
    },
    /// A camera index is out of range.
    #[error("frame-set assembly: camera index {camera} out of range (rig has {cameras})")]
    CameraIndex {
        /// Given index.
        camera: usize,
        /// Camera count.
        cameras: usize,
    },
}

/// A group of frames of one trigger.
#[derive(Debug)]
pub struct FrameSet<T> {
    /// Reference mid-exposure stamp (the earliest frame's), ns.
    pub exposure_ns: u64,
    /// When the set's last frame arrived, ns.
    pub last_arrival_ns: u64,
    /// Frame per camera index, `None` where missing.
    pub frames: [Option<T>; MAX_CAMERAS],
    /// Bit `c` set when camera `c` is present.
    pub present: u32,
}

impl<T> FrameSet<T> {
    /// Number of frames in the set.
    pub fn count(&self) -> usize {
        self.present.count_ones() as usize
    }
}

/// Counters of what the assembler did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AssemblyStats {
    /// Sets emitted with every camera.
    pub complete: u64,
    /// Sets emitted with some cameras missing.
    pub partial: u64,
    /// Sets dropped for having fewer than `min_cameras` frames.
    pub dropped: u64,
    /// Frames that arrived after their set was emitted or dropped.
    pub late_frames: u64,
    /// Frames that replaced an earlier frame of the same camera in the same set.
    pub duplicate_frames: u64,
}

struct Pending<T> {
    set: FrameSet<T>,
    first_arrival_ns: u64,
}

/// Groups frames into sets. `T` is whatever holds a frame (a shared-memory sample, an
/// index into a buffer, …).
pub struct FrameSetAssembler<T> {
    cfg: AssemblyConfig,
    pending: ArrayVec<Pending<T>, MAX_PENDING>,
    /// Newest stamp seen per camera.
    newest_ns: [Option<u64>; MAX_CAMERAS],
    /// Stamp of the newest set emitted or dropped: anything at or before it is late.
    resolved_ns: Option<u64>,
    stats: AssemblyStats,
}

impl<T> FrameSetAssembler<T> {
    /// A new assembler.
    pub fn new(cfg: AssemblyConfig) -> Result<Self, AssemblyError> {
        if cfg.cameras < 2 || cfg.cameras > MAX_CAMERAS {
            return Err(AssemblyError::Cameras {
                cameras: cfg.cameras,
            });
        }
        if cfg.min_cameras == 0 || cfg.min_cameras > cfg.cameras {
            return Err(AssemblyError::MinCameras {
                min_cameras: cfg.min_cameras,
                cameras: cfg.cameras,
            });
        }
        Ok(FrameSetAssembler {
            cfg,
            pending: ArrayVec::new(),
            newest_ns: [None; MAX_CAMERAS],
            resolved_ns: None,
            stats: AssemblyStats::default(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &AssemblyConfig {
        &self.cfg
    }

    /// Counters so far.
    pub fn stats(&self) -> AssemblyStats {
        self.stats
    }

    /// Adds camera `camera`'s frame with mid-exposure `exposure_ns`, arrived at `now_ns`.
    /// Returns `false` (and drops `item`) when the frame is late.
    pub fn push(
        &mut self,
        camera: usize,
        exposure_ns: u64,
        now_ns: u64,
        item: T,
    ) -> Result<bool, AssemblyError> {
        if camera >= self.cfg.cameras {
            return Err(AssemblyError::CameraIndex {
                camera,
                cameras: self.cfg.cameras,
            });
        }
        self.newest_ns[camera] =
            Some(self.newest_ns[camera].map_or(exposure_ns, |n| n.max(exposure_ns)));
        if let Some(r) = self.resolved_ns
            && exposure_ns <= r + self.cfg.tolerance_ns
        {
            self.stats.late_frames += 1;
            return Ok(false);
        }
        let tol = self.cfg.tolerance_ns;
        if let Some(p) = self
            .pending
            .iter_mut()
            .find(|p| p.set.exposure_ns.abs_diff(exposure_ns) <= tol)
        {
            if p.set.frames[camera].is_some() {
                self.stats.duplicate_frames += 1;
            }
            p.set.frames[camera] = Some(item);
            p.set.present |= 1 << camera;
            p.set.last_arrival_ns = p.set.last_arrival_ns.max(now_ns);
            p.set.exposure_ns = p.set.exposure_ns.min(exposure_ns);
            return Ok(true);
        }
        if self.pending.is_full() {
            // Resolve the oldest now; its frames are as good as they will get.
            let oldest = self.oldest_index();
            let p = self.pending.remove(oldest);
            self.resolve(p.set);
        }
        let mut frames: [Option<T>; MAX_CAMERAS] = std::array::from_fn(|_| None);
        frames[camera] = Some(item);
        self.pending.push(Pending {
            set: FrameSet {
                exposure_ns,
                last_arrival_ns: now_ns,
                frames,
                present: 1 << camera,
            },
            first_arrival_ns: now_ns,
        });
        Ok(true)
    }

    fn oldest_index(&self) -> usize {
        let mut best = 0;
        for (i, p) in self.pending.iter().enumerate() {
            if p.set.exposure_ns < self.pending[best].set.exposure_ns {
                best = i;
            }
        }
        best
    }

    fn ready(&self, p: &Pending<T>, now_ns: u64) -> bool {
        if now_ns >= p.first_arrival_ns.saturating_add(self.cfg.deadline_ns) {
            return true;
        }
        (0..self.cfg.cameras).all(|c| {
            p.set.present & (1 << c) != 0
                || self.newest_ns[c].is_some_and(|n| n > p.set.exposure_ns + self.cfg.tolerance_ns)
        })
    }

    /// Counts a set as emitted or dropped; returns it when it is to be emitted.
    fn resolve(&mut self, set: FrameSet<T>) -> Option<FrameSet<T>> {
        self.resolved_ns = Some(
            self.resolved_ns
                .map_or(set.exposure_ns, |r| r.max(set.exposure_ns)),
        );
        let n = set.count();
        if n == self.cfg.cameras {
            self.stats.complete += 1;
            Some(set)
        } else if n >= self.cfg.min_cameras {
            self.stats.partial += 1;
            Some(set)
        } else {
            self.stats.dropped += 1;
            None
        }
    }

    /// The next set that is ready at `now_ns`, oldest first, or `None`. Call until it
    /// returns `None` after every push and on every deadline wake-up.
    pub fn poll(&mut self, now_ns: u64) -> Option<FrameSet<T>> {
        loop {
            if self.pending.is_empty() {
                return None;
            }
            let oldest = self.oldest_index();
            if !self.ready(&self.pending[oldest], now_ns) {
                // A newer set may be complete already, but emitting it would make the
                // older one late; the older one becomes ready by its deadline at worst.
                return None;
            }
            let p = self.pending.remove(oldest);
            if let Some(set) = self.resolve(p.set) {
                return Some(set);
            }
        }
    }

    /// When the oldest pending set's deadline expires, if any (for the wake-up timeout).
    pub fn next_deadline_ns(&self) -> Option<u64> {
        self.pending
            .iter()
            .map(|p| p.first_arrival_ns.saturating_add(self.cfg.deadline_ns))
            .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn asm(cameras: usize) -> FrameSetAssembler<(usize, u64)> {
        FrameSetAssembler::new(AssemblyConfig {
            cameras,
            tolerance_ns: 2 * MS,
            deadline_ns: 15 * MS,
            min_cameras: 2,
        })
        .unwrap()
    }

    #[test]
    fn complete_sets_come_out_as_soon_as_the_last_frame_arrives() {
        let mut a = asm(3);
        let t0 = 1000 * MS;
        // Offsets 0, 0.3 ms, 0.6 ms; arrivals 2 ms later.
        for c in 0..2 {
            a.push(c, t0 + c as u64 * 300_000, t0 + 2 * MS, (c, 0))
                .unwrap();
            assert!(a.poll(t0 + 2 * MS).is_none());
        }
        a.push(2, t0 + 600_000, t0 + 3 * MS, (2, 0)).unwrap();
        let s = a.poll(t0 + 3 * MS).unwrap();
        assert_eq!(s.count(), 3);
        assert_eq!(s.exposure_ns, t0);
        assert_eq!(s.frames[1], Some((1, 0)));
        assert!(a.poll(t0 + 3 * MS).is_none());
        assert_eq!(a.stats().complete, 1);
    }

    #[test]
    fn a_missing_camera_gives_a_partial_set_once_its_next_frame_arrives() {
        let mut a = asm(3);
        let t0 = 1000 * MS;
        a.push(0, t0, t0 + MS, (0, 0)).unwrap();
        a.push(1, t0, t0 + MS, (1, 0)).unwrap();
        assert!(a.poll(t0 + MS).is_none());
        // Camera 2 skips trigger 0 and delivers trigger 1.
        a.push(2, t0 + 10 * MS, t0 + 11 * MS, (2, 1)).unwrap();
        let s = a.poll(t0 + 11 * MS).unwrap();
        assert_eq!(s.present, 0b011);
        assert_eq!(a.stats().partial, 1);
        // Its frame of trigger 0, arriving now, is late.
        assert!(!a.push(2, t0, t0 + 12 * MS, (2, 0)).unwrap());
        assert_eq!(a.stats().late_frames, 1);
    }

    #[test]
    fn a_vanished_camera_is_resolved_by_the_deadline() {
        let mut a = asm(3);
        let t0 = 1000 * MS;
        a.push(0, t0, t0 + MS, (0, 0)).unwrap();
        a.push(1, t0, t0 + MS, (1, 0)).unwrap();
        assert!(a.poll(t0 + 10 * MS).is_none());
        assert_eq!(a.next_deadline_ns(), Some(t0 + 16 * MS));
        let s = a.poll(t0 + 16 * MS).unwrap();
        assert_eq!(s.count(), 2);
    }

    #[test]
    fn a_set_with_one_camera_is_dropped() {
        let mut a = asm(3);
        let t0 = 1000 * MS;
        a.push(0, t0, t0 + MS, (0, 0)).unwrap();
        assert!(a.poll(t0 + 20 * MS).is_none());
        assert_eq!(a.stats().dropped, 1);
    }

    #[test]
    fn sets_come_out_in_stamp_order_even_when_a_newer_one_completes_first() {
        let mut a = asm(2);
        let t0 = 1000 * MS;
        a.push(0, t0, t0 + MS, (0, 0)).unwrap();
        a.push(0, t0 + 10 * MS, t0 + 11 * MS, (0, 1)).unwrap();
        a.push(1, t0 + 10 * MS, t0 + 11 * MS, (1, 1)).unwrap();
        // Camera 1 has moved past trigger 0: set 0 is resolved (dropped, one frame), then
        // set 1 comes out.
        let s = a.poll(t0 + 11 * MS).unwrap();
        assert_eq!(s.exposure_ns, t0 + 10 * MS);
        assert_eq!(a.stats().dropped, 1);
    }

    #[test]
    fn bad_settings_and_indices_are_errors() {
        let cfg = AssemblyConfig {
            cameras: 1,
            tolerance_ns: 1,
            deadline_ns: 1,
            min_cameras: 1,
        };
        assert!(FrameSetAssembler::<()>::new(cfg).is_err());
        let cfg = AssemblyConfig {
            cameras: 3,
            min_cameras: 4,
            ..cfg
        };
        assert!(FrameSetAssembler::<()>::new(cfg).is_err());
        let mut a = asm(2);
        assert!(a.push(2, 0, 0, (0, 0)).is_err());
    }

    #[test]
    fn long_runs_with_random_delays_lose_nothing() {
        // 4 cameras at 100 Hz, offsets up to 0.9 ms, arrival jitter up to 4 ms, frames
        // pushed in arrival order: every trigger must come out complete.
        let mut a: FrameSetAssembler<(usize, u64)> = FrameSetAssembler::new(AssemblyConfig {
            cameras: 4,
            tolerance_ns: 2 * MS,
            deadline_ns: 30 * MS,
            min_cameras: 2,
        })
        .unwrap();
        let mut rng = ocellus_testkit::Rng::lcg(12345);
        let mut rnd = |m: u64| rng.below(m as usize) as u64;
        let mut events = Vec::new();
        for k in 0..500u64 {
            for c in 0..4usize {
                let exp = 1000 * MS + k * 10 * MS + c as u64 * 300_000;
                events.push((exp + MS + rnd(4 * MS), c, exp, k));
            }
        }
        events.sort();
        let mut out = Vec::new();
        for (arr, c, exp, k) in events {
            a.push(c, exp, arr, (c, k)).unwrap();
            while let Some(s) = a.poll(arr) {
                out.push(s);
            }
        }
        while let Some(s) = a.poll(u64::MAX) {
            out.push(s);
        }
        assert_eq!(out.len(), 500);
        assert!(out.iter().all(|s| s.count() == 4));
        assert!(out.windows(2).all(|w| w[0].exposure_ns < w[1].exposure_ns));
        for s in &out {
            let k = s.frames[0].unwrap().1;
            assert!(s.frames.iter().flatten().all(|f| f.1 == k));
        }
    }
}
