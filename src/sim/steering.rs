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
    /// The servo driver's current limit, A. It bounds the torque the servo can push the wheels
    /// with, so at standstill (where the scrub friction is ten times that at speed) the servo
    /// turns slower than its rate limit instead of drawing tens of amperes: without it a
    /// start-up steering correction drew 2-38 A, depending on the start pose alone, and that
    /// spike set the channel's spread in every split.
    pub max_current: f64,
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
        let blend = (speed / 2.0).min(1.0);
        let c_free = p.c_free_standing * (1.0 - blend) + p.c_free_moving * blend;
        // Pushing the wheels against their friction at `vel` takes `c_free * |vel|`: the current
        // limit caps the speed at which the servo can do that.
        let torque_limited = p.max_current / p.amps_per_nm / c_free;
        let vel = ((cmd - self.servo) / p.tau).clamp(-p.rate, p.rate).clamp(-torque_limited, torque_limited);
        let acc = (vel - self.servo_vel) / dt;
        self.servo_vel = vel;
        self.servo += vel * dt;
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
            (-transmitted * p.amps_per_nm + p.amps_friction * sign_v + p.amps_per_acc * acc.clamp(-200.0, 200.0))
                .clamp(-p.max_current, p.max_current);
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
            max_current: 1e9,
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
    fn the_current_limit_slows_the_servo_at_standstill_and_caps_the_current() {
        let unlimited = params(0.0);
        let limited = SteeringParams { max_current: 8.0, ..unlimited };
        let (mut a, mut b) = (Steering::default(), Steering::default());
        let mut peak = (0.0f64, 0.0f64);
        for _ in 0..50 {
            a.step(&unlimited, 0.001, 0.1, 0.0, 0.0);
            b.step(&limited, 0.001, 0.1, 0.0, 0.0);
            peak = (peak.0.max(a.current.abs()), peak.1.max(b.current.abs()));
        }
        // Unlimited, dry steering at the rate limit draws c_free * rate * amps_per_nm = 42 A.
        assert!(peak.0 > 40.0, "{peak:?}");
        assert!(peak.1 <= 8.0 + 1e-12, "{peak:?}");
        // The limited servo turned at the torque it has: 8 A / 0.15 A/(N m) / 400 N m s.
        assert!((b.servo - 0.05 * 8.0 / 0.15 / 400.0).abs() < 1e-9, "{}", b.servo);
        assert!(a.servo > 2.0 * b.servo);
        // At speed the friction is ten times lower and the limit does not bind.
        let (mut c, mut d) = (Steering::default(), Steering::default());
        for _ in 0..50 {
            c.step(&unlimited, 0.001, 0.1, 0.0, 10.0);
            d.step(&limited, 0.001, 0.1, 0.0, 10.0);
        }
        assert!((c.servo - d.servo).abs() < 1e-12);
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
