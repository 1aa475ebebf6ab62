//! The servo stage's runtime: experiment sessions (sim world + cameras + fusion), the
//! tracks client, and the experiments (`ocellus servo …`, `docs/SERVO.md`).

pub mod cartesian;
pub mod live;
pub mod plot;
pub mod quadrotor;
pub mod registration;
pub mod registration_file;
pub mod rig_registration;
pub mod session;
pub mod tracks;

use ocellus_control::clock::Clock;

/// CLOCK_MONOTONIC as a [`ocellus_control::clock::Clock`], so the loop's deadlines and the
/// watchdog's ages are on the same clock as the exposure stamps.
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ns(&self) -> u64 {
        ocellus_capture::clock::monotonic_ns()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        loop {
            let now = ocellus_capture::clock::monotonic_ns();
            if now >= deadline_ns {
                return;
            }
            std::thread::sleep(std::time::Duration::from_nanos(deadline_ns - now));
        }
    }
}
