//! policy (under construction)
