//! `offbpg train` (being built: see its issue).

use std::process::ExitCode;

use crate::ui::Ui;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {}

pub fn run(_args: TrainArgs, _ui: &Ui) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`offbpg train` is not built yet")
}
