//! Front-axle steering: a rate-limited position servo drives the wheels through a linkage with
//! play.
//!
//! The linkage is a play (backlash) operator: inside the dead band the wheels are not held by the
//! servo and drift under the net torque acting on them (tire aligning torque plus road kicks),
//! resisted by the scrub/kingpin friction; at the band's edges the servo pushes them. With a
//! healthy linkage the band is a few hundredths of a millimetre and invisible; with 0.8-1.6 mm of
//! play the wheel angle lags the servo at every reversal and wanders on straight roads, which
//! the path follower answers with small corrections: yaw and path deviation oscillate.

/// Steering parameters (angles in road-wheel radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteeringParams {
    /// Servo rate limit, rad/s, and time constant, s.
    pub rate: f64,
    pub tau: f64,
    /// Total width of the dead band, rad.
    pub play: f64,
    /// Rotational friction of the free wheels (scrub, kingpin), N m per rad/s, at speed and at
    /// standstill.
    pub c_free_moving: f64,
    pub c_free_standing: f64,
    /// Servo motor current per N m of load torque (at the wheel), A/(N m), friction current, A,
    /// and current per rad/s^2 of servo acceleration (rotor inertia).
    pub amps_per_nm: f64,
    pub amps_friction: f64,
    pub amps_per_acc: f64,
}

/// Steering state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Steering {
    /// Servo position (road-wheel rad), velocity (rad/s).
    pub servo: f64,
    pub servo_vel: f64,
    /// Road-wheel angle, rad.
    pub wheel: f64,
    /// Servo motor current, A.
    pub current: f64,
}

impl Steering {
    /// Advances by `dt` with servo command `cmd` (rad), net torque on the wheels `torque` (N m,
    /// positive turns them left) and vehicle speed `speed` (m/s).
    pub fn step(&mut self, p: &SteeringParams, dt: f64, cmd: f64, torque: f64, speed: f64) {
        let vel = ((cmd - self.servo) / p.tau).clamp(-p.rate, p.rate);
        let acc = (vel - self.servo_vel) / dt;
        self.servo_vel = vel;
        self.servo += vel * dt;
        let blend = (speed / 2.0).min(1.0);
        let c_free = p.c_free_standing * (1.0 - blend) + p.c_free_moving * blend;
        let half = 0.5 * p.play;
        let free = self.wheel + dt * torque / c_free;
        let lo = self.servo - half;
        let hi = self.servo + half;
        // Torque transmitted to the servo: only while the linkage is in contact. Pushing the
        // wheels also costs the friction torque of moving them at the servo's speed.
        let (wheel, transmitted) = if free > hi {
            (hi, torque - c_free * vel.min(0.0))
        } else if free < lo {
            (lo, torque - c_free * vel.max(0.0))
        } else {
            (free, 0.0)
        };
        self.wheel = wheel;
        let sign_v = (vel / 0.02).clamp(-1.0, 1.0);
        self.current =
            -transmitted * p.amps_per_nm + p.amps_friction * sign_v + p.amps_per_acc * acc.clamp(-200.0, 200.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(play: f64) -> SteeringParams {
        SteeringParams {
            rate: 0.7,
            tau: 0.035,
            play,
            c_free_moving: 40.0,
            c_free_standing: 400.0,
            amps_per_nm: 0.15,
            amps_friction: 0.3,
            amps_per_acc: 0.004,
        }
    }

    #[test]
    fn servo_is_rate_limited() {
        let p = params(0.0);
        let mut s = Steering::default();
        for _ in 0..100 {
            s.step(&p, 0.001, 0.5, 0.0, 10.0);
        }
        assert!((s.servo - 0.07).abs() < 1e-6, "{}", s.servo);
    }

    #[test]
    fn play_lets_the_wheel_lag_at_reversals_and_rest_on_the_torque_side() {
        let p = params(0.014);
        let mut s = Steering::default();
        // Aligning torque pushes the wheel back (negative for a left steer).
        for _ in 0..500 {
            s.step(&p, 0.001, 0.02, -5.0, 10.0);
        }
        assert!((s.servo - s.wheel - 0.007).abs() < 1e-6, "{} {}", s.servo, s.wheel);
        // Without play the wheel follows exactly.
        let q = params(0.0);
        let mut t = Steering::default();
        for _ in 0..500 {
            t.step(&q, 0.001, 0.02, -5.0, 10.0);
        }
        assert!((t.servo - t.wheel).abs() < 1e-12);
        // Inside the band with no torque the wheel stays put while the servo moves.
        let w = s.wheel;
        s.step(&p, 0.001, s.servo - 0.003, 0.0, 10.0);
        assert_eq!(s.wheel, w);
    }
}
