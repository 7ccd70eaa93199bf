//! Tire forces from slip: a combined-slip model with a friction limit.
//!
//! Longitudinal slip `kappa` and lateral slip `tan(alpha)` are scaled by their stiffnesses and by
//! the available grip `mu * Fz` into one normalised slip `s`; the force magnitude follows a
//! Magic-Formula-shaped curve `mu Fz sin(C atan(s / C))` (slope 1 at 0, a peak, then a gentle
//! drop towards sliding), and is shared between the two directions in proportion to their
//! normalised slips (friction ellipse). This reproduces what matters for the data: linear
//! behaviour at small slip, saturation in rain or under a firm brake, and load sensitivity.
//!
//! Slips are defined with a floor `V_EPS` on the speed in the denominator, which keeps them
//! finite at standstill (where the model degenerates smoothly into a viscous contact).

/// Speed floor (m/s) for the slip denominators.
pub const V_EPS: f64 = 0.4;
/// Shape factor of the force curve: sliding force / peak force = sin(C * pi / 2) ~ 0.81.
const SHAPE_C: f64 = 1.4;

/// Tire parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TireParams {
    /// Longitudinal slip stiffness per unit load (N per unit slip per N), ~ 20 for full rubber.
    pub cx: f64,
    /// Cornering stiffness per unit load (N/rad per N).
    pub cy: f64,
    /// Peak friction coefficient of tire and road.
    pub mu: f64,
}

/// Forces of one tire in its own frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TireForce {
    /// Longitudinal force, N (positive = driving).
    pub fx: f64,
    /// Lateral force, N.
    pub fy: f64,
    /// Secant longitudinal stiffness dFx/dkappa (>= 0), used by the wheel's implicit update.
    pub kx_secant: f64,
    /// Slip denominator used, m/s.
    pub v_den: f64,
}

/// Tire forces for wheel-frame velocity (`vx`, `vy`), circumferential speed `v_circ = omega R`
/// and vertical load `fz` (N, clamped at 0).
pub fn tire_force(p: &TireParams, vx: f64, vy: f64, v_circ: f64, fz: f64) -> TireForce {
    let fz = fz.max(0.0);
    let v_den = vx.abs().max(V_EPS);
    let kappa = (v_circ - vx) / v_den;
    let tan_a = vy / v_den;
    // Stiffness falls off mildly with load (degressive), as for real tires.
    let load_fac = 1.0 / (1.0 + fz / 4000.0);
    let ckx = p.cx * fz * load_fac;
    let cky = p.cy * fz * load_fac;
    let grip = (p.mu * fz).max(1e-6);
    let sx = ckx * kappa / grip;
    let sy = cky * tan_a / grip;
    let s = sx.hypot(sy);
    // f(s)/s, with its limit 1 at s -> 0.
    let ratio = if s < 1e-9 { 1.0 } else { (SHAPE_C * (s / SHAPE_C).atan()).sin() / s };
    TireForce { fx: grip * sx * ratio, fy: -grip * sy * ratio, kx_secant: ckx * ratio, v_den }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: TireParams = TireParams { cx: 20.0, cy: 12.0, mu: 0.9 };

    #[test]
    fn linear_at_small_slip_and_saturating_at_large() {
        let fz = 900.0;
        let f = tire_force(&P, 10.0, 0.0, 10.01, fz);
        let lin = 20.0 * fz / (1.0 + fz / 4000.0) * 0.001;
        assert!((f.fx - lin).abs() / lin < 0.01, "{} vs {lin}", f.fx);
        // Locked wheel: force opposes motion and stays below the friction limit.
        let locked = tire_force(&P, 10.0, 0.0, 0.0, fz);
        assert!(locked.fx < -0.7 * 0.9 * fz && locked.fx > -0.9 * fz, "{}", locked.fx);
        // The peak lies between.
        let peak =
            (1..100).map(|k| -tire_force(&P, 10.0, 0.0, 10.0 * (1.0 - k as f64 / 100.0), fz).fx).fold(0.0, f64::max);
        assert!(peak > -locked.fx && peak <= 0.9 * fz + 1e-9);
    }

    #[test]
    fn lateral_force_opposes_side_slip_and_combined_slip_shares_grip() {
        let fz = 900.0;
        let f = tire_force(&P, 10.0, 0.3, 10.0, fz);
        assert!(f.fy < 0.0 && f.fx.abs() < 1e-9);
        let comb = tire_force(&P, 10.0, 0.3, 8.5, fz);
        assert!(comb.fy.abs() < f.fy.abs());
        assert!(comb.fx.hypot(comb.fy) <= 0.9 * fz + 1e-9);
    }

    #[test]
    fn finite_at_standstill_and_zero_load() {
        for (vx, vy, vc, fz) in [(0.0, 0.0, 0.0, 900.0), (0.0, 0.1, 0.0, 0.0), (1e-12, 0.0, 5.0, -3.0)] {
            let f = tire_force(&P, vx, vy, vc, fz);
            assert!(f.fx.is_finite() && f.fy.is_finite() && f.kx_secant >= 0.0);
        }
    }
}
