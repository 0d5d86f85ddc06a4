//! The built cdylib exports exactly `HmdDriverFactory` (vrserver's only entry point): no Rust
//! symbols, no other C entry points that could interpose on the host's.

use std::path::PathBuf;
use std::process::Command;

/// The cdylib cargo built for this test run (same profile, `target/<profile>/deps/`).
fn built_library() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let deps = exe.parent().expect("deps directory");
    xrfusion_driver::files::find_built_library(deps).unwrap_or_else(|| {
        panic!("no {} near {}", xrfusion_driver::files::BUILT_LIBRARY_FILE, deps.display())
    })
}

#[test]
fn the_library_exports_only_hmd_driver_factory() {
    let lib = built_library();
    let out = Command::new("nm")
        .args(["-D", "--defined-only"])
        .arg(&lib)
        .output()
        .expect("nm (binutils) is needed to list the library's exports");
    assert!(out.status.success(), "nm failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let names: Vec<&str> = text
        .lines()
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let (_addr, kind, name) = (f.next()?, f.next()?, f.next()?);
            // Text/data symbols; `A` absolute version nodes are not symbols a host can call.
            (kind != "A").then_some(name)
        })
        .collect();
    assert_eq!(names, vec!["HmdDriverFactory"], "{text}");
}
