//! `offbpg bench` (being built: see its issue).

use std::process::ExitCode;

use crate::ui::Ui;

#[derive(Debug, clap::Args)]
pub struct BenchArgs {}

pub fn run(_args: BenchArgs, _ui: &Ui) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`offbpg bench` is not built yet")
}
