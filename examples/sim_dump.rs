//! Dev tool: simulate one checkup run (optionally with a defect) and print it as CSV.
//!
//! `cargo run --example sim_dump -- <instance> <seed> [<defect> <severity> [<corner> [<weather>]]] > run.csv`
use checkup::sim::*;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let inst: u8 = a.get(1).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let seed: u64 = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let mut spec = RunSpec::checkup(inst, seed);
    if let (Some(k), Some(s)) = (a.get(3), a.get(4)) {
        spec.defect = Some(Defect {
            kind: k.parse()?,
            severity: s.parse()?,
            corner: a.get(5).map(|c| c.parse()).transpose()?.unwrap_or(Corner::Fl),
        });
    }
    if let Some(w) = a.get(6) {
        spec.weather = w.parse()?;
    }
    let run = simulate(&spec)?;
    let names: Vec<&str> = CHANNELS.iter().map(|c| c.name).collect();
    println!("time,{}", names.join(","));
    for (k, t) in run.time.iter().enumerate() {
        let row: Vec<String> = run.values[k * N_CHANNELS..(k + 1) * N_CHANNELS].iter().map(|v| v.to_string()).collect();
        println!("{t},{}", row.join(","));
    }
    Ok(())
}
