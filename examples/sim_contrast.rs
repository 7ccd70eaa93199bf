//! How strongly each defect at the top of its severity range shows, channel by channel,
//! against the spread between normal runs: a quick check of the simulator's signal-to-variation
//! ratio before spending minutes on training.
//!
//! For each defect kind, `N` paired runs (same spec and seed, with and without the defect) over
//! instances 1-5 give the defect's effect on each channel's high-frequency content (RMS of the
//! first difference, `hf`) and on its level (RMS difference, in units of the channel's std); the
//! same figures between normal runs of different instances and weather are the yardstick.
//!
//! `cargo run --release --example sim_contrast -- [severity-fraction 0..1, default 1]`
use checkup::sim::*;

fn hf(x: &[f32]) -> f64 {
    let n = x.len().saturating_sub(1).max(1) as f64;
    (x.windows(2).map(|w| ((w[1] - w[0]) as f64).powi(2)).sum::<f64>() / n).sqrt()
}

fn std(x: &[f32]) -> f64 {
    let m = x.iter().map(|v| *v as f64).sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (*v as f64 - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
}

/// Per channel: (log ratio of hf, level change in stds) of `b` against `a`.
fn contrast(a: &SimRun, b: &SimRun) -> Vec<(f64, f64)> {
    (0..N_CHANNELS)
        .map(|c| {
            let (x, y) = (a.channel(c), b.channel(c));
            let floor = 10f64.powi(-(CHANNELS[c].decimals as i32));
            let lr = ((hf(&y) + floor) / (hf(&x) + floor)).ln();
            let d = (x.iter().zip(&y).map(|(p, q)| ((p - q) as f64).powi(2)).sum::<f64>() / x.len() as f64).sqrt();
            (lr, d / (std(&x) + floor))
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frac: f64 = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(1.0);
    let mut normal_spread = vec![(0.0f64, 0.0f64); N_CHANNELS];
    let mut n_pairs = 0.0;
    for i in 1..=5u8 {
        for (j, w) in [(i % 5 + 1, Weather::Dry), (i, Weather::Wet)] {
            let mut a = RunSpec::checkup(i, 100 + i as u64);
            let mut b = RunSpec::checkup(j, 200 + i as u64);
            a.weather = Weather::Dry;
            b.weather = w;
            let c = contrast(&simulate(&a)?, &simulate(&b)?);
            for (s, v) in normal_spread.iter_mut().zip(c) {
                s.0 += v.0.abs();
                s.1 += v.1;
            }
            n_pairs += 1.0;
        }
    }
    for s in &mut normal_spread {
        s.0 /= n_pairs;
        s.1 /= n_pairs;
    }
    for kind in DefectKind::ALL {
        let (lo, hi) = kind.severity_range();
        let severity = lo + frac * (hi - lo);
        let mut eff = vec![(0.0f64, 0.0f64); N_CHANNELS];
        for i in 1..=5u8 {
            let n = RunSpec::checkup(i, 300 + i as u64);
            let mut d = n.clone();
            d.label = Label::Anomalous;
            d.defect = Some(Defect { kind: *kind, severity, corner: kind.corners()[0] });
            let c = contrast(&simulate(&n)?, &simulate(&d)?);
            for (s, v) in eff.iter_mut().zip(c) {
                s.0 += v.0 / 5.0;
                s.1 += v.1 / 5.0;
            }
        }
        let mut order: Vec<usize> = (0..N_CHANNELS).collect();
        let key = |c: usize| (eff[c].0.abs() / (normal_spread[c].0 + 0.02)).max(eff[c].1 / (normal_spread[c].1 + 0.02));
        order.sort_by(|&a, &b| key(b).total_cmp(&key(a)));
        println!("{kind} {severity:.3} at {:?}:", kind.corners()[0]);
        for &c in order.iter().take(5) {
            println!(
                "  {:28} hf x{:.2} (normals differ x{:.2})  level {:.2} std (normals {:.2})",
                CHANNELS[c].name,
                eff[c].0.exp(),
                normal_spread[c].0.exp(),
                eff[c].1,
                normal_spread[c].1
            );
        }
    }
    Ok(())
}
