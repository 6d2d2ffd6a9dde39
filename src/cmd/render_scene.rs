//! `offbpg render-scene`: a picture of a logged episode, drawn from the log alone.
//!
//! The drawing (front and top views as SVG) is [`episode_log::render_scene`]; this command
//! parses the arguments, writes the file and prints what it drew.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use episode_log::render::{MAX_VIEW_PX, MIN_VIEW_PX};
use episode_log::{render_scene, LogError, RenderOptions};

use crate::ui::Ui;

#[derive(Debug, clap::Args)]
pub struct RenderSceneArgs {
    /// The episode log (a run's episodes.mcap).
    #[arg(value_name = "MCAP")]
    log: PathBuf,
    /// Which logged episode: 0 is the first whose scene is in the log, `last` the last (with
    /// train --log-every K the logged episodes are every K-th one).
    #[arg(long, default_value = "0", value_name = "K|last", value_parser = parse_episode, help_heading = "What to draw")]
    episode: Which,
    /// The moment of the episode: 0 is the reset pose, N the N-th pose update after it; past
    /// the end, the last [default: the last]
    #[arg(long, value_name = "N", help_heading = "What to draw")]
    frame: Option<usize>,
    /// Output SVG file.
    #[arg(long, value_name = "PATH", help_heading = "Output")]
    out: PathBuf,
    /// Width of each view in pixels (50 to 10000).
    #[arg(
        long,
        default_value_t = 420.0,
        value_name = "PX",
        help_heading = "Output"
    )]
    view_size: f64,
}

/// A logged episode by number, or the last one.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Which(Option<usize>);

fn parse_episode(s: &str) -> Result<Which, String> {
    if s == "last" {
        return Ok(Which(None));
    }
    s.parse::<usize>()
        .map(|k| Which(Some(k)))
        .map_err(|_| format!("expected a logged-episode number (0, 1, ...) or last, got {s:?}"))
}

pub fn run(args: RenderSceneArgs, ui: &Ui) -> anyhow::Result<ExitCode> {
    if !(args.view_size.is_finite() && (MIN_VIEW_PX..=MAX_VIEW_PX).contains(&args.view_size)) {
        bail!(
            "--view-size must be {MIN_VIEW_PX} to {MAX_VIEW_PX} pixels, got {}",
            args.view_size
        );
    }
    if args.out.is_dir() {
        bail!(
            "--out {} is a folder; give the SVG file to write (e.g. {})",
            args.out.display(),
            args.out.join("scene.svg").display()
        );
    }
    // The picture never replaces the log it is drawn from (any spelling of the same file).
    if let (Ok(a), Ok(b)) = (
        std::fs::canonicalize(&args.log),
        std::fs::canonicalize(&args.out),
    ) {
        if a == b {
            bail!(
                "--out {} is the log it would be drawn from; choose another file",
                args.out.display()
            );
        }
    }
    let opts = RenderOptions {
        episode: args.episode.0,
        frame: args.frame,
        view_px: args.view_size,
    };
    let image = render_scene(&args.log, &opts).map_err(|e| match e {
        LogError::NoSuchEpisode { episode, .. } => {
            anyhow::Error::new(e).context(format!("--episode {episode}"))
        }
        e => e.into(),
    })?;
    // Written whole, then renamed: no half-written picture, and nothing left on failure.
    let mut tmp = args.out.clone().into_os_string();
    tmp.push(".partial");
    let tmp = PathBuf::from(tmp);
    let written = std::fs::write(&tmp, &image.svg)
        .with_context(|| format!("writing {}", tmp.display()))
        .and_then(|()| {
            std::fs::rename(&tmp, &args.out)
                .with_context(|| format!("renaming {} to {}", tmp.display(), args.out.display()))
        });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    let meshes = if image.meshes > 0 {
        format!(", {} meshes ({} triangles)", image.meshes, image.triangles)
    } else {
        String::new()
    };
    ui.result(&format!(
        "{}: {} primitives{meshes}, front and top views",
        args.out.display(),
        image.primitives
    ));
    Ok(ExitCode::SUCCESS)
}
