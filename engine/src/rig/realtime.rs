//! The rig file's `[realtime]` section: how the hot threads are scheduled and what memory
//! they keep resident (`docs/RIG.md`, "Real-time settings"; `docs/LATENCY.md` for what
//! each one measured). Read and validated here; `crate::realtime` applies them in each
//! process and reports every setting as applied or refused.
//!
//! Every field is optional. The defaults need no privileges: the hot threads' timer slack
//! is cut to 1 µs and their stacks are pre-faulted. Real-time priorities and locked
//! memory need `CAP_SYS_NICE` / `CAP_IPC_LOCK` (root) or the matching rlimits
//! (`RLIMIT_RTPRIO`, `RLIMIT_MEMLOCK`, e.g. through `/etc/security/limits.conf`).

use serde::{Deserialize, Serialize};

use super::SettingError;

/// Highest SCHED_FIFO/SCHED_RR priority Linux accepts.
pub const MAX_PRIORITY: u8 = 99;

/// Largest stack pre-fault, KiB (a spawned thread's stack is 2 MiB).
pub const MAX_PREFAULT_STACK_KIB: u32 = 1024;

/// Longest timer slack accepted, ns (Linux's default is 50 µs).
pub const MAX_TIMER_SLACK_NS: u64 = 1_000_000;

/// Longest CPU wake-up latency a rig may ask for, µs (the kernel's own default is
/// 2 000 000 000 µs: no constraint).
pub const MAX_CPU_LATENCY_US: u32 = 1_000_000;

/// Highest CPU number accepted (the kernel's `CPU_SETSIZE`).
pub const MAX_CPU: usize = 1023;

/// The real-time scheduling policy of the threads given a priority.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// `SCHED_FIFO`: runs until it blocks or a higher priority wakes. The default.
    #[default]
    Fifo,
    /// `SCHED_RR`: as FIFO, with a time slice among threads of equal priority.
    Rr,
}

impl Policy {
    /// `SCHED_FIFO` or `SCHED_RR`.
    pub fn name(self) -> &'static str {
        match self {
            Policy::Fifo => "SCHED_FIFO",
            Policy::Rr => "SCHED_RR",
        }
    }
}

/// The hot threads' roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// A capture process's frame loop.
    Capture,
    /// The fusion stage's thread and its detection workers.
    Fusion,
    /// The servo thread.
    Servo,
    /// The output threads (`[[outputs]]`: NatNet, VRPN, ROS 2).
    Outputs,
}

impl Role {
    /// Every role, in the order they are reported.
    pub const ALL: [Role; 4] = [Role::Capture, Role::Fusion, Role::Servo, Role::Outputs];
}

impl Role {
    /// `capture`, `fusion` or `servo`.
    pub fn name(self) -> &'static str {
        match self {
            Role::Capture => "capture",
            Role::Fusion => "fusion",
            Role::Servo => "servo",
            Role::Outputs => "outputs",
        }
    }
}

/// Scheduling of one role's threads.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThreadSettings {
    /// Real-time priority under `realtime.policy`, 1..=99. Default none: normal
    /// (`SCHED_OTHER`) scheduling.
    pub priority: Option<u8>,
    /// The CPUs the threads may run on. Default none: every CPU.
    pub cpus: Option<Vec<usize>>,
}

fn default_timer_slack_ns() -> u64 {
    1000
}

fn default_prefault_stack_kib() -> u32 {
    256
}

/// `[realtime]` of a rig file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeSettings {
    /// Policy of the threads given a `priority`. Default `fifo`.
    pub policy: Policy,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` in the capture processes and the fusion
    /// process: no page of theirs is ever swapped out or faulted in late. Default false.
    pub lock_memory: bool,
    /// Stack each hot thread touches at start, KiB, so that its first deep call does not
    /// page-fault mid-frame. Default 256; 0 turns it off.
    pub prefault_stack_kib: u32,
    /// Timer slack of the hot threads, ns (`PR_SET_TIMERSLACK`; Linux's default is
    /// 50 000): how late a timed wait may wake. Default 1000; 0 keeps the system's.
    pub timer_slack_ns: u64,
    /// The longest wake-up latency the CPUs may have while the run lasts, µs: a PM QoS
    /// request written to `/dev/cpu_dma_latency` and held by the fusion process (the
    /// kernel drops it when that process ends, however it ends). `0` keeps every idle
    /// CPU polling instead of sleeping, so that a thread woken by another (an output
    /// woken by fusion's publish, fusion by a camera's frame) runs at once; it costs a
    /// busy CPU's power. Default none: the system's idle states. Needs root (the file
    /// is root's).
    pub cpu_latency_us: Option<u32>,
    /// The capture processes' frame loops.
    pub capture: ThreadSettings,
    /// The fusion thread and its detection workers.
    pub fusion: ThreadSettings,
    /// The servo thread.
    pub servo: ThreadSettings,
    /// The output threads (`[[outputs]]`); a priority just below fusion's keeps a busy
    /// CPU from delaying a stream by a scheduler tick.
    pub outputs: ThreadSettings,
}

impl Default for RealtimeSettings {
    fn default() -> Self {
        RealtimeSettings {
            policy: Policy::Fifo,
            lock_memory: false,
            prefault_stack_kib: default_prefault_stack_kib(),
            timer_slack_ns: default_timer_slack_ns(),
            cpu_latency_us: None,
            capture: ThreadSettings::default(),
            fusion: ThreadSettings::default(),
            servo: ThreadSettings::default(),
            outputs: ThreadSettings::default(),
        }
    }
}

impl RealtimeSettings {
    /// Everything off: the system's scheduling, slack and paging (the behaviour before
    /// `[realtime]` existed; `ocellus run --no-realtime`).
    pub fn off() -> Self {
        RealtimeSettings {
            prefault_stack_kib: 0,
            timer_slack_ns: 0,
            ..RealtimeSettings::default()
        }
    }

    /// The settings of `role`'s threads.
    pub fn thread(&self, role: Role) -> &ThreadSettings {
        match role {
            Role::Capture => &self.capture,
            Role::Fusion => &self.fusion,
            Role::Servo => &self.servo,
            Role::Outputs => &self.outputs,
        }
    }

    /// Checks the ranges; the error names the field (`realtime.fusion.priority`).
    pub fn validate(&self) -> Result<(), SettingError> {
        if self.prefault_stack_kib > MAX_PREFAULT_STACK_KIB {
            return Err(SettingError::new(
                "realtime.prefault_stack_kib",
                self.prefault_stack_kib.to_string(),
                format!("must be at most {MAX_PREFAULT_STACK_KIB} KiB"),
            ));
        }
        if self.timer_slack_ns > MAX_TIMER_SLACK_NS {
            return Err(SettingError::new(
                "realtime.timer_slack_ns",
                self.timer_slack_ns.to_string(),
                format!("must be at most {MAX_TIMER_SLACK_NS} ns (0 keeps the system's)"),
            ));
        }
        if let Some(us) = self.cpu_latency_us
            && us > MAX_CPU_LATENCY_US
        {
            return Err(SettingError::new(
                "realtime.cpu_latency_us",
                us.to_string(),
                format!(
                    "must be at most {MAX_CPU_LATENCY_US} µs (leave it out for the system's idle states)"
                ),
            ));
        }
        for role in Role::ALL {
            let t = self.thread(role);
            if let Some(p) = t.priority
                && !(1..=MAX_PRIORITY).contains(&p)
            {
                return Err(SettingError::new(
                    format!("realtime.{}.priority", role.name()),
                    p.to_string(),
                    format!("must be in 1..={MAX_PRIORITY} (leave it out for normal scheduling)"),
                ));
            }
            if let Some(cpus) = &t.cpus {
                if cpus.is_empty() {
                    return Err(SettingError::new(
                        format!("realtime.{}.cpus", role.name()),
                        "[]",
                        "needs at least one CPU (leave it out for every CPU)",
                    ));
                }
                if let Some(c) = cpus.iter().find(|&&c| c > MAX_CPU) {
                    return Err(SettingError::new(
                        format!("realtime.{}.cpus", role.name()),
                        c.to_string(),
                        format!("CPU numbers go up to {MAX_CPU}"),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<RealtimeSettings, String> {
        let s: RealtimeSettings = toml::from_str(text).map_err(|e| e.to_string())?;
        s.validate().map_err(|e| e.to_string())?;
        Ok(s)
    }

    #[test]
    fn defaults_need_no_privileges() {
        let s = parse("").unwrap();
        assert_eq!(s, RealtimeSettings::default());
        assert_eq!(s.timer_slack_ns, 1000);
        assert_eq!(s.prefault_stack_kib, 256);
        assert!(!s.lock_memory);
        assert_eq!(s.cpu_latency_us, None);
        for r in Role::ALL {
            assert_eq!(s.thread(r), &ThreadSettings::default());
        }
    }

    #[test]
    fn a_full_section_parses() {
        let s = parse(
            "policy = \"rr\"\nlock_memory = true\nprefault_stack_kib = 512\ntimer_slack_ns = 1\n\
             cpu_latency_us = 0\n\
             [capture]\npriority = 80\ncpus = [1]\n[fusion]\npriority = 70\ncpus = [0, 1]\n\
             [servo]\npriority = 90\n[outputs]\npriority = 60\ncpus = [0]\n",
        )
        .unwrap();
        assert_eq!(s.policy, Policy::Rr);
        assert_eq!(s.cpu_latency_us, Some(0));
        assert_eq!(s.capture.priority, Some(80));
        assert_eq!(s.fusion.cpus.as_deref(), Some(&[0, 1][..]));
        assert_eq!(s.servo.cpus, None);
        assert_eq!(s.outputs.priority, Some(60));
        assert_eq!(s.outputs.cpus.as_deref(), Some(&[0][..]));
    }

    #[test]
    fn bad_values_name_the_field() {
        for (text, field) in [
            ("[fusion]\npriority = 0", "realtime.fusion.priority"),
            ("[servo]\npriority = 100", "realtime.servo.priority"),
            ("[outputs]\npriority = 0", "realtime.outputs.priority"),
            ("[outputs]\ncpus = []", "realtime.outputs.cpus"),
            ("[capture]\ncpus = []", "realtime.capture.cpus"),
            ("[capture]\ncpus = [5000]", "realtime.capture.cpus"),
            ("timer_slack_ns = 2000000", "realtime.timer_slack_ns"),
            ("prefault_stack_kib = 4096", "realtime.prefault_stack_kib"),
            ("cpu_latency_us = 2000000", "realtime.cpu_latency_us"),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.starts_with(field), "{text}: {e}");
        }
        assert!(parse("priorty = 3").unwrap_err().contains("unknown field"));
        assert!(parse("policy = \"deadline\"").is_err());
    }
}
