//! With the `mujoco` feature: checks that scripts/setup-mujoco.sh has run (a clear message
//! instead of a linker error), and bakes an rpath to the MuJoCo library folder into every binary,
//! test and bench of this package, so they run without `LD_LIBRARY_PATH`.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") else {
        panic!("the `mujoco` feature needs MUJOCO_DYNAMIC_LINK_DIR (set in .cargo/config.toml)");
    };
    let lib = std::path::Path::new(&dir).join("libmujoco.so");
    if !lib.is_file() {
        panic!(
            "MuJoCo is not set up: {} is missing. Run `bash scripts/setup-mujoco.sh` (it \
             installs MuJoCo 3.17.0 and the dm_control MJCF files from PyPI into .mujoco/).",
            lib.display()
        );
    }
    println!("cargo::rerun-if-changed={}", lib.display());
    println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
}
