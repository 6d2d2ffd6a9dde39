//! Terminal reporting: the only place that draws progress bars (libraries report through
//! observer callbacks and never print).

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How the binary talks to the user.
#[derive(Debug, Clone, Copy)]
pub struct Ui {
    quiet: bool,
}

impl Ui {
    pub fn new(quiet: bool) -> Self {
        Self { quiet }
    }

    /// A progress bar of `len` steps titled `what`; hidden with `--quiet` or when stderr is not
    /// a terminal-capable target.
    pub fn bar(&self, len: u64, what: &str) -> ProgressBar {
        if self.quiet {
            return ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::hidden());
        }
        let bar = ProgressBar::new(len);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>12.bold} [{bar:30}] {pos}/{len} {elapsed_precise} (eta {eta}) {msg}",
            )
            .expect("static template is valid")
            .progress_chars("=> "),
        );
        bar.set_prefix(what.to_string());
        bar
    }

    /// Print a line of results to stdout (always, even with --quiet).
    pub fn result(&self, line: &str) {
        println!("{line}");
    }
}
