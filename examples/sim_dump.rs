//! Dev tool: simulate one checkup run (optionally with a defect) and print it as CSV.
//! `cargo run --example sim_dump -- <instance> <seed> [defect severity corner] > run.csv`
use checkup::sim::*;
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let inst: u8 = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let seed: u64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let mut spec = RunSpec::checkup(inst, seed);
    if let (Some(k), Some(s)) = (a.get(3), a.get(4)) {
        spec.defect = Some(Defect {
            kind: k.parse().expect("defect"),
            severity: s.parse().expect("severity"),
            corner: a
                .get(5)
                .map(|c| c.parse().expect("corner"))
                .unwrap_or(Corner::Fl),
        });
    }
    if let Some(w) = a.get(6) {
        spec.weather = w.parse().expect("weather");
    }
    let t0 = std::time::Instant::now();
    let run = simulate(&spec).expect("simulate");
    eprintln!("simulated in {:?}", t0.elapsed());
    let names: Vec<&str> = CHANNELS.iter().map(|c| c.name).collect();
    println!("time,{}", names.join(","));
    for (k, t) in run.time.iter().enumerate() {
        let row: Vec<String> = run.values[k * N_CHANNELS..(k + 1) * N_CHANNELS]
            .iter()
            .map(|v| v.to_string())
            .collect();
        println!("{t},{}", row.join(","));
    }
}
