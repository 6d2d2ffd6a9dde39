//! mujoco-sys (under construction)
