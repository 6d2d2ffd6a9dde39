//! train (under construction)

pub mod mcap_log;
