//! One module per subcommand: clap arguments, validation into a library config, and the run.

pub mod bandit;
pub mod bench;
pub mod bench_pick;
pub mod compare;
pub mod evaluate;
pub mod train;
pub mod train_run;
