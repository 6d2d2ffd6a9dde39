//! `offbpg bandit …` (being built: see its issue).

use std::process::ExitCode;

use crate::ui::Ui;

#[derive(Debug, clap::Subcommand)]
pub enum BanditCommand {
    /// Seed Figs. 1-2.
    Figures,
}

pub fn run(_cmd: BanditCommand, _ui: &Ui) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`offbpg bandit` is not built yet")
}
