//! The GRBL interface for hobby and lab gantries: Grbl 1.1 over a serial port, driven
//! by incremental jogs (`$J=G91 G21 X.. Y.. Z.. F..`), watched by `?` status reports.
//!
//! **Look-and-move only.** Grbl plans every jog through its look-ahead planner with
//! acceleration ramps; from a jog line to motion and back to Idle takes 0.4–0.9 s
//! on typical machines, and Grbl gives no position stream faster than its status reports.
//! So the vision loop is closed step by step — look (track the tip), move (one jog),
//! wait for Idle ([`Grbl::wait_idle`]), look again — never at the 50 Hz of the servo
//! stage. For continuous closed-loop servoing use a controller that takes velocity
//! set-points. See docs/INTERFACES.md.
//!
//! What [`Grbl`] does:
//! * on open: soft reset (0x18), waits for the `Grbl 1.1x` banner, reads the state,
//!   unlocks (`$X`) an alarm lock;
//! * flow control by character counting against Grbl's 128-byte RX buffer;
//! * `ok` / `error:N` matched to the line they answer, `ALARM:N` and the alarm lock
//!   surfaced as [`GrblError`]s naming the port, the line and the code's meaning;
//! * jog cancel (0x85), status reports in all Grbl 1.1 variants (`MPos` or `WPos`, `WCO`
//!   every few reports, `FS` or `F`, `Bf`, `Ln`, `Ov`, `Pn`);
//! * refuses non-finite or oversized jogs before anything is written.
//!
//! The serial port is the `serialport` crate without default features (no libudev).
//!
//! ```no_run
//! use ocellus_control::grbl::{Grbl, GrblConfig, GrblJog};
//! use nalgebra::Vector3;
//! # fn main() -> Result<(), ocellus_control::grbl::GrblError> {
//! let mut g = Grbl::open("/dev/ttyUSB0", GrblConfig::default())?;
//! g.jog(&GrblJog { delta_m: Vector3::new(0.002, -0.001, 0.0), feed_m_s: 0.01 })?;
//! let st = g.wait_idle(std::time::Duration::from_secs(5))?;
//! println!("{:?} at {:?} mm", st.state, st.mpos_mm);
//! # Ok(()) }
//! ```

mod driver;
mod error;
mod status;

pub use driver::{
    GRBL_MAX_LINE, GRBL_RX_BUFFER, Grbl, GrblConfig, GrblCounters, GrblJog, JOG_CANCEL, SOFT_RESET,
    STATUS_QUERY,
};
pub use error::GrblError;
pub use status::{
    GrblLine, GrblStatus, MachineState, alarm_meaning, error_meaning, parse_line, parse_status,
};
