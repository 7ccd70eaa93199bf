//! Generates a preset dataset, reports the time, size and the stats-kNN baseline's AUROC on the
//! test split (scaler fit on train + knn, k = 5).
//!
//! `cargo run --release --example sim_paper -- [paper|small] [seed] [out_dir]`
use checkup::baseline::StatsKnn;
use checkup::metrics::auroc;
use checkup::sim::*;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let preset: Preset = a.get(1).map(|s| s.as_str()).unwrap_or("paper").parse()?;
    let seed: u64 = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let out = std::path::PathBuf::from(a.get(3).cloned().unwrap_or_else(|| format!("target/sim-{preset}")));
    let t0 = Instant::now();
    let summary = write_dataset(preset, seed, &out, &|_, _| {})?;
    let dt = t0.elapsed();
    println!(
        "{preset} seed {seed}: {} runs, {} rows, {:.1} MB in {:.2} s -> {}",
        summary.runs,
        summary.rows,
        summary.bytes as f64 / 1e6,
        dt.as_secs_f64(),
        out.display()
    );
    // Baseline, in memory (same values as the files).
    let specs = preset_specs(preset, seed);
    let runs: Vec<SimRun> = specs.iter().map(simulate).collect::<Result<_, _>>()?;
    let refs: Vec<&[f32]> = specs
        .iter()
        .zip(&runs)
        .filter(|(s, _)| matches!(s.split, Split::Train | Split::Knn))
        .map(|(_, r)| r.values.as_slice())
        .collect();
    let b = StatsKnn::fit(&refs, N_CHANNELS, 5)?;
    for split in [Split::Val, Split::Test] {
        let mut scores = Vec::new();
        let mut labels = Vec::new();
        let mut rows = Vec::new();
        for (s, r) in specs.iter().zip(&runs).filter(|(s, _)| s.split == split) {
            let sc = b.score(&r.values)?;
            scores.push(sc);
            labels.push(s.label == Label::Anomalous);
            rows.push((s.group.clone(), s.defect.map(|d| (d.kind, d.severity)), sc));
        }
        println!("stats-knn {split} AUROC = {:.3}", auroc(&scores, &labels).unwrap_or(f64::NAN));
        if a.iter().any(|x| x == "-v") {
            for (g, d, s) in rows {
                println!("  {g:32} {:>24} {s:.2}", d.map(|(k, v)| format!("{k} {v}")).unwrap_or_default());
            }
        }
    }
    Ok(())
}
