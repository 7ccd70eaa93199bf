//! Planned trajectories: a path (polyline with heading and curvature) and a speed set-point over
//! time.
//!
//! Speed profiles are built from phases (hold, ramp at a given acceleration) and then smoothed
//! with a moving average, which limits the jerk as the robot's trajectory generator does. The
//! path is laid out in the site frame starting at the origin heading along +x.

use super::noise::uniform;
use super::spec::{SAMPLE_DT, Trajectory};
use rand_chacha::ChaCha8Rng;

/// One point of a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    pub x: f64,
    pub y: f64,
    /// Heading, rad, and curvature, 1/m.
    pub psi: f64,
    pub kappa: f64,
}

/// A path sampled every `ds` metres of arc length.
#[derive(Debug, Clone)]
pub struct Path {
    pub pts: Vec<PathPoint>,
    pub ds: f64,
}

/// Projection of a position onto the path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the foot point, m.
    pub s: f64,
    /// Signed lateral deviation (positive = left of the path), m.
    pub lateral: f64,
    /// Path heading at the foot point, rad.
    pub psi: f64,
    /// Index of the segment (for the next, local search).
    pub seg: usize,
}

impl Path {
    /// Samples `f(s) -> (x, y)` every `ds` up to `length`, deriving heading and curvature.
    fn from_fn(length: f64, ds: f64, f: impl Fn(f64) -> (f64, f64)) -> Self {
        let n = (length / ds).ceil() as usize + 2;
        let xy: Vec<(f64, f64)> = (0..n).map(|k| f(k as f64 * ds)).collect();
        let mut pts: Vec<PathPoint> = (0..n)
            .map(|k| {
                let (a, b) = if k + 1 < n { (k, k + 1) } else { (k - 1, k) };
                let psi = (xy[b].1 - xy[a].1).atan2(xy[b].0 - xy[a].0);
                PathPoint { x: xy[k].0, y: xy[k].1, psi, kappa: 0.0 }
            })
            .collect();
        // Unwrap headings so that curvature is a plain difference.
        for k in 1..n {
            let mut d = pts[k].psi - pts[k - 1].psi;
            while d > std::f64::consts::PI {
                d -= std::f64::consts::TAU;
            }
            while d < -std::f64::consts::PI {
                d += std::f64::consts::TAU;
            }
            pts[k].psi = pts[k - 1].psi + d;
        }
        for k in 0..n {
            let a = k.saturating_sub(1);
            let b = (k + 1).min(n - 1);
            let seg = (b - a) as f64 * ds;
            pts[k].kappa = (pts[b].psi - pts[a].psi) / seg;
        }
        Path { pts, ds }
    }

    /// Interpolated point at arc length `s` (clamped to the path).
    pub fn at(&self, s: f64) -> PathPoint {
        let u = (s / self.ds).clamp(0.0, (self.pts.len() - 1) as f64);
        let i = (u as usize).min(self.pts.len() - 2);
        let f = u - i as f64;
        let (a, b) = (self.pts[i], self.pts[i + 1]);
        PathPoint {
            x: a.x + f * (b.x - a.x),
            y: a.y + f * (b.y - a.y),
            psi: a.psi + f * (b.psi - a.psi),
            kappa: a.kappa + f * (b.kappa - a.kappa),
        }
    }

    /// Projects (`x`, `y`) onto the path, searching segments near `hint` (the previous result),
    /// so that laps of a circle or a slalom never jump to a distant part of the path.
    pub fn project(&self, x: f64, y: f64, hint: usize) -> Projection {
        let n = self.pts.len();
        let lo = hint.saturating_sub(20);
        let hi = (hint + 40).min(n - 1);
        let mut best = (f64::MAX, hint.min(n - 2), 0.0);
        for i in lo..hi.max(lo + 1) {
            let (a, b) = (self.pts[i], self.pts[i + 1]);
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let len2 = (dx * dx + dy * dy).max(1e-12);
            let t = (((x - a.x) * dx + (y - a.y) * dy) / len2).clamp(0.0, 1.0);
            let (px, py) = (a.x + t * dx, a.y + t * dy);
            let d2 = (x - px).powi(2) + (y - py).powi(2);
            if d2 < best.0 {
                best = (d2, i, t);
            }
        }
        let (_, i, t) = best;
        let (a, b) = (self.pts[i], self.pts[i + 1]);
        let psi = a.psi + t * (b.psi - a.psi);
        let (px, py) = (a.x + t * (b.x - a.x), a.y + t * (b.y - a.y));
        let lateral = -(x - px) * psi.sin() + (y - py) * psi.cos();
        Projection { s: (i as f64 + t) * self.ds, lateral, psi, seg: i }
    }
}

/// A planned run: the path and the speed set-point and its derivative at every output sample.
#[derive(Debug, Clone)]
pub struct Plan {
    pub path: Path,
    /// `[T]` desired speed, m/s, and desired acceleration, m/s^2.
    pub v_ref: Vec<f64>,
    pub a_ref: Vec<f64>,
}

/// Path geometry as a function of arc length: `s -> (x, y)`.
type PathFn = Box<dyn Fn(f64) -> (f64, f64)>;

enum Phase {
    Hold(f64),
    Ramp { to: f64, accel: f64 },
}

fn speed_profile(phases: &[Phase], n: usize) -> Vec<f64> {
    let mut raw = Vec::with_capacity(n);
    let mut v = 0.0f64;
    'outer: for ph in phases {
        match *ph {
            Phase::Hold(t) => {
                for _ in 0..(t / SAMPLE_DT).round() as usize {
                    if raw.len() >= n {
                        break 'outer;
                    }
                    raw.push(v);
                }
            }
            Phase::Ramp { to, accel } => {
                let a = accel.abs().max(0.05);
                while (to - v).abs() > 1e-9 {
                    if raw.len() >= n {
                        break 'outer;
                    }
                    v = if to > v { (v + a * SAMPLE_DT).min(to) } else { (v - a * SAMPLE_DT).max(to) };
                    raw.push(v);
                }
            }
        }
    }
    while raw.len() < n {
        raw.push(v);
    }
    // Moving average over 0.5 s: bounded jerk, no steps in the set-point.
    let w = 25usize;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let lo = k.saturating_sub(w);
        let hi = (k + w).min(n - 1);
        let sum: f64 = (lo..=hi).map(|j| raw[j]).sum();
        out.push(sum / (hi - lo + 1) as f64);
    }
    // Exact zero at standstill phases (the controller holds the brake there).
    for v in &mut out {
        if *v < 1e-3 {
            *v = 0.0;
        }
    }
    out
}

/// Builds the plan of `traj` for `n` output samples. `rng` gives the small run-to-run variation
/// of the driver script (start delay, exact set-points) and the free parameters of the
/// pre-training manoeuvres.
pub fn plan(traj: &Trajectory, n: usize, rng: &mut ChaCha8Rng) -> Plan {
    let dur = n as f64 * SAMPLE_DT;
    let kmh = 1.0 / 3.6;
    let (phases, path_fn): (Vec<Phase>, PathFn) = match *traj {
        Trajectory::Checkup => {
            let start = 1.0 + uniform(rng, -0.1, 0.1);
            let v = 50.0 * kmh * (1.0 + uniform(rng, -0.01, 0.01));
            let acc = 2.0 * (1.0 + uniform(rng, -0.03, 0.03));
            let t_acc = v / acc;
            let brake_at = 19.0 + uniform(rng, -0.15, 0.15);
            let hold = (brake_at - start - t_acc).max(0.5);
            let lc0 = 75.0 + uniform(rng, -1.0, 1.0);
            let lc_len = 40.0;
            let width = 3.5;
            (
                vec![
                    Phase::Hold(start),
                    Phase::Ramp { to: v, accel: acc },
                    Phase::Hold(hold),
                    Phase::Ramp { to: 0.0, accel: 5.0 },
                ],
                Box::new(move |s: f64| {
                    let u = ((s - lc0) / lc_len).clamp(0.0, 1.0);
                    (s, width * 0.5 * (1.0 - (std::f64::consts::PI * u).cos()))
                }),
            )
        }
        Trajectory::Straight { v_max_kmh } => {
            let acc = uniform(rng, 1.5, 3.0);
            let dec = uniform(rng, 3.0, 6.0);
            let start = uniform(rng, 0.5, 1.5);
            // Cap the speed so that accelerating, a short hold and braking fit the duration.
            let avail = (dur - start - 2.0).max(2.0);
            let v_fit = avail / (1.0 / acc + 1.0 / dec) * 0.8;
            let v = (v_max_kmh * kmh).min(v_fit).max(2.0);
            let hold = (avail - v / acc - v / dec).max(0.0) * uniform(rng, 0.5, 0.9);
            (
                vec![
                    Phase::Hold(start),
                    Phase::Ramp { to: v, accel: acc },
                    Phase::Hold(hold),
                    Phase::Ramp { to: 0.0, accel: dec },
                ],
                Box::new(|s: f64| (s, 0.0)),
            )
        }
        Trajectory::Circle { radius_m, v_kmh } => {
            let acc = uniform(rng, 1.0, 2.0);
            let v = v_kmh * kmh;
            let start = uniform(rng, 0.5, 1.5);
            let hold = (dur - start - v / acc - v / 3.0 - 1.0).max(0.0);
            let left = rng_sign(rng);
            let r = radius_m;
            (
                vec![
                    Phase::Hold(start),
                    Phase::Ramp { to: v, accel: acc },
                    Phase::Hold(hold),
                    Phase::Ramp { to: 0.0, accel: 3.0 },
                ],
                Box::new(move |s: f64| {
                    // 10 m straight run-in, then the circle.
                    if s < 10.0 {
                        (s, 0.0)
                    } else {
                        let a = (s - 10.0) / r;
                        (10.0 + r * a.sin(), left * r * (1.0 - a.cos()))
                    }
                }),
            )
        }
        Trajectory::Slalom { v_kmh, spacing_m, amplitude_m } => {
            let acc = uniform(rng, 1.5, 2.5);
            let v = v_kmh * kmh;
            let start = uniform(rng, 0.5, 1.5);
            let hold = (dur - start - v / acc - v / 4.0 - 1.0).max(0.0);
            let run_in = v * v / (2.0 * acc) + 5.0;
            (
                vec![
                    Phase::Hold(start),
                    Phase::Ramp { to: v, accel: acc },
                    Phase::Hold(hold),
                    Phase::Ramp { to: 0.0, accel: 4.0 },
                ],
                Box::new(move |s: f64| {
                    let u = (s - run_in).max(0.0);
                    let fade = (u / spacing_m).min(1.0);
                    (s, fade * amplitude_m * (std::f64::consts::PI * u / spacing_m).sin())
                }),
            )
        }
        Trajectory::StopAndGo { v_max_kmh } => {
            let mut phases = vec![Phase::Hold(uniform(rng, 0.5, 1.5))];
            let mut t = 0.0;
            while t < dur {
                let v = uniform(rng, 0.35, 1.0) * v_max_kmh * kmh;
                let acc = uniform(rng, 1.5, 3.0);
                let dec = uniform(rng, 2.0, 5.0);
                let hold = uniform(rng, 0.5, 4.0);
                let stand = uniform(rng, 1.0, 3.0);
                phases.push(Phase::Ramp { to: v, accel: acc });
                phases.push(Phase::Hold(hold));
                phases.push(Phase::Ramp { to: 0.0, accel: dec });
                phases.push(Phase::Hold(stand));
                t += v / acc + hold + v / dec + stand;
            }
            (phases, Box::new(|s: f64| (s, 0.0)))
        }
    };
    let v_ref = speed_profile(&phases, n);
    let mut a_ref = vec![0.0; n];
    for (k, ar) in a_ref.iter_mut().enumerate() {
        let a = k.saturating_sub(1);
        let b = (k + 1).min(n - 1);
        if b > a {
            *ar = (v_ref[b] - v_ref[a]) / ((b - a) as f64 * SAMPLE_DT);
        }
    }
    let length: f64 = v_ref.iter().sum::<f64>() * SAMPLE_DT + 150.0;
    Plan { path: Path::from_fn(length, 0.5, path_fn), v_ref, a_ref }
}

fn rng_sign(rng: &mut ChaCha8Rng) -> f64 {
    if uniform(rng, 0.0, 1.0) < 0.5 { -1.0 } else { 1.0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::noise::stream;

    #[test]
    fn checkup_reaches_50_kmh_changes_lane_and_stops() {
        let p = plan(&Trajectory::Checkup, 2501, &mut stream(1, 1));
        let vmax = p.v_ref.iter().cloned().fold(0.0, f64::max);
        assert!((vmax - 50.0 / 3.6).abs() < 0.3, "{vmax}");
        assert_eq!(p.v_ref[0], 0.0);
        assert_eq!(*p.v_ref.last().unwrap(), 0.0);
        let amin = p.a_ref.iter().cloned().fold(0.0, f64::min);
        assert!(amin < -4.0, "firm brake: {amin}");
        let end = p.path.at(200.0);
        assert!((end.y - 3.5).abs() < 1e-9);
        let kmax = p.path.pts.iter().map(|q| q.kappa.abs()).fold(0.0, f64::max);
        assert!(kmax > 0.005 && kmax < 0.02, "{kmax}");
    }

    #[test]
    fn projection_gives_signed_deviation_and_follows_laps() {
        let p = plan(&Trajectory::Circle { radius_m: 20.0, v_kmh: 30.0 }, 6001, &mut stream(2, 1));
        let q = p.path.at(60.0);
        let left = (-q.psi.sin(), q.psi.cos());
        let pr = p.path.project(q.x + 0.3 * left.0, q.y + 0.3 * left.1, 110);
        assert!((pr.lateral - 0.3).abs() < 0.02 && (pr.s - 60.0).abs() < 0.1, "{pr:?}");
        // After a full lap the same site position projects to the later arc length.
        let lap = 2.0 * std::f64::consts::PI * 20.0;
        let q2 = p.path.at(60.0 + lap);
        let pr2 = p.path.project(q2.x, q2.y, ((60.0 + lap) / 0.5) as usize - 3);
        assert!((pr2.s - 60.0 - lap).abs() < 0.5, "{pr2:?}");
    }
}
