//! Puts the board's `memory.x` where cortex-m-rt's `link.x` finds it. (A
//! `memory.x` in the crate root would silently win: there is none.)

use std::path::PathBuf;

fn main() {
    let feature = |f: &str| std::env::var_os(format!("CARGO_FEATURE_{f}")).is_some();
    let board = if feature("STM32F405") {
        "stm32f405"
    } else if feature("BENCH") {
        "mps2-an386-bench"
    } else {
        "mps2-an386"
    };
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR"));
    let source = format!("memory/{board}.x");
    std::fs::copy(&source, out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={source}");
    println!("cargo:rerun-if-changed=build.rs");
    if feature("DEFMT") {
        println!("cargo:rustc-link-arg=-Tdefmt.x");
    }
}
