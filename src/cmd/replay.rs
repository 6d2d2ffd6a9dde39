//! `offbpg replay DIR [ADDR]`: serve a finished run's log over the Foxglove WebSocket protocol,
//! with playback control (play, pause, seek, speed) from the client.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

use anyhow::Context;
use episode_log::{ReplayLog, ReplayOptions, ReplayServer};

use crate::cmd::heading;
use crate::ui::Ui;
use train::run::signals;

/// Serve DIR/episodes.mcap on ADDR until Ctrl-C. Foxglove: Open connection → Foxglove
/// WebSocket → ws://ADDR, then use the playback bar to play, pause, seek and change speed.
/// Playback waits until a client subscribes to a topic. Ctrl-C (or SIGTERM) stops the server;
/// the exit status is then 128 + the signal, as for train.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The run's folder (the one holding episodes.mcap), e.g. logs/reacher-bpg-0.
    #[arg(value_name = "DIR")]
    dir: PathBuf,
    /// Address to serve on (host:port; port 0 lets the system pick one).
    #[arg(value_name = "ADDR", default_value = episode_log::live::DEFAULT_ADDR)]
    addr: String,
    /// Simulated seconds per wall-clock second until a client changes it.
    #[arg(help_heading = heading::PLAYBACK)]
    #[arg(long, default_value_t = 1.0, value_name = "X")]
    speed: f32,
    /// Start paused: nothing is sent until a client presses play.
    #[arg(help_heading = heading::PLAYBACK)]
    #[arg(long)]
    paused: bool,
}

pub fn run(args: ReplayArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    let Ok(addr) = args.addr.parse::<std::net::SocketAddr>() else {
        anyhow::bail!(
            "ADDR {:?} is not an IP address and port such as 127.0.0.1:8765",
            args.addr
        );
    };
    if !(args.speed.is_finite() && args.speed > 0.0) {
        anyhow::bail!("--speed must be a positive number, got {}", args.speed);
    }
    let log = ReplayLog::open_dir(&args.dir)?;
    let (start, end) = log.time_range();
    let (messages, topics) = (log.message_count(), log.topics().len());
    let stop = signals::install_with_note(signals::REPLAY_NOTE);
    let mut server = ReplayServer::start(
        log,
        addr,
        ReplayOptions {
            speed: args.speed,
            paused: args.paused,
        },
    )?;
    ui.result(&format!(
        "replay: serving {} ({messages} messages on {topics} topics, {:.1} s of simulated time) \
         on ws://{} (Foxglove or Lichtblick: Open connection); Ctrl-C stops",
        args.dir.join(episode_log::replay::EPISODES_FILE).display(),
        end.saturating_sub(start) as f64 * 1e-9,
        server.addr()
    ));
    let finished = server
        .wait(|| !stop.load(Ordering::SeqCst))
        .context("replaying")?;
    server.stop().context("replaying")?;
    if finished {
        Ok(ExitCode::SUCCESS)
    } else {
        ui.result(&format!("replay: stopped by {}", signals::name()));
        Ok(ExitCode::from(signals::exit_status()))
    }
}
