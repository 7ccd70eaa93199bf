//! `checkup bench`

use std::process::ExitCode;

use anyhow::Result;
use checkup::bench::{self, BenchOptions};
use checkup::model::precision::Precision;

fn parse_precision(s: &str) -> Result<Precision, String> {
    s.parse()
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Timed repetitions per workload (after one warm-up); the training step uses at least 10.
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// Threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Only these workloads (comma-separated): infer_stateless_small, infer_stateless, infer_stateful, train_step.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Arithmetic of the stateless inference workloads: fp32, bf16 (AMX tiles; fp32 with a
    /// warning where the CPU has none) or auto. The stateful pass and the training step are fp32.
    #[arg(long, default_value = "fp32", value_parser = parse_precision)]
    pub precision: Precision,
    /// Print the results as JSON instead of lines.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    const KNOWN: [&str; 4] = ["infer_stateless_small", "infer_stateless", "infer_stateful", "train_step"];
    if let Some(bad) = a.only.iter().find(|o| !KNOWN.contains(&o.as_str())) {
        anyhow::bail!("unknown workload `{bad}` (known: {})", KNOWN.join(", "));
    }
    if let Some(note) = a.precision.fallback_note() {
        eprintln!("warning: {note}");
    }
    let opts = BenchOptions { reps: a.reps, threads: a.threads, only: a.only, precision: a.precision };
    if !a.json {
        println!("{}", bench::header(&opts));
    }
    let results = bench::run(&opts, |r| {
        if !a.json {
            println!("{}", r.line());
        }
    });
    if a.json {
        let v = serde_json::json!({ "engine": bench::header(&opts), "results": results });
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(ExitCode::SUCCESS)
}
