//! Times `checkup::data::read_run` on run files (the reading-speed figures of the README):
//!
//!     cargo run --release --example read_speed -- [--reps N] RUN_FILE...
//!
//! Each file is read once as warm-up (page cache), then `N` times (default 50); the median,
//! minimum and maximum wall time per read are printed. MDF4 runs are resampled onto their
//! fastest group's rate as `read_run` always does; CSV runs are read and checked as they are.

use std::path::PathBuf;
use std::time::Instant;

use checkup::data::{ReadOptions, read_run};

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut reps = 50usize;
    if let Some(i) = args.iter().position(|a| a == "--reps") {
        reps = args.get(i + 1).and_then(|v| v.parse().ok()).expect("--reps N");
        args.drain(i..i + 2);
    }
    for a in args {
        let path = PathBuf::from(a);
        let run = match read_run(&path, &ReadOptions::default()) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(2);
            }
        };
        let mut t: Vec<f64> = (0..reps)
            .map(|_| {
                let s = Instant::now();
                std::hint::black_box(read_run(&path, &ReadOptions::default()).expect("read before"));
                s.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        t.sort_by(f64::total_cmp);
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        println!(
            "{}: {} steps x {} channels, {} bytes: median {:.3} ms (min {:.3} max {:.3}) over {reps} reads",
            path.display(),
            run.len(),
            run.n_channels(),
            bytes,
            t[reps / 2],
            t[0],
            t[reps - 1]
        );
    }
}
