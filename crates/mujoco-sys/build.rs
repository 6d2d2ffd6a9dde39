fn main() { println!("cargo:rustc-link-lib=mujoco"); }
