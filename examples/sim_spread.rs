//! Which operating condition makes the simulator's normal runs look anomalous, measured without
//! training: the whole-run statistics score `s_stat` (`src/statistics.rs`, the detector's
//! default reference and spread) of the paper preset's val and test runs against its train + knn
//! runs, per test group, and again with one condition of every val/test run set to what the
//! train split has (its tracks, instance 2, dry road, a target on, low wear). A condition whose
//! removal lowers the normal runs' scores most is the one out of proportion; the defects' scores
//! show what the statistics can still see.
//!
//! `cargo run --release --example sim_spread -- [--small] [--write DIR] [seed, default 0] [variant ...]`
//!
//! `--small`: the small preset (the demo's) instead of the paper preset.
//!
//! With `--write DIR` each variant's data set (train, knn and the changed val and test runs; no
//! pretrain split) is also written to `DIR/<variant>`, so a trained model can score it
//! (`checkup evaluate --model M --data DIR/train-tracks`): the same question for the sequence
//! model.
//!
//! Variants (default: all): `as-is`, `train-tracks`, `instance-2`, `dry`, `target`, `low-wear`;
//! joined by `+` (`instance-2+dry+target`) a variant changes several conditions at once.
use checkup::config::StatisticsSpread;
use checkup::sim::*;
use checkup::statistics::{RunMoments, StatisticsReference};
use std::collections::BTreeMap;

const TOP: usize = 3;
const STAT_NAMES: [&str; 5] = ["mean", "sd", "min", "max", "rough"];

fn moments(specs: &[RunSpec]) -> Vec<RunMoments> {
    let chunk = specs.len().div_ceil(2).max(1);
    std::thread::scope(|s| {
        let parts: Vec<_> = specs
            .chunks(chunk)
            .map(|c| {
                s.spawn(move || {
                    c.iter()
                        .map(|spec| RunMoments::of(&simulate(spec).expect("valid preset spec").values, N_CHANNELS))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        parts.into_iter().flat_map(|p| p.join().expect("simulation thread")).collect()
    })
}

/// The median of `xs` (not empty).
fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n % 2 == 1 { xs[n / 2] } else { 0.5 * (xs[n / 2 - 1] + xs[n / 2]) }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1).peekable();
    let preset = if args.peek().map(String::as_str) == Some("--small") {
        args.next();
        Preset::Small
    } else {
        Preset::Paper
    };
    let write = if args.peek().map(String::as_str) == Some("--write") {
        args.next();
        Some(std::path::PathBuf::from(args.next().ok_or("--write needs a folder")?))
    } else {
        None
    };
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(0);
    let mut variants: Vec<String> = args.collect();
    if variants.is_empty() {
        variants = ["as-is", "train-tracks", "instance-2", "dry", "target", "low-wear"].map(String::from).to_vec();
    }
    let specs = preset_specs(preset, seed);
    let reference: Vec<RunSpec> =
        specs.iter().filter(|s| matches!(s.split, Split::Train | Split::Knn)).cloned().collect();
    let r = StatisticsReference::fit(&moments(&reference), StatisticsSpread::Tail).ok_or("no reference")?;
    let labelled: Vec<RunSpec> =
        specs.iter().filter(|s| matches!(s.split, Split::Val | Split::Test)).cloned().collect();
    println!("track positions (the train split drives 0-2):");
    for t in 0..N_TRACKS {
        let p = checkup::sim::conditions::track_params(t);
        println!(
            "  {t}: roughness Gd {:.1}e-6 m^3, joints every {:.1} m ({:.1} mm), slope {:+.4} / {:+.4}, gps x{:.2}",
            p.roughness_gd * 1e6,
            p.joint_spacing_m,
            p.joint_depth_m * 1e3,
            p.slope_xy[0],
            p.slope_xy[1],
            p.gps_multipath
        );
    }
    println!("seed {seed}: {} reference runs (train + knn), {} val/test runs", reference.len(), labelled.len());
    for v in &variants {
        let changed: Vec<RunSpec> = labelled
            .iter()
            .cloned()
            .map(|mut s| {
                for part in v.split('+') {
                    match part {
                        "as-is" => {}
                        "train-tracks" => s.track %= 3,
                        "instance-2" => s.instance = 2,
                        "dry" => s.weather = Weather::Dry,
                        "target" => s.target = true,
                        "low-wear" => s.wear = s.wear.min(0.05),
                        other => panic!("unknown variant {other:?}"),
                    }
                }
                s
            })
            .collect();
        if let Some(dir) = &write {
            let all: Vec<RunSpec> = reference.iter().chain(&changed).cloned().collect();
            write_runs(&all, &dir.join(v), &|_, _| {})?;
        }
        let ms = moments(&changed);
        // Per split and label: s_stat of each run; per group of normal runs: the median, and the
        // channel statistic with the largest evidence most often.
        let mut by_group: BTreeMap<String, Vec<(f64, String)>> = BTreeMap::new();
        let mut pooled: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for (s, m) in changed.iter().zip(&ms) {
            let z = r.evidence(m);
            let mut order: Vec<usize> = (0..z.len()).collect();
            order.sort_by(|&a, &b| z[b].total_cmp(&z[a]));
            let score = order.iter().take(TOP).map(|&i| z[i]).sum::<f64>() / TOP as f64;
            let what = order[..TOP]
                .iter()
                .map(|&i| format!("{}.{}", CHANNELS[i / r.per_channel].name, STAT_NAMES[i % r.per_channel]))
                .collect::<Vec<_>>()
                .join(" ");
            let kind = s.defect.as_ref().map(|d| d.kind.to_string()).unwrap_or_else(|| "normal".into());
            by_group.entry(format!("{} {}", s.split, s.group)).or_default().push((score, what));
            pooled.entry(format!("{} {kind}", s.split)).or_default().push(score);
        }
        println!("\n== {v}: median s_stat per split and kind (min-max)");
        for (k, xs) in &pooled {
            let (lo, hi) = xs.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
            println!("  {k:22} {:6.2}  ({lo:.2}-{hi:.2}, n {})", median(xs.clone()), xs.len());
        }
        println!("  per group: median s_stat; the channel statistics most often among a run's top {TOP} (runs)");
        for (g, xs) in &by_group {
            let mut count: BTreeMap<&str, usize> = BTreeMap::new();
            for (_, w) in xs {
                for stat in w.split(' ') {
                    *count.entry(stat).or_default() += 1;
                }
            }
            let mut common: Vec<(&str, usize)> = count.into_iter().collect();
            common.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
            let common: Vec<String> = common.iter().take(3).map(|(w, n)| format!("{w} ({n})")).collect();
            let med = median(xs.iter().map(|x| x.0).collect());
            println!("    {g:36} {med:6.2} of {}  {}", xs.len(), common.join(", "));
        }
    }
    Ok(())
}
