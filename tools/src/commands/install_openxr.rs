//! Registering the OpenXR layer (see [`super::install`]).
//!
//! Linux: the implicit-layer manifest goes to `$XDG_DATA_HOME` (or `~/.local/share`) +
//! `/openxr/1/api_layers/implicit.d/XR_APILAYER_XRFUSION_fusion.json`, which the loader
//! searches for every app of this user; with `--prefix DIR`, to `DIR/openxr/1/api_layers/
//! implicit.d/` instead. Its `library_path` is the absolute path of the `libxrfusion_layer.so`
//! built beside the running `xrfusion` (e.g. `target/release/`). The file is written to a
//! temporary name and renamed, so a loader never reads half a manifest.
//!
//! Windows: the manifest goes to `%LOCALAPPDATA%\xrfusion\` (or the prefix) and its path is
//! registered as a DWORD 0 value under `HKCU\Software\Khronos\OpenXR\1\ApiLayers\Implicit`
//! (skipped under `--prefix`).

use std::path::{Path, PathBuf};

/// The manifest template (`manifests/`), `@LIBRARY_PATH@` filled in at install.
const TEMPLATE: &str = include_str!("../../../manifests/XR_APILAYER_XRFUSION_fusion.json.in");
const FILE_NAME: &str = "XR_APILAYER_XRFUSION_fusion.json";
#[cfg(windows)]
const LIBRARY_FILE: &str = "xrfusion_layer.dll";
#[cfg(not(windows))]
const LIBRARY_FILE: &str = "libxrfusion_layer.so";
/// Below the data home (or the prefix).
pub(super) const RELATIVE_DIR: &str = "openxr/1/api_layers/implicit.d";

/// Registers it; returns what was written, for the user.
pub fn install(prefix: Option<&Path>) -> Result<String, String> {
    let exe =
        std::env::current_exe().map_err(|e| format!("cannot find the xrfusion executable: {e}"))?;
    let lib_dir = exe.parent().ok_or("the xrfusion executable has no directory")?;
    let dir = manifest_dir(prefix)?;
    let (manifest, lib) = install_to(&dir, lib_dir)?;
    #[cfg(windows)]
    if prefix.is_none() {
        registry::add(&manifest)?;
    }
    Ok(format!(
        "installed the OpenXR layer: {} -> {} (set DISABLE_XRFUSION_LAYER=1 to turn it off for one app)",
        manifest.display(),
        lib.display()
    ))
}

/// Removes the registration; returns what was removed.
pub fn uninstall(prefix: Option<&Path>) -> Result<String, String> {
    let dir = manifest_dir(prefix)?;
    let removed = uninstall_from(&dir)?;
    #[cfg(windows)]
    if prefix.is_none() {
        registry::remove(&dir.join(FILE_NAME))?;
    }
    Ok(match removed {
        Some(p) => format!("removed the OpenXR layer manifest {}", p.display()),
        None => format!("the OpenXR layer was not installed in {}", dir.display()),
    })
}

/// Where the manifest goes.
fn manifest_dir(prefix: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(p) = prefix {
        return Ok(p.join(RELATIVE_DIR));
    }
    #[cfg(windows)]
    {
        let base = std::env::var_os("LOCALAPPDATA").ok_or("LOCALAPPDATA is not set")?;
        Ok(PathBuf::from(base).join("xrfusion"))
    }
    #[cfg(not(windows))]
    {
        let home = data_home(|k| std::env::var_os(k).map(PathBuf::from))?;
        Ok(home.join(RELATIVE_DIR))
    }
}

/// `$XDG_DATA_HOME` if set and absolute, else `$HOME/.local/share` (the XDG rule the loader uses).
#[cfg_attr(windows, allow(dead_code))]
fn data_home(env: impl Fn(&str) -> Option<PathBuf>) -> Result<PathBuf, String> {
    if let Some(d) = env("XDG_DATA_HOME").filter(|d| d.is_absolute()) {
        return Ok(d);
    }
    let home = env("HOME")
        .filter(|h| !h.as_os_str().is_empty())
        .ok_or("neither XDG_DATA_HOME nor HOME is set")?;
    Ok(home.join(".local/share"))
}

/// The manifest text pointing at `lib`.
fn render(lib: &Path) -> String {
    let s = serde_json::to_string(&lib.to_string_lossy()).unwrap_or_default();
    TEMPLATE.replace("\"@LIBRARY_PATH@\"", &s)
}

/// Writes the manifest into `dir` for the library in `lib_dir`; returns (manifest, library).
pub(super) fn install_to(dir: &Path, lib_dir: &Path) -> Result<(PathBuf, PathBuf), String> {
    let lib = lib_dir.join(LIBRARY_FILE);
    let lib = lib.canonicalize().map_err(|_| {
        format!(
            "{} not found: build the layer first (cargo build --release -p xrfusion-layer)",
            lib.display()
        )
    })?;
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let path = dir.join(FILE_NAME);
    let tmp = dir.join(format!(".{FILE_NAME}.tmp{}", std::process::id()));
    std::fs::write(&tmp, render(&lib))
        .map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("cannot install {}: {e}", path.display())
    })?;
    Ok((path, lib))
}

/// Removes the manifest from `dir`; `None` if there was none.
fn uninstall_from(dir: &Path) -> Result<Option<PathBuf>, String> {
    let path = dir.join(FILE_NAME);
    match std::fs::remove_file(&path) {
        Ok(()) => Ok(Some(path)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(format!("cannot remove {}: {e}", path.display())),
    }
}

/// The per-user implicit-layer registration on Windows, through `reg.exe` (no extra crates).
#[cfg(windows)]
mod registry {
    use std::path::Path;
    use std::process::Command;

    const KEY: &str = r"HKCU\Software\Khronos\OpenXR\1\ApiLayers\Implicit";

    /// Adds the manifest's path as a DWORD 0 (enabled) value.
    pub fn add(manifest: &Path) -> Result<(), String> {
        let p = manifest.to_string_lossy();
        run(&["add", KEY, "/v", &p, "/t", "REG_DWORD", "/d", "0", "/f"])
    }

    /// Removes the value (absent is fine).
    pub fn remove(manifest: &Path) -> Result<(), String> {
        let p = manifest.to_string_lossy();
        let _ = run(&["delete", KEY, "/v", &p, "/f"]);
        Ok(())
    }

    fn run(args: &[&str]) -> Result<(), String> {
        let out = Command::new("reg").args(args).output().map_err(|e| format!("reg.exe: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!("reg {}: {}", args[0], String::from_utf8_lossy(&out.stderr).trim()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("xrfusion-install-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn install_writes_a_valid_manifest_and_uninstall_removes_it() {
        let root = temp("roundtrip");
        let bin = root.join("target/release");
        std::fs::create_dir_all(&bin).unwrap();
        std::fs::write(bin.join(LIBRARY_FILE), b"not really a library").unwrap();
        let prefix = root.join("prefix");
        let dir = manifest_dir(Some(&prefix)).unwrap();
        assert_eq!(dir, prefix.join("openxr/1/api_layers/implicit.d"));

        let (manifest, lib) = install_to(&dir, &bin).unwrap();
        assert_eq!(manifest, dir.join("XR_APILAYER_XRFUSION_fusion.json"));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
        assert_eq!(v["file_format_version"], "1.0.0");
        let l = &v["api_layer"];
        assert_eq!(l["name"], "XR_APILAYER_XRFUSION_fusion");
        assert_eq!(l["disable_environment"], "DISABLE_XRFUSION_LAYER");
        assert_eq!(l["api_version"], "1.0", "a string (loader 1.0.20 ignores numbers)");
        assert_eq!(l["implementation_version"], "1");
        let path = PathBuf::from(l["library_path"].as_str().unwrap());
        assert!(path.is_absolute() && path.exists());
        assert_eq!(path, lib);
        assert_eq!(l["instance_extensions"].as_array().unwrap().len(), 6);
        // Reinstalling replaces it and leaves no temporary file behind.
        install_to(&dir, &bin).unwrap();
        let files: Vec<_> =
            std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(files, [std::ffi::OsString::from("XR_APILAYER_XRFUSION_fusion.json")]);

        assert_eq!(uninstall_from(&dir).unwrap(), Some(manifest.clone()));
        assert!(!manifest.exists());
        assert_eq!(uninstall_from(&dir).unwrap(), None, "a second uninstall finds nothing");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn install_without_a_built_library_fails_and_writes_nothing() {
        let root = temp("nolib");
        let dir = root.join("prefix").join(RELATIVE_DIR);
        let e = install_to(&dir, &root.join("empty")).unwrap_err();
        assert!(e.contains("build the layer first"), "{e}");
        assert!(!dir.join(FILE_NAME).exists());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn data_home_follows_xdg() {
        fn env(
            xdg: Option<&'static str>,
            home: Option<&'static str>,
        ) -> impl Fn(&str) -> Option<PathBuf> {
            move |k: &str| match k {
                "XDG_DATA_HOME" => xdg.map(PathBuf::from),
                "HOME" => home.map(PathBuf::from),
                _ => None,
            }
        }
        assert_eq!(
            data_home(env(Some("/x/data"), Some("/home/u"))).unwrap(),
            PathBuf::from("/x/data")
        );
        assert_eq!(
            data_home(env(None, Some("/home/u"))).unwrap(),
            PathBuf::from("/home/u/.local/share")
        );
        // A relative XDG_DATA_HOME is invalid per the XDG spec and ignored.
        assert_eq!(
            data_home(env(Some("rel"), Some("/home/u"))).unwrap(),
            PathBuf::from("/home/u/.local/share")
        );
        assert!(data_home(env(None, None)).is_err());
    }

    #[test]
    fn rendered_manifest_escapes_the_path() {
        let m = render(Path::new("/a \"b\"/libxrfusion_layer.so"));
        let v: serde_json::Value = serde_json::from_str(&m).unwrap();
        assert_eq!(v["api_layer"]["library_path"], "/a \"b\"/libxrfusion_layer.so");
    }
}
