//! Argument parsing and dispatch. Each subcommand lives in its own file and only translates
//! between the command line and the library.

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

mod bench;
mod common;
mod compare;
mod demo;
mod evaluate;
mod experiment;
mod history;
mod history_args;
mod inspect;
mod motion_args;
mod score;
mod simulate;
mod train;
mod tune;
mod watch;

/// Exit code for errors (bad input, I/O). `score` uses 1 for "anomalous", so errors are 2.
pub const EXIT_ERROR: u8 = 2;

#[derive(Parser, Debug)]
#[command(
    name = "checkup",
    version,
    about = "Self-diagnosis for mobile robots from their own sensor logs (GRU-VAE + KNN anomaly detection)",
    long_about = None
)]
struct Cli {
    /// More log output (repeat for more); logs go to stderr. `RUST_LOG` overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Show what a dataset folder or a run file holds, or why it is invalid.
    Inspect(inspect::Args),
    /// Write a simulated dataset of the robot's checkup run (paper or small preset).
    Simulate(simulate::Args),
    /// Fit scaler, GRU-VAE, KNN reference set and threshold; write a model bundle.
    Train(train::Args),
    /// Score runs with a model bundle: anomaly score, verdict and the channels that caused it.
    Score(score::Args),
    /// Score a run while it is recorded (a file being appended to, or standard input).
    Watch(watch::Args),
    /// A fleet's run history: runs over time per robot, trends, robots whose score is rising.
    History(history::Args),
    /// Metrics of a model on a dataset's val and test splits.
    Evaluate(evaluate::Args),
    /// One channel of one run reconstructed by several models, each model's s_f and verdict.
    Compare(compare::Args),
    /// Hyper-parameter search (TPE) on validation AUROC, persisted in a study file.
    Tune(tune::Args),
    /// The paper's protocol: tune, train and compare the eight configurations.
    Experiment(experiment::Args),
    /// Simulate a small dataset, train, evaluate and print the metrics: the quickest tour.
    Demo(demo::Args),
    /// Time the numeric core on the paper's shapes (compare with the PyTorch reference).
    Bench(bench::Args),
}

/// The configuration keys, listed under every subcommand that takes `--set` (`--help`), derived
/// from their declarations.
fn with_keys_help(mut cmd: clap::Command) -> clap::Command {
    let keys =
        format!("Configuration keys (--set section.key=value; defaults shown):\n{}", checkup::config::keys_help());
    for name in ["train", "tune", "experiment", "demo"] {
        cmd = cmd.mut_subcommand(name, |c| c.after_long_help(keys.clone()));
    }
    cmd
}

/// An error and its causes, each said once: library errors often embed their source in their
/// own message already, and `{:#}` would repeat it.
pub fn error_text(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    text
}

/// Restores the default action of SIGPIPE, so `checkup ... | head` ends quietly when the reader
/// goes away (the shell's conventional status 141), as other command-line tools do, instead of
/// the write failing inside `println!` and panicking.
#[cfg(unix)]
fn default_sigpipe() {
    // SAFETY: `signal` with SIG_DFL for SIGPIPE is async-signal-safe and is called once at
    // start-up, before any thread exists; no handler of ours is replaced.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

#[cfg(not(unix))]
fn default_sigpipe() {}

pub fn main() -> ExitCode {
    default_sigpipe();
    let matches = with_keys_help(Cli::command()).get_matches();
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    init_logging(cli.verbose);
    let result = match cli.command {
        Command::Inspect(a) => inspect::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Train(a) => train::run(a),
        Command::Score(a) => score::run(a),
        Command::Watch(a) => watch::run(a),
        Command::History(a) => history::run(a),
        Command::Evaluate(a) => evaluate::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Tune(a) => tune::run(a),
        Command::Experiment(a) => experiment::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", error_text(&e));
            ExitCode::from(EXIT_ERROR)
        }
    }
}

fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("checkup={default}")));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}
