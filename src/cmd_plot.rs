//! `swarmloc plot DIR`: redraws a study's figures from its CSV files.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct PlotArgs {
    /// A directory written by `swarmloc montecarlo`.
    pub dir: PathBuf,
}

pub fn run(args: &PlotArgs) -> Result<()> {
    if !args.dir.join("errors.csv").exists() {
        return Err(crate::cli::InputError(format!(
            "{} has no errors.csv (is it a montecarlo directory?)",
            args.dir.display()
        ))
        .into());
    }
    for stem in crate::plot::plot_dir(&args.dir)? {
        println!("{}", args.dir.join(format!("{stem}.png")).display());
        println!("{}", args.dir.join(format!("{stem}.svg")).display());
    }
    Ok(())
}
