//! Frame conversions between the simulation's ENU/FLU and PX4/ArduPilot's NED/FRD.
//!
//! World: ENU (x east, y north, z up) ↔ NED (x north, y east, z down):
//! `v_ned = (v_enu.y, v_enu.x, −v_enu.z)`. Body: FLU ↔ FRD: `v_frd = (x, −y, −z)`.
//! Both are their own inverse. For attitude, `q_ned_frd = q_ned_enu · q_enu_flu · q_flu_frd`,
//! and yaw maps as `ψ_ned = π/2 − ψ_enu` (heading from north, clockwise).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// ENU world vector → NED (also NED → ENU).
pub fn enu_to_ned(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// FLU body vector → FRD (also FRD → FLU).
pub fn flu_to_frd(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

fn r_ned_enu() -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0,
    )))
}

fn r_flu_frd() -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
    )))
}

/// Attitude `q_enu_flu` (FLU body → ENU world) → `q_ned_frd` (FRD body → NED world).
pub fn attitude_enu_flu_to_ned_frd(q_enu_flu: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    r_ned_enu() * q_enu_flu * r_flu_frd()
}

/// Attitude `q_ned_frd` (FRD body → NED world) → `q_enu_flu`, the inverse of
/// [`attitude_enu_flu_to_ned_frd`] (both frame maps are their own inverse).
pub fn attitude_ned_frd_to_enu_flu(q_ned_frd: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    r_ned_enu() * q_ned_frd * r_flu_frd()
}

/// Yaw about ENU z (from east, counter-clockwise) → NED heading (from north, clockwise),
/// wrapped to (−π, π].
pub fn yaw_enu_to_ned(yaw_enu_rad: f64) -> f64 {
    wrap_pi(std::f64::consts::FRAC_PI_2 - yaw_enu_rad)
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI { r + t } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_conversions_are_involutions() {
        let v = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(enu_to_ned(&v), Vector3::new(2.0, 1.0, -3.0));
        assert_eq!(enu_to_ned(&enu_to_ned(&v)), v);
        assert_eq!(flu_to_frd(&flu_to_frd(&v)), v);
    }

    #[test]
    fn attitude_conversion_matches_vector_conversions() {
        let q = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7);
        let q_ned = attitude_enu_flu_to_ned_frd(&q);
        let b = Vector3::new(0.3, -1.0, 2.0); // FLU body vector
        let lhs = q_ned * flu_to_frd(&b);
        let rhs = enu_to_ned(&(q * b));
        assert!((lhs - rhs).norm() < 1e-12);
        // Pure yaw: ENU yaw 0 (nose east) is NED heading +90°.
        let (_, _, yaw_ned) =
            attitude_enu_flu_to_ned_frd(&UnitQuaternion::identity()).euler_angles();
        assert!((yaw_ned - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((yaw_enu_to_ned(0.0) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        // And back.
        assert!(attitude_ned_frd_to_enu_flu(&q_ned).angle_to(&q) < 1e-12);
    }
}
