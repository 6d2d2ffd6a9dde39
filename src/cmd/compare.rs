//! `offbpg compare` (being built: see its issue).

use std::process::ExitCode;

use crate::ui::Ui;

#[derive(Debug, clap::Args)]
pub struct CompareArgs {}

pub fn run(_args: CompareArgs, _ui: &Ui) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`offbpg compare` is not built yet")
}
