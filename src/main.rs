//! `offbpg`: train robot-arm policies with Off-BPG (active Bayesian-quadrature sampling) and
//! compare how many simulated rollouts each method needs.
//!
//! The binary only parses arguments, draws progress bars and prints results and errors; every
//! computation, file and run folder is the library crates' (`gp-core`, `policy`, `sim`,
//! `train`, `experiments`, `episode-log`, `rl-stats`).

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

mod cmd;
mod ui;

/// Off-policy Bayesian policy gradient on simulated arms.
///
/// Off-BPG models the policy-gradient integral with a Gaussian process and picks each rollout
/// where it shrinks the gradient's posterior (Bayesian-quadrature) variance most, instead of
/// sampling passively from the policy. Every command is reproducible from its --seed.
#[derive(Debug, Parser)]
#[command(name = "offbpg", version, about, long_about)]
struct Cli {
    /// Hide progress bars (errors and final summaries are still printed).
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Reproduce the seed paper's 1-D bandit experiments (Figs. 1-4).
    #[command(subcommand)]
    Bandit(cmd::bandit::BanditCommand),
    /// Measure simulation speed: raw mj_step against our environment step, and rollouts/s.
    Bench(cmd::bench::BenchArgs),
    /// Measure the cost of one active pick as the design grows against one pendulum rollout.
    BenchPick(cmd::bench_pick::BenchPickArgs),
    /// Train a policy on a MuJoCo task and log every episode to MCAP.
    Train(Box<cmd::train::TrainArgs>),
    /// Run several methods over several seeds and compare rollouts-to-threshold.
    Compare(Box<cmd::compare::CompareCmd>),
    /// Mean return of one fixed controller over many start states, with its standard error.
    Evaluate(cmd::evaluate::EvaluateArgs),
    /// Serve a finished run's log over the Foxglove WebSocket, with play, pause, seek and speed.
    Replay(cmd::replay::ReplayArgs),
    /// Draw a logged episode's scene (front and top views, SVG) from its episodes.mcap.
    RenderScene(cmd::render_scene::RenderSceneArgs),
}

/// The command line: the derived commands, with the argument groups made from flag groups.
fn command() -> clap::Command {
    Cli::command().mut_subcommand("train", cmd::train::add_groups)
}

/// Set in the environment, the binary prints its argument tree instead of running (read by
/// the test that tries extreme values on every flag, so that a new flag cannot escape it).
const LIST_ARGS_ENV: &str = "OFFBPG_LIST_ARGS";

/// One line per argument that takes a value, of every subcommand: the subcommand path
/// (space-separated), a tab, the argument (`--long`, or `<id>` for a positional), a tab,
/// `required` or `optional`.
fn list_args(cmd: &clap::Command, path: &mut Vec<String>, out: &mut String) {
    if !path.is_empty() {
        for a in cmd.get_arguments() {
            if !a.get_num_args().is_some_and(|n| n.takes_values()) {
                continue;
            }
            let name = match a.get_long() {
                Some(l) => format!("--{l}"),
                None => format!("<{}>", a.get_id()),
            };
            out.push_str(&format!(
                "{}\t{name}\t{}\n",
                path.join(" "),
                if a.is_required_set() {
                    "required"
                } else {
                    "optional"
                },
            ));
        }
    }
    for s in cmd.get_subcommands().filter(|c| c.get_name() != "help") {
        path.push(s.get_name().to_string());
        list_args(s, path, out);
        path.pop();
    }
}

fn main() -> ExitCode {
    if std::env::var_os(LIST_ARGS_ENV).is_some() {
        let mut out = String::new();
        let mut cmd = command();
        cmd.build();
        list_args(&cmd, &mut Vec::new(), &mut out);
        print!("{out}");
        return ExitCode::SUCCESS;
    }
    let cli = match Cli::from_arg_matches(&command().get_matches()) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    let ui = ui::Ui::new(cli.quiet);
    let result = match cli.command {
        Command::Bandit(c) => cmd::bandit::run(c, &ui),
        Command::Bench(a) => cmd::bench::run(a, &ui),
        Command::BenchPick(a) => cmd::bench_pick::run(a, &ui),
        Command::Train(a) => cmd::train::run(*a, &ui),
        Command::Compare(a) => cmd::compare::run(*a, &ui),
        Command::Evaluate(a) => cmd::evaluate::run(a, &ui),
        Command::Replay(a) => cmd::replay::run(a, &ui),
        Command::RenderScene(a) => cmd::render_scene::run(a, &ui),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {}", error_chain(&err));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line, outermost first, like anyhow's `{:#}`. Every library
/// error reports its cause through `source()` only, so each cause is printed exactly once.
fn error_chain(err: &anyhow::Error) -> String {
    err.chain()
        .map(|cause| cause.to_string())
        .collect::<Vec<_>>()
        .join(": ")
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn chain_prints_every_cause_in_order() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let err = anyhow::Error::new(io).context("cannot read x.xml");
        assert_eq!(error_chain(&err), "cannot read x.xml: no such file");
        let err = err.context("loading the task");
        assert_eq!(
            error_chain(&err),
            "loading the task: cannot read x.xml: no such file"
        );
    }
}
