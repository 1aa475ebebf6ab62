//! The sim world: entities (targets, gantries, vehicles) integrated on CLOCK_MONOTONIC
//! and published as [`SimWorldMessage`]s; commands from actuators applied at the next
//! step. `ocellus sim --rig RIG.toml` runs it as its own process.

use std::time::Duration;

use iceoryx2::prelude::*;

use crate::rig::sim::{EntitySettings, Motion, SimSettings, TargetSettings};
use crate::sim::SimError;
use crate::wire::sim::{
    EntityTruth, SIM_COLOUR_RED, SIM_COLOUR_WHITE, SIM_MAX_ENTITIES, SIM_MAX_MARKERS,
    SimCommandMessage, SimMarker, SimWorldMessage,
};

/// `EntityTruth::kind`: a target marker on a prescribed path.
pub const ENTITY_TARGET: u32 = 1;
/// `EntityTruth::kind`: a Cartesian gantry.
pub const ENTITY_GANTRY: u32 = 2;
/// `EntityTruth::kind`: a quadrotor.
pub const ENTITY_QUADROTOR: u32 = 3;
/// `EntityTruth::kind`: the demo's scripted mocap markers
/// ([`crate::sim::mocap::MocapEntity`]).
pub const ENTITY_MOCAP: u32 = 4;
/// `EntityTruth::kind`: a blinking marker ([`crate::sim::led::LedEntity`]).
pub const ENTITY_LED: u32 = 5;

/// Longest integration sub-step, s: a stalled world catches up in steps no longer than
/// this, so plant dynamics stay stable.
pub const MAX_SUBSTEP_S: f64 = 0.001;

/// Something the world integrates.
pub trait SimEntity: Send {
    /// `ENTITY_*`.
    fn kind(&self) -> u32;
    /// Applies a command addressed to this entity (received at `now_ns`). Unknown kinds
    /// and non-finite values are errors (the world counts and logs them).
    fn apply(&mut self, now_ns: u64, command: &SimCommandMessage) -> Result<(), SimError>;
    /// Advances to `t_ns` by `dt_s` (≤ [`MAX_SUBSTEP_S`]).
    fn step(&mut self, t_ns: u64, dt_s: f64);
    /// Appends this entity's markers (world frame) in a stable order.
    fn markers(&self, index: u32, out: &mut dyn FnMut(SimMarker));
    /// Fills the entity's ground truth.
    fn truth(&self, out: &mut EntityTruth);
    /// The quadrotor, if this entity is one (its sim autopilot drives it).
    fn as_quadrotor_mut(&mut self) -> Option<&mut crate::sim::quadrotor::QuadrotorEntity> {
        None
    }
}

/// A marker moving on a prescribed path.
#[derive(Debug, Clone)]
pub struct TargetEntity {
    motion: Motion,
    radius_m: f64,
    colour: u32,
    start_ns: u64,
    t_ns: u64,
}

impl TargetEntity {
    /// A target from validated settings; its path's time 0 is `start_ns`.
    pub fn new(s: &TargetSettings, start_ns: u64) -> Result<Self, SimError> {
        let motion = s.motion.motion().map_err(|reason| SimError::Settings {
            field: "motion".into(),
            reason,
        })?;
        Ok(TargetEntity {
            motion,
            radius_m: s.radius_m,
            colour: match s.colour {
                crate::rig::MarkerColour::White => SIM_COLOUR_WHITE,
                crate::rig::MarkerColour::Red => SIM_COLOUR_RED,
            },
            start_ns,
            t_ns: start_ns,
        })
    }

    fn t_s(&self) -> f64 {
        self.t_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }
}

impl SimEntity for TargetEntity {
    fn kind(&self) -> u32 {
        ENTITY_TARGET
    }

    fn apply(&mut self, _now_ns: u64, command: &SimCommandMessage) -> Result<(), SimError> {
        Err(SimError::Command {
            entity: command.entity,
            reason: format!("a target takes no commands (kind {})", command.kind),
        })
    }

    fn step(&mut self, t_ns: u64, _dt_s: f64) {
        self.t_ns = t_ns;
    }

    fn markers(&self, index: u32, out: &mut dyn FnMut(SimMarker)) {
        let r = self.motion.sample(self.t_s());
        out(SimMarker {
            position_m: r.position_m.into(),
            radius_m: self.radius_m,
            entity: index,
            colour: self.colour,
        });
    }

    fn truth(&self, out: &mut EntityTruth) {
        let r = self.motion.sample(self.t_s());
        out.kind = ENTITY_TARGET;
        out.position_m = r.position_m.into();
        out.quaternion_wxyz = [1.0, 0.0, 0.0, 0.0];
        out.velocity_m_s = r.velocity_m_s.into();
    }
}

/// Builds an entity from its settings. Entity kinds added later register here.
pub fn build_entity(s: &EntitySettings, start_ns: u64) -> Result<Box<dyn SimEntity>, SimError> {
    match s {
        EntitySettings::Target(t) => Ok(Box::new(TargetEntity::new(t, start_ns)?)),
        EntitySettings::Gantry(g) => Ok(Box::new(crate::sim::gantry::GantryEntity::new(
            g, start_ns,
        )?)),
        EntitySettings::Quadrotor(q) => Ok(Box::new(crate::sim::quadrotor::QuadrotorEntity::new(
            q, start_ns,
        )?)),
        EntitySettings::Mocap(m) => Ok(Box::new(crate::sim::mocap::MocapEntity::new(m, start_ns))),
        EntitySettings::Led(l) => Ok(Box::new(crate::sim::led::LedEntity::new(l, start_ns))),
    }
}

/// Counters of a world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct WorldStats {
    /// Integration steps (published states).
    pub steps: u64,
    /// Commands applied.
    pub commands: u64,
    /// Commands refused (unknown entity, kind or non-finite values).
    pub rejected_commands: u64,
    /// Steps that started more than one period late.
    pub late_steps: u64,
}

/// The entities and the message they are published in.
pub struct SimWorld {
    entities: Vec<Box<dyn SimEntity>>,
    msg: SimWorldMessage,
    t_ns: u64,
    stats: WorldStats,
}

impl std::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimWorld")
            .field("entities", &self.entities.len())
            .field("t_ns", &self.t_ns)
            .field("stats", &self.stats)
            .finish()
    }
}

impl SimWorld {
    /// A world from its entities, at time `start_ns`.
    pub fn new(entities: Vec<Box<dyn SimEntity>>, start_ns: u64) -> Result<Self, SimError> {
        if entities.is_empty() || entities.len() > SIM_MAX_ENTITIES {
            return Err(SimError::Settings {
                field: "sim.entities".into(),
                reason: format!(
                    "{} entities: a world has 1 to {SIM_MAX_ENTITIES}",
                    entities.len()
                ),
            });
        }
        let mut w = SimWorld {
            entities,
            msg: SimWorldMessage::default(),
            t_ns: start_ns,
            stats: WorldStats::default(),
        };
        w.fill()?;
        Ok(w)
    }

    /// A world from the rig's `[sim]` section.
    pub fn from_settings(s: &SimSettings, start_ns: u64) -> Result<Self, SimError> {
        s.validate()
            .map_err(|(field, reason)| SimError::Settings { field, reason })?;
        let entities = s
            .entities
            .iter()
            .enumerate()
            .map(|(i, e)| {
                build_entity(e, start_ns).map_err(|e| match e {
                    SimError::Settings { field, reason } => SimError::Settings {
                        field: format!("sim.entities[{i}].{field}"),
                        reason,
                    },
                    other => other,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Self::new(entities, start_ns)
    }

    /// Entity `index` if it is a quadrotor.
    pub fn quadrotor_mut(
        &mut self,
        index: usize,
    ) -> Option<&mut crate::sim::quadrotor::QuadrotorEntity> {
        self.entities.get_mut(index)?.as_quadrotor_mut()
    }

    /// Applies one command (errors are the caller's to count).
    pub fn apply(&mut self, now_ns: u64, c: &SimCommandMessage) -> Result<(), SimError> {
        let Some(e) = self.entities.get_mut(c.entity as usize) else {
            self.stats.rejected_commands += 1;
            return Err(SimError::Command {
                entity: c.entity,
                reason: format!("the world has {} entities", self.entities.len()),
            });
        };
        match e.apply(now_ns, c) {
            Ok(()) => {
                self.stats.commands += 1;
                Ok(())
            }
            Err(err) => {
                self.stats.rejected_commands += 1;
                Err(err)
            }
        }
    }

    /// Integrates to `t_ns` in sub-steps of at most [`MAX_SUBSTEP_S`] and refreshes the
    /// message. Earlier times are ignored.
    pub fn advance_to(&mut self, t_ns: u64) -> Result<&SimWorldMessage, SimError> {
        let max_ns = (MAX_SUBSTEP_S * 1e9) as u64;
        while self.t_ns < t_ns {
            let next = (self.t_ns + max_ns).min(t_ns);
            let dt = (next - self.t_ns) as f64 * 1e-9;
            for e in &mut self.entities {
                e.step(next, dt);
            }
            self.t_ns = next;
        }
        self.stats.steps += 1;
        self.fill()?;
        Ok(&self.msg)
    }

    fn fill(&mut self) -> Result<(), SimError> {
        let msg = &mut self.msg;
        msg.stamp_ns = self.t_ns;
        msg.step = self.stats.steps;
        let mut n = 0usize;
        let mut overflow = false;
        for (i, e) in self.entities.iter().enumerate() {
            e.markers(i as u32, &mut |m| {
                if n < SIM_MAX_MARKERS {
                    msg.markers[n] = m;
                    n += 1;
                } else {
                    overflow = true;
                }
            });
            let t = &mut msg.entities[i];
            *t = EntityTruth::default();
            e.truth(t);
            t.index = i as u32;
        }
        if overflow {
            return Err(SimError::Settings {
                field: "sim.entities".into(),
                reason: format!("more than {SIM_MAX_MARKERS} markers"),
            });
        }
        msg.n_markers = n as u32;
        msg.n_entities = self.entities.len() as u32;
        Ok(())
    }

    /// The last published state.
    pub fn message(&self) -> &SimWorldMessage {
        &self.msg
    }

    /// Counters.
    pub fn stats(&self) -> WorldStats {
        self.stats
    }

    /// Counts a late step (the process loop's business).
    pub fn count_late(&mut self) {
        self.stats.late_steps += 1;
    }
}

/// What `ocellus sim` runs.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// The rig file (needs a `[sim]` section).
    pub rig: std::path::PathBuf,
    /// iceoryx2 prefix override.
    pub iox_prefix: Option<String>,
    /// Stop after this long (default: until SIGINT/SIGTERM).
    pub seconds: Option<f64>,
}

/// What a sim world run counted.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SimReport {
    /// The world's counters.
    pub world: WorldStats,
    /// Each sim autopilot's (`[sim.entities.mavlink]`): entity index and counters.
    pub autopilots: Vec<(usize, crate::sim::autopilot::AutopilotStats)>,
}

/// Opens a sim autopilot for every quadrotor with a `mavlink` endpoint and hands its
/// entity over to it.
pub fn open_autopilots(
    settings: &SimSettings,
    world: &mut SimWorld,
    now_ns: u64,
) -> Result<Vec<crate::sim::autopilot::SimAutopilot>, SimError> {
    let mut out = Vec::new();
    for (i, e) in settings.entities.iter().enumerate() {
        if let EntitySettings::Quadrotor(q) = e
            && let Some(m) = &q.mavlink
        {
            let ap = crate::sim::autopilot::SimAutopilot::open(i, m, q.start_m, now_ns)?;
            if let Some(v) = world.quadrotor_mut(i) {
                v.fly_over_mavlink();
            }
            tracing::info!(entity = i, endpoint = %m.endpoint, local = ?ap.local_addr(), "sim autopilot listening");
            out.push(ap);
        }
    }
    Ok(out)
}

/// Services every autopilot after the world advanced to `now_ns`; a link error is
/// logged (at most 10 times per autopilot) and the world goes on.
pub fn service_autopilots(
    autopilots: &mut [crate::sim::autopilot::SimAutopilot],
    world: &mut SimWorld,
    now_ns: u64,
    warned: &mut u64,
) {
    for ap in autopilots {
        if let Some(v) = world.quadrotor_mut(ap.entity())
            && let Err(e) = ap.service(v, now_ns)
        {
            *warned += 1;
            if *warned <= 10 {
                tracing::warn!(error = %e, entity = ap.entity(), "sim autopilot: link error");
            }
        }
    }
}

/// Runs the sim world process until a signal or `seconds`; returns its counters.
pub fn run(opts: &SimOptions) -> Result<SimReport, SimError> {
    let rig = crate::rig::Rig::load(&opts.rig)?;
    let settings = rig.file().sim.clone().ok_or_else(|| SimError::NoSim {
        rig: opts.rig.clone(),
    })?;
    let config = rig.iceoryx_config(opts.iox_prefix.as_deref())?;
    let node = ocellus_capture::transport::create_node::<ipc::Service>(&config)?;
    let publisher = crate::sim::service::WorldPublisher::create(&node, rig.name())?;
    let commands = crate::sim::service::CommandSubscriber::create(&node, rig.name())?;
    let period_ns = (1e9 / settings.rate_hz) as u64;
    let start = ocellus_clock::monotonic_ns();
    let mut world = SimWorld::from_settings(&settings, start)?;
    let mut autopilots = open_autopilots(&settings, &mut world, start)?;
    let mut link_warnings = 0u64;
    let end = opts.seconds.map(|s| start + (s * 1e9) as u64);
    tracing::info!(
        rig = rig.name(),
        rate_hz = settings.rate_hz,
        entities = settings.entities.len(),
        "sim world started"
    );
    let mut next = start;
    let mut warned = 0u64;
    // SIGINT/SIGTERM/SIGHUP are the stop; SIGCONT and other interruptions are not.
    while !crate::signals::terminated(&node) {
        let now = ocellus_clock::monotonic_ns();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        if now > next + period_ns {
            world.count_late();
            next = now;
        }
        commands.try_drain(|c| {
            if let Err(e) = world.apply(now, c) {
                warned += 1;
                if warned <= 10 {
                    tracing::warn!(error = %e, "sim world: command refused");
                }
            }
            Ok(())
        })?;
        world.advance_to(now)?;
        service_autopilots(&mut autopilots, &mut world, now, &mut link_warnings);
        publisher.send(world.message())?;
        next += period_ns;
        let now = ocellus_clock::monotonic_ns();
        if next > now {
            std::thread::sleep(Duration::from_nanos(next - now));
        }
    }
    let stats = SimReport {
        world: world.stats(),
        autopilots: autopilots.iter().map(|a| (a.entity(), a.stats())).collect(),
    };
    // Leave the domain; the last process of a killed launcher's run removes the counter.
    drop(publisher);
    drop(commands);
    // A launcher killed by SIGKILL left its node and ports: free them first.
    let _ = node.try_cleanup_dead_nodes();
    drop(node);
    crate::supervisor::remove_idle_global_mgmt(&config.global.prefix.to_string());
    tracing::info!(?stats, "sim world stopped");
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::sim::{MotionSettings, TargetSettings};

    fn circle_world() -> SimWorld {
        let s = SimSettings {
            rate_hz: 1000.0,
            entities: vec![EntitySettings::Target(TargetSettings {
                radius_m: 0.01,
                colour: crate::rig::MarkerColour::Red,
                motion: MotionSettings::Circle {
                    centre_m: [0.0, 0.0, 1.0],
                    radius_m: 0.2,
                    period_s: 4.0,
                    phase_rad: 0.0,
                },
            })],
        };
        SimWorld::from_settings(&s, 1_000_000_000).unwrap()
    }

    #[test]
    fn target_follows_its_path_and_truth_matches_the_marker() {
        let mut w = circle_world();
        let m = *w.advance_to(2_000_000_000).unwrap(); // quarter turn
        assert_eq!(m.n_markers, 1);
        assert_eq!(m.n_entities, 1);
        let p = m.markers[0].position_m;
        assert!(
            (p[0] - 0.0).abs() < 1e-9 && (p[1] - 0.2).abs() < 1e-9,
            "{p:?}"
        );
        assert_eq!(m.entities[0].position_m, p);
        assert_eq!(m.markers[0].colour, SIM_COLOUR_RED);
        assert_eq!(m.stamp_ns, 2_000_000_000);
        // v = ω r tangential: at a quarter turn it points to −x.
        let v = m.entities[0].velocity_m_s;
        assert!((v[0] + 0.2 * std::f64::consts::TAU / 4.0).abs() < 1e-9);
    }

    #[test]
    fn commands_to_unknown_entities_or_targets_are_refused_and_counted() {
        let mut w = circle_world();
        let c = SimCommandMessage {
            entity: 3,
            ..Default::default()
        };
        assert!(matches!(
            w.apply(0, &c),
            Err(SimError::Command { entity: 3, .. })
        ));
        let c = SimCommandMessage::default();
        assert!(w.apply(0, &c).is_err());
        assert_eq!(w.stats().rejected_commands, 2);
    }

    #[test]
    fn bad_settings_name_the_field() {
        let s = SimSettings {
            rate_hz: 1000.0,
            entities: vec![EntitySettings::Target(TargetSettings {
                radius_m: 0.01,
                colour: Default::default(),
                motion: MotionSettings::Circle {
                    centre_m: [0.0, f64::NAN, 1.0],
                    radius_m: 0.2,
                    period_s: 4.0,
                    phase_rad: 0.0,
                },
            })],
        };
        let e = SimWorld::from_settings(&s, 0).unwrap_err();
        assert!(e.to_string().contains("sim.entities[0].motion"), "{e}");
    }
}
