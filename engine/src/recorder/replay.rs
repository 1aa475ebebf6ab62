//! [`Replay`]: a session recording run through the same [`FusionPipeline`] the live stage
//! used (`set_detections` + `fuse`), set by set.
//!
//! The pipeline is rebuilt from the recorded `session.toml` and `calibration.toml`; each
//! record's detections go in with the record's stamp, so the tracker sees exactly what it
//! saw live. The replayed message takes its header (frame index, cameras present, every
//! stage stamp) from the recorded one and its points and bodies from `fuse`: two replays
//! give the same bytes, and a replay matches the live message bit for bit unless the
//! fusion code changed since the recording (which [`ReplayStats::differing_sets`] counts).

use super::format::put_message_full;
use super::{RecordReader, RecordedSet, SessionError, SessionRecording, Tail};
use crate::fusion::pipeline::FusionPipeline;
use crate::wire::TracksMessage;

/// Counters of a replay so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayStats {
    /// Frame sets replayed.
    pub sets: u64,
    /// Sets whose replayed message differs from the recorded live one in any byte of the
    /// points or bodies.
    pub differing_sets: u64,
    /// Record index of the first differing set.
    pub first_difference: Option<u64>,
    /// Largest distance between a replayed and a live position of the same point ID,
    /// calibration units.
    pub max_position_diff: f64,
    /// Frame sets the recorder dropped (gaps in the recording).
    pub recorder_dropped: u64,
}

/// A replay in progress; see the module docs.
pub struct Replay {
    pipeline: FusionPipeline,
    reader: RecordReader,
    set: RecordedSet,
    msg: TracksMessage,
    stats: ReplayStats,
    bytes: (Vec<u8>, Vec<u8>),
}

impl std::fmt::Debug for Replay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Replay")
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Replay {
    /// A replay of `recording` from its first record.
    pub fn new(recording: &SessionRecording) -> Result<Self, SessionError> {
        let pipeline = FusionPipeline::new(recording.cameras(), recording.stage().pipeline.clone())
            .map_err(|source| SessionError::Pipeline {
                path: recording.dir().join(super::SESSION_FILE),
                source,
            })?;
        Ok(Replay {
            pipeline,
            reader: recording.records()?,
            set: RecordedSet::new(recording.cameras().len()),
            msg: TracksMessage::default(),
            stats: ReplayStats::default(),
            bytes: (Vec::new(), Vec::new()),
        })
    }

    /// Replays the next record: `Some((recorded, replayed))`, `None` at the end (then
    /// [`Replay::tail`] says how the recording ended).
    pub fn next_set(&mut self) -> Result<Option<(&RecordedSet, &TracksMessage)>, SessionError> {
        if !self.reader.next_set(&mut self.set)? {
            return Ok(None);
        }
        let live = &self.set.live;
        self.msg.magic = live.magic;
        self.msg.version = live.version;
        self.msg.frame_index = live.frame_index;
        self.msg.stamps = live.stamps;
        self.msg.cameras_present = live.cameras_present;
        self.msg.reserved = live.reserved;
        let fused = self
            .pipeline
            .set_detections(&self.set.detections)
            .and_then(|()| self.pipeline.fuse(self.set.t_ns, &mut self.msg, || {}));
        if let Err(source) = fused {
            return Err(SessionError::Replay {
                path: self.reader.path().to_owned(),
                record: self.set.record,
                offset: self.set.offset,
                source,
            });
        }
        self.stats.sets += 1;
        self.stats.recorder_dropped += self.set.dropped_before;
        let (a, b) = &mut self.bytes;
        if !same_tracks(&self.msg, live, a, b) {
            self.stats.differing_sets += 1;
            self.stats.first_difference.get_or_insert(self.set.record);
        }
        for p in self.msg.points() {
            if let Some(q) = live.points().iter().find(|q| q.id == p.id) {
                let d = (0..3)
                    .map(|i| (p.position[i] - q.position[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if d > self.stats.max_position_diff || d.is_nan() {
                    self.stats.max_position_diff = d;
                }
            }
        }
        Ok(Some((&self.set, &self.msg)))
    }

    /// Counters so far.
    pub fn stats(&self) -> &ReplayStats {
        &self.stats
    }

    /// How the recording ended, once [`Replay::next_set`] returned `None`.
    pub fn tail(&self) -> Option<&Tail> {
        self.reader.tail()
    }
}

/// Whether `a` and `b` are the same on the wire, byte for byte (header, every stamp,
/// points, bodies); `buf_a` and `buf_b` are scratch buffers.
pub fn same_tracks(
    a: &TracksMessage,
    b: &TracksMessage,
    buf_a: &mut Vec<u8>,
    buf_b: &mut Vec<u8>,
) -> bool {
    buf_a.clear();
    buf_b.clear();
    put_message_full(buf_a, a);
    put_message_full(buf_b, b);
    buf_a == buf_b
}
