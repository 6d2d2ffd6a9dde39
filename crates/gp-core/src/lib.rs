//! gp-core (under construction)
