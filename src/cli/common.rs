//! Pieces the subcommands share: configuration from file + `--set`, progress display, Ctrl-C.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use std::collections::BTreeSet;
use std::ops::ControlFlow;

use anyhow::{Context, Result};
use checkup::config::{Checked, Config, override_key};
use checkup::progress::{Cancel, Event, Phase, Sink, Stop};
use checkup::train::EpochRecord;
use indicatif::{ProgressBar, ProgressStyle};

/// `--config FILE` and repeated `--set section.key=value`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ConfigArgs {
    /// Start from a named configuration instead of the defaults: `paper` (the paper's tuned
    /// model, presets/paper.toml). `--config` and `--set` apply on top of it.
    #[arg(long, value_name = "NAME")]
    pub preset: Option<String>,
    /// Configuration file (TOML; see checkup.toml). Keys left out keep their defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set model.hidden=256` (repeatable; applied after the file).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    pub fn load(&self) -> Result<Checked> {
        Ok(Config::from_layers(self.preset.as_deref(), self.config.as_deref(), &self.set)?)
    }

    /// The keys (`section.key`) the user set, by `--config` file or `--set`: a command's own
    /// choice for them must yield, and the tuner does not search them.
    pub fn fixed_keys(&self) -> Result<BTreeSet<String>> {
        let mut keys = BTreeSet::new();
        if let Some(path) = &self.config {
            let text = checkup::config::read_config_text(path)?;
            let table: toml::Table = text.parse().with_context(|| format!("{}: invalid TOML", path.display()))?;
            for (section, v) in &table {
                if let Some(t) = v.as_table() {
                    keys.extend(t.keys().map(|k| format!("{section}.{k}")));
                }
            }
        }
        for s in &self.set {
            keys.insert(override_key(s)?);
        }
        Ok(keys)
    }

    /// Whether the user set `key` (`section.key`), so a command's own choice must yield.
    pub fn sets(&self, key: &str) -> bool {
        self.set.iter().any(|s| override_key(s).is_ok_and(|k| k == key))
    }
}

static CANCEL: AtomicBool = AtomicBool::new(false);

/// Installs a Ctrl-C handler: the first press asks long work to stop at the next safe point (the
/// results so far are kept and written); a second press exits at once.
pub fn cancel_flag() -> &'static AtomicBool {
    static INSTALLED: std::sync::Once = std::sync::Once::new();
    INSTALLED.call_once(|| {
        let _ = ctrlc::set_handler(|| {
            if CANCEL.swap(true, Ordering::SeqCst) {
                eprintln!("\ninterrupted again: exiting");
                std::process::exit(130);
            }
            eprintln!("\ninterrupt: finishing the current step and keeping the results so far (Ctrl-C again to abort)");
        });
    });
    &CANCEL
}

pub fn bar(len: u64, template: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "),
    );
    pb.enable_steady_tick(Duration::from_millis(200));
    pb
}

/// Shows training and fitting progress on stderr: a bar per epoch (batches), a line per epoch
/// with its losses and throughput, a bar per inference phase, notes, experiment stages and trial
/// lines; and stops the work at the next event after Ctrl-C.
pub struct Progress {
    pb: RefCell<Option<ProgressBar>>,
    phase: RefCell<String>,
    pub quiet: bool,
    cancel: &'static AtomicBool,
}

impl Progress {
    pub fn new(quiet: bool) -> Self {
        Progress { pb: RefCell::new(None), phase: RefCell::new(String::new()), quiet, cancel: cancel_flag() }
    }
    fn finish(&self) {
        if let Some(pb) = self.pb.borrow_mut().take() {
            pb.finish_and_clear();
        }
    }
    fn epoch_line(&self, r: &EpochRecord, improved: bool) {
        let hold = r
            .holdout_loss
            .map(|h| format!("  hold-out {h:.4}{}", if improved { " *" } else { "" }))
            .unwrap_or_default();
        eprintln!(
            "{} epoch {:>3}: loss {:.4} (recon {:.4}, kl {:.3}){hold}  {:.1} s, {:.0} windows/s",
            self.phase.borrow(),
            r.epoch,
            r.train_loss,
            r.train_recon,
            r.train_kl,
            r.seconds,
            r.windows as f64 / r.seconds.max(1e-9)
        );
    }
}

impl Sink for Progress {
    fn event(&self, e: &Event<'_>) -> ControlFlow<Stop> {
        match *e {
            Event::Phase { phase, runs } => {
                self.finish();
                *self.phase.borrow_mut() = phase.to_string();
                if !self.quiet {
                    match phase {
                        Phase::Reference | Phase::Threshold => {
                            let what = if phase == Phase::Reference {
                                "KNN reference set"
                            } else {
                                "val scores for the threshold"
                            };
                            let pb = bar(runs as u64, "{prefix} [{bar:30}] {pos}/{len} runs ({elapsed}, eta {eta})");
                            pb.set_prefix(what.to_string());
                            *self.pb.borrow_mut() = Some(pb);
                        }
                        _ => eprintln!("{phase}: {runs} runs"),
                    }
                }
            }
            Event::Member { index, total, seed } => {
                self.finish();
                if !self.quiet {
                    eprintln!("ensemble member {}/{total} (seed {seed})", index + 1);
                }
            }
            Event::Note(m) => {
                self.finish();
                eprintln!("note: {m}");
            }
            Event::RunDone { done, total } => {
                if let Some(pb) = self.pb.borrow().as_ref() {
                    pb.set_position(done as u64);
                    if done == total {
                        pb.finish_and_clear();
                    }
                }
            }
            Event::EpochStart { epoch, batches } => {
                self.finish();
                if !self.quiet {
                    let pb =
                        bar(batches as u64, "{prefix} [{bar:30}] {pos}/{len} batches {msg} ({elapsed}, eta {eta})");
                    pb.set_prefix(format!("{} epoch {epoch}", self.phase.borrow()));
                    *self.pb.borrow_mut() = Some(pb);
                }
            }
            Event::Batch { done, loss } => {
                if let Some(pb) = self.pb.borrow().as_ref() {
                    pb.set_position(done as u64);
                    if done.is_multiple_of(8) {
                        pb.set_message(format!("loss {loss:.4}"));
                    }
                }
            }
            Event::EpochEnd { record, improved, .. } => {
                self.finish();
                if !self.quiet {
                    self.epoch_line(record, improved);
                }
            }
            Event::Stage(m) => {
                self.finish();
                eprintln!("== {m}");
            }
            Event::TrialStart { study, trial } => {
                let p: Vec<String> = trial.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
                eprintln!("{study} trial #{} starts: {}", trial.number, p.join(" "));
            }
            Event::TrialEnd { study, trial } => println!("{study} {}", trial.summary_line()),
        }
        // Ctrl-C stops the work at the next event, as the library's `Cancel` sink says.
        Cancel(self.cancel).event(e)
    }
}

/// `path` with `suffix` appended to its file name (`model.checkup` -> `model.checkup.losses.csv`).
pub fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push(suffix);
    PathBuf::from(s)
}

/// Creates a report folder, naming it in the error.
pub fn report_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the report folder", dir.display()))
}

/// Three significant digits for tables (`0.936`, `12.3`, `1.23e-5`).
pub fn num(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) { format!("{v:.3e}") } else { format!("{v:.3}") }
}
