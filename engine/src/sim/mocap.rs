//! The demo's world: free markers on smooth paths (three by default, up to
//! [`MAX_FREE_MARKERS`] with `ocellus demo --markers M`) and one rigid body, inside a
//! ~2 m volume centred 1 m above the floor (world z up). The synthetic cameras render it
//! and the accuracy report compares the tracks with it.
//!
//! Time is seconds since the scene epoch (`epoch_ns`, CLOCK_MONOTONIC); every process of
//! a demo run uses the same epoch, so all cameras see the same world.

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use ocellus_capture::synthetic::{Colour, Marker, SceneProvider};

use crate::rig::sim::MocapSettings;
use crate::sim::SimError;
use crate::sim::world::{ENTITY_MOCAP, SimEntity};
use crate::wire::sim::{EntityTruth, SIM_COLOUR_WHITE, SimCommandMessage, SimMarker};

/// Radius of every demo marker, metres: 12.5 mm (25 mm balls, the usual size for a
/// 2–3 m volume; ~2 px in a 640×480 camera 3 m away).
pub const MARKER_RADIUS_M: f64 = 0.0125;

/// Rigid-body marker positions, body frame, metres: four markers with all six pairwise
/// distances at least 22 mm apart from each other (64–215 mm), so labelling is
/// unambiguous.
pub const BODY_MARKERS_M: [[f64; 3]; 4] = [
    [0.0, 0.0, 0.0],
    [0.143, 0.0, 0.0],
    [-0.039, 0.114, 0.0],
    [-0.023, 0.039, 0.045],
];

/// ID of the demo rigid body.
pub const BODY_ID: u32 = 1;

/// The demo rigid body as the tracker takes it (ID [`BODY_ID`], named "wand", markers
/// [`BODY_MARKERS_M`]): what the demo's rig declares, for tests and benches that build a
/// pipeline of the demo scene without a rig file.
pub fn body_config() -> crate::tracker::RigidBodyConfig {
    crate::tracker::RigidBodyConfig {
        id: BODY_ID,
        name: "wand".into(),
        markers: BODY_MARKERS_M.to_vec(),
    }
}

pub use crate::rig::sim::{DEFAULT_FREE_MARKERS, MAX_FREE_MARKERS};

/// Rings of the markers beyond the first three: heights (m) and radius (m). The rings
/// stand around the volume the hands and the body sweep (radius ≤ 0.7 m, z 0.55–1.5 m)
/// and above the gantry's reach (z ≤ 0.45 m), so every marker of the scene keeps ≥ 10 cm
/// from every other at any time (`extra_markers_keep_apart_and_stay_in_view`).
const RING_Z_M: [f64; 3] = [0.72, 1.02, 1.32];
const RING_RADIUS_M: f64 = 0.88;

/// The demo scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoScene {
    /// Scene time zero, ns of CLOCK_MONOTONIC.
    pub epoch_ns: u64,
    /// Free markers, 0..=[`MAX_FREE_MARKERS`].
    pub free_markers: usize,
}

impl DemoScene {
    /// The default scene (three free markers and the body) with time zero at `epoch_ns`.
    pub fn new(epoch_ns: u64) -> Self {
        DemoScene {
            epoch_ns,
            free_markers: DEFAULT_FREE_MARKERS,
        }
    }

    /// The scene with `free_markers` free markers (clamped to [`MAX_FREE_MARKERS`]).
    pub fn with_free_markers(epoch_ns: u64, free_markers: usize) -> Self {
        DemoScene {
            epoch_ns,
            free_markers: free_markers.min(MAX_FREE_MARKERS),
        }
    }

    /// Markers of the scene: the free ones, then the body's.
    pub fn marker_count(&self) -> usize {
        self.free_markers + BODY_MARKERS_M.len()
    }

    fn t(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.epoch_ns) as f64 * 1e-9
    }

    /// Free marker `k` (0..[`DemoScene::free_markers`]) at `t_ns`. The first three:
    /// Lissajous paths of 0.3–0.5 m amplitude, 0.1–0.3 Hz, up to ~0.6 m/s — a hand
    /// waving a marker around. The others: markers on three rings around that volume
    /// (as on people or props standing about), each swaying about its place on the ring
    /// by ±10 cm along it, ±4 cm across and ±8 cm up and down at 0.2–0.9 Hz, up to
    /// ~0.6 m/s, every one on its own phase and frequencies.
    pub fn free_marker(&self, k: usize, t_ns: u64) -> Point3<f64> {
        let t = self.t(t_ns);
        let tau = std::f64::consts::TAU;
        if k >= DEFAULT_FREE_MARKERS {
            return self.ring_marker(k - DEFAULT_FREE_MARKERS, t);
        }
        match k {
            0 => Point3::new(
                0.45 * (tau * 0.11 * t).sin(),
                0.35 * (tau * 0.17 * t + 0.5).sin(),
                1.0 + 0.3 * (tau * 0.13 * t).sin(),
            ),
            1 => Point3::new(
                -0.3 + 0.3 * (tau * 0.23 * t + 1.0).cos(),
                0.3 * (tau * 0.19 * t).sin(),
                0.8 + 0.25 * (tau * 0.29 * t + 2.0).sin(),
            ),
            _ => Point3::new(
                0.35 * (tau * 0.07 * t + 2.0).cos(),
                -0.25 + 0.35 * (tau * 0.13 * t + 1.0).cos(),
                1.2 + 0.3 * (tau * 0.09 * t).cos(),
            ),
        }
    }

    /// Ring marker `e` (the free marker `3 + e`) at scene time `t`, s.
    fn ring_marker(&self, e: usize, t: f64) -> Point3<f64> {
        let tau = std::f64::consts::TAU;
        let extra = self
            .free_markers
            .saturating_sub(DEFAULT_FREE_MARKERS)
            .max(1);
        let rings = RING_Z_M.len();
        // Markers go round-robin over the rings, evenly spaced on each, the rings
        // staggered by a third of a slot.
        let ring = e % rings;
        let on_ring = extra.div_ceil(rings);
        let slot = (e / rings) as f64;
        let angle = tau * (slot + ring as f64 / rings as f64) / on_ring as f64 + 0.3;
        // Frequencies and phases from the marker's index (golden-ratio sequence): no two
        // markers move alike.
        let u = |i: usize| ((e * 3 + i) as f64 * 0.618_033_988_749_895).fract();
        let f = |i: usize| 0.2 + 0.7 * u(i);
        let along = 0.10 * (tau * f(0) * t + tau * u(3)).sin();
        let across = 0.04 * (tau * f(1) * t + tau * u(4)).sin();
        let up = 0.08 * (tau * f(2) * t + tau * u(5)).sin();
        let a = angle + along / RING_RADIUS_M;
        let r = RING_RADIUS_M + across;
        Point3::new(r * a.cos(), r * a.sin(), RING_Z_M[ring] + up)
    }

    /// The rigid body's pose at `t_ns`: `x_world = r_world_body · x_body + t_world_body`.
    pub fn body_pose(&self, t_ns: u64) -> (UnitQuaternion<f64>, Translation3<f64>) {
        let t = self.t(t_ns);
        let tau = std::f64::consts::TAU;
        let position = Vector3::new(
            0.35 * (tau * 0.1 * t).cos(),
            0.35 * (tau * 0.1 * t).sin(),
            1.1 + 0.15 * (tau * 0.2 * t).sin(),
        );
        let r = UnitQuaternion::from_euler_angles(
            0.3 * (tau * 0.15 * t).sin(),
            0.25 * (tau * 0.12 * t + 1.0).sin(),
            0.6 * t,
        );
        (r, Translation3::from(position))
    }

    /// Body marker `k` at `t_ns`, world frame.
    pub fn body_marker(&self, k: usize, t_ns: u64) -> Point3<f64> {
        let (r, t) = self.body_pose(t_ns);
        let m = BODY_MARKERS_M[k.min(BODY_MARKERS_M.len() - 1)];
        t * (r * Point3::new(m[0], m[1], m[2]))
    }

    /// Scene marker `k` (0..[`DemoScene::marker_count`]): the free markers, then the
    /// body's.
    pub fn marker(&self, k: usize, t_ns: u64) -> Point3<f64> {
        if k < self.free_markers {
            self.free_marker(k, t_ns)
        } else {
            self.body_marker(k - self.free_markers, t_ns)
        }
    }
}

impl SceneProvider for DemoScene {
    fn markers_at(&self, t_ns: u64, out: &mut Vec<Marker>) {
        out.clear();
        for k in 0..self.marker_count() {
            out.push(Marker {
                position_world_m: self.marker(k, t_ns),
                radius_m: MARKER_RADIUS_M,
                colour: Colour::WHITE,
            });
        }
    }
}

/// The demo scene as a sim-world entity (`[[sim.entities]] kind = "mocap"`): publishes
/// the same markers, in the same order, as [`DemoScene`]'s analytic rendering, at the
/// world's absolute CLOCK_MONOTONIC time, so the accuracy report's ground truth is the
/// scene itself and not the world's (interpolated) copy of it.
///
/// Truth: the body's pose (`position_m`, `quaternion_wxyz`), its velocity (central
/// difference over ±1 ms) and, in `extra[0..9]`, the first three free markers' positions
/// (zeros for those the scene does not have).
#[derive(Debug, Clone, Copy)]
pub struct MocapEntity {
    scene: DemoScene,
    t_ns: u64,
}

impl MocapEntity {
    /// The entity of `s` in a world that starts at `start_ns`.
    pub fn new(s: &MocapSettings, start_ns: u64) -> Self {
        MocapEntity {
            scene: DemoScene::with_free_markers(s.epoch_ns, s.free_markers),
            t_ns: start_ns,
        }
    }
}

impl SimEntity for MocapEntity {
    fn kind(&self) -> u32 {
        ENTITY_MOCAP
    }

    fn apply(&mut self, _now_ns: u64, command: &SimCommandMessage) -> Result<(), SimError> {
        Err(SimError::Command {
            entity: command.entity,
            reason: format!(
                "the demo's scripted markers take no commands (kind {})",
                command.kind
            ),
        })
    }

    fn step(&mut self, t_ns: u64, _dt_s: f64) {
        self.t_ns = t_ns;
    }

    fn markers(&self, index: u32, out: &mut dyn FnMut(SimMarker)) {
        for k in 0..self.scene.marker_count() {
            out(SimMarker {
                position_m: self.scene.marker(k, self.t_ns).coords.into(),
                radius_m: MARKER_RADIUS_M,
                entity: index,
                colour: SIM_COLOUR_WHITE,
            });
        }
    }

    fn truth(&self, out: &mut EntityTruth) {
        let (r, t) = self.scene.body_pose(self.t_ns);
        let h = 1_000_000;
        let before = self.scene.body_pose(self.t_ns.saturating_sub(h)).1.vector;
        let after = self.scene.body_pose(self.t_ns + h).1.vector;
        let dt = (self.t_ns + h - self.t_ns.saturating_sub(h)) as f64 * 1e-9;
        out.kind = ENTITY_MOCAP;
        out.position_m = t.vector.into();
        out.quaternion_wxyz = [r.w, r.i, r.j, r.k];
        out.velocity_m_s = ((after - before) / dt).into();
        for k in 0..DEFAULT_FREE_MARKERS.min(self.scene.free_markers) {
            let p = self.scene.free_marker(k, self.t_ns);
            out.extra[3 * k..3 * k + 3].copy_from_slice(&[p.x, p.y, p.z]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mocap_entity_publishes_the_scene_itself() {
        let settings = crate::rig::sim::SimSettings {
            rate_hz: 1000.0,
            entities: vec![crate::rig::sim::EntitySettings::Mocap(MocapSettings {
                epoch_ns: 2_000_000_000,
                free_markers: DEFAULT_FREE_MARKERS,
            })],
        };
        let mut w = crate::sim::world::SimWorld::from_settings(&settings, 5_000_000_000).unwrap();
        let scene = DemoScene::new(2_000_000_000);
        let mut expected = Vec::new();
        // The state before the first step is at the world's start too.
        scene.markers_at(5_000_000_000, &mut expected);
        assert_eq!(
            Point3::from(w.message().markers()[0].position_m),
            expected[0].position_world_m
        );
        for t in [5_000_000_000u64, 5_123_456_789, 9_000_000_000] {
            let m = *w.advance_to(t).unwrap();
            scene.markers_at(t, &mut expected);
            assert_eq!(m.markers().len(), expected.len());
            for (a, b) in m.markers().iter().zip(&expected) {
                assert_eq!(Point3::from(a.position_m), b.position_world_m);
                assert_eq!(a.radius_m, b.radius_m);
                assert_eq!(a.colour, SIM_COLOUR_WHITE);
            }
            let e = m.entities()[0];
            assert_eq!(e.kind, ENTITY_MOCAP);
            assert_eq!(Vector3::from(e.position_m), scene.body_pose(t).1.vector);
            assert_eq!(e.extra[3], scene.free_marker(1, t).x);
        }
        let c = SimCommandMessage::default();
        assert!(w.apply(0, &c).is_err());
    }

    #[test]
    fn extra_markers_keep_apart_and_stay_in_view() {
        use crate::sim::cameras::{HEIGHT, WIDTH, demo_cameras};
        let cameras = demo_cameras(4).unwrap();
        for m in [4, 10, 30, MAX_FREE_MARKERS] {
            let s = DemoScene::with_free_markers(0, m);
            assert_eq!(s.marker_count(), m + BODY_MARKERS_M.len());
            let mut v = Vec::new();
            let mut before = Vec::new();
            let mut closest = f64::MAX;
            let mut fastest = 0.0f64;
            // A minute of the scene at 100 Hz.
            for f in 0..6000u64 {
                s.markers_at(f * 10_000_000, &mut v);
                assert_eq!(v.len(), s.marker_count());
                for (i, a) in v.iter().enumerate().take(m).skip(DEFAULT_FREE_MARKERS) {
                    let p = a.position_world_m;
                    // Above the gantry's reach and its tool plate (z <= 0.7 m within
                    // 0.6 m of the axis), inside the volume.
                    assert!(
                        p.z > 0.6 && p.z < 1.45 && p.coords.xy().norm() < 0.95,
                        "{p:?}"
                    );
                    for (j, b) in v.iter().enumerate() {
                        if j != i {
                            closest = closest.min((p - b.position_world_m).norm());
                        }
                    }
                    for cam in &cameras {
                        let px = cam.project(&p).unwrap();
                        assert!(
                            px.x > 10.0
                                && px.x < f64::from(WIDTH) - 10.0
                                && px.y > 10.0
                                && px.y < f64::from(HEIGHT) - 10.0,
                            "marker {i} at {p:?} leaves {} ({px:?})",
                            cam.name()
                        );
                    }
                    if let Some(b) = before.get(i) {
                        let b: &Marker = b;
                        fastest = fastest.max((p - b.position_world_m).norm() / 0.01);
                    }
                }
                std::mem::swap(&mut v, &mut before);
            }
            assert!(closest > 0.1, "{m} markers: {closest} m");
            assert!(fastest < 1.0 && fastest > 0.2, "{m} markers: {fastest} m/s");
        }
        // The first three are the default scene's.
        let d = DemoScene::new(7);
        let s = DemoScene::with_free_markers(7, 30);
        for k in 0..3 {
            assert_eq!(d.marker(k, 3_000_000_000), s.marker(k, 3_000_000_000));
        }
        assert_eq!(d.marker(3, 5), s.marker(30, 5));
        assert_eq!(
            DemoScene::with_free_markers(0, 500).free_markers,
            MAX_FREE_MARKERS
        );
    }

    #[test]
    fn body_distances_are_distinct_and_the_scene_stays_in_the_volume() {
        let mut d = Vec::new();
        for (i, a) in BODY_MARKERS_M.iter().enumerate() {
            for b in &BODY_MARKERS_M[i + 1..] {
                d.push((Vector3::from(*a) - Vector3::from(*b)).norm());
            }
        }
        d.sort_by(f64::total_cmp);
        assert!(d.windows(2).all(|w| w[1] - w[0] > 0.02), "{d:?}");
        let s = DemoScene::new(0);
        let mut v = Vec::new();
        for k in 0..2000u64 {
            s.markers_at(k * 10_000_000, &mut v);
            assert_eq!(v.len(), 7);
            for m in &v {
                let p = m.position_world_m;
                assert!(
                    p.x.abs() < 1.0 && p.y.abs() < 1.0 && p.z > 0.3 && p.z < 1.7,
                    "{p:?}"
                );
            }
        }
    }
}
