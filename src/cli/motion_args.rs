//! `[--reference RUN...] [--speed-channel NAME] [--position-channel NAME]`: the trajectory
//! figure of `score --report` and `compare` (the run's position and speed over time, normal
//! reference runs in grey behind it).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use checkup::data::Run;
use checkup::motion::{self, MotionChannels, SIM_SPEED_CHANNEL};
use checkup::report::TrajectoryPlot;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct MotionArgs {
    /// A normal run drawn in grey behind the run in the report's trajectory figure (repeat for more).
    #[arg(long = "reference", value_name = "RUN")]
    pub references: Vec<PathBuf>,
    /// Speed channel of the trajectory figure, m/s [default: the simulator's gps_velocity_lon_mps].
    #[arg(long, value_name = "NAME")]
    pub speed_channel: Option<String>,
    /// Position channel (m along the path) of the trajectory figure [default: the speed
    /// integrated over time].
    #[arg(long, value_name = "NAME")]
    pub position_channel: Option<String>,
}

impl MotionArgs {
    fn channels(&self) -> MotionChannels {
        MotionChannels {
            speed: self.speed_channel.clone().unwrap_or_else(|| SIM_SPEED_CHANNEL.to_string()),
            position: self.position_channel.clone(),
        }
    }

    /// The trajectory figure of `run` (`None` when its data lacks the default channels; an
    /// error when it lacks channels the user named or references were asked for), its
    /// references read with `read`.
    pub fn plot(
        &self,
        run: &Run,
        anomalous: Option<bool>,
        read: &dyn Fn(&Path) -> Result<Run>,
    ) -> Result<Option<TrajectoryPlot>> {
        let ch = self.channels();
        let named = self.speed_channel.is_some() || self.position_channel.is_some() || !self.references.is_empty();
        let missing = ch.missing(&run.channels);
        if !missing.is_empty() {
            if named {
                bail!(
                    "{}: no channel {} for the trajectory figure (set --speed-channel / --position-channel; the \
                     run's channels: {})",
                    run.source.display(),
                    missing.join(", "),
                    run.channels.join(", ")
                );
            }
            return Ok(None);
        }
        let mut references = Vec::new();
        for p in &self.references {
            let r = read(p).with_context(|| format!("{}: reference run", p.display()))?;
            let missing = ch.missing(&r.channels);
            if !missing.is_empty() {
                bail!("{}: reference run without channel {}", p.display(), missing.join(", "));
            }
            references.push(r);
        }
        let refs: Vec<&Run> = references.iter().collect();
        Ok(motion::trajectory_plot(run, anomalous, &refs, &ch))
    }
}
