//! The shared library exports exactly one symbol: the loader's negotiation function. Symbols
//! of dependencies (an rlib's `#[no_mangle]` items leak into a cdylib) would break this.

use std::path::PathBuf;
use std::process::Command;

/// `target/<profile>/libxrfusion_layer.so`, built alongside this test.
fn library() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().join(xrfusion_layer::manifest::LIBRARY_FILE)
}

#[test]
fn only_the_negotiation_function_is_exported() {
    let lib = library();
    assert!(lib.exists(), "{} not built", lib.display());
    let out = Command::new("nm")
        .args(["-D", "--defined-only", "--format=posix"])
        .arg(&lib)
        .output()
        .expect("nm (binutils) runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let names: Vec<&str> = text
        .lines()
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            let name = it.next()?;
            let kind = it.next()?;
            // Text and data symbols; the loader-visible ones.
            matches!(kind, "T" | "D" | "B" | "R" | "W" | "V" | "i").then_some(name)
        })
        .collect();
    assert_eq!(names, ["xrNegotiateLoaderApiLayerInterface"], "{text}");
}
