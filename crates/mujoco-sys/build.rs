//! Links the system MuJoCo 2.2.2 library (`libmujoco.so` from Debian's `libmujoco-dev`).
//!
//! Search order for the library folder:
//! 1. `MUJOCO_LIB_DIR` (a folder containing `libmujoco.so`), if set;
//! 2. the multiarch folder `/usr/lib/<triple>` and `/usr/lib`, `/usr/local/lib`;
//! 3. otherwise the linker's default search path.
//!
//! `MUJOCO_STATIC=1` is not supported: Debian ships only the shared library.
//!
//! It also compiles the error guard `csrc/guard.c` against the MuJoCo headers (found in
//! `MUJOCO_INCLUDE_DIR` if set, else the compiler's default path, e.g. `/usr/include`).

use std::env;
use std::path::{Path, PathBuf};

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");
    println!("cargo:rerun-if-env-changed=MUJOCO_INCLUDE_DIR");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=csrc/guard.c");

    let mut guard = cc::Build::new();
    guard.file("csrc/guard.c").std("c11").warnings(true);
    if let Some(inc) = env::var_os("MUJOCO_INCLUDE_DIR") {
        guard.include(inc);
    }
    // Linked before libmujoco, whose symbols it uses.
    guard.compile("offbpg_mjguard");

    let dir = match env::var_os("MUJOCO_LIB_DIR") {
        Some(dir) => {
            let dir = PathBuf::from(dir);
            if !has_lib(&dir) {
                // A wrong override is a user error worth stopping for, with the facts.
                panic!(
                    "MUJOCO_LIB_DIR={} does not contain libmujoco.so (install libmujoco-dev or fix the path)",
                    dir.display()
                );
            }
            Some(dir)
        }
        None => default_dirs().into_iter().find(|d| has_lib(d)),
    };
    if let Some(dir) = &dir {
        println!("cargo:rustc-link-search=native={}", dir.display());
        // Exported to dependants as DEP_MUJOCO_LIB_DIR.
        println!("cargo:lib_dir={}", dir.display());
    } else {
        println!(
            "cargo:warning=libmujoco.so not found in the usual folders; relying on the linker's \
             default path (set MUJOCO_LIB_DIR or apt-get install libmujoco-dev)"
        );
    }
    println!("cargo:rustc-link-lib=dylib=mujoco");
}

fn has_lib(dir: &Path) -> bool {
    dir.join("libmujoco.so").exists()
}

fn default_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    let arch = env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let os = env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    let gnu_env = env::var("CARGO_CFG_TARGET_ENV").unwrap_or_default();
    if !arch.is_empty() && os == "linux" {
        let abi = if gnu_env.is_empty() {
            "gnu".to_string()
        } else {
            gnu_env
        };
        dirs.push(PathBuf::from(format!("/usr/lib/{arch}-{os}-{abi}")));
    }
    dirs.push(PathBuf::from("/usr/lib"));
    dirs.push(PathBuf::from("/usr/local/lib"));
    dirs
}
