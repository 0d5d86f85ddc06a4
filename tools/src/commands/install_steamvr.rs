//! Registering the SteamVR driver (see [`super::install`]).
//!
//! `install`: lays out the driver folder (`xrfusion/driver.vrdrivermanifest`,
//! `xrfusion/bin/linux64/driver_xrfusion.so`, `xrfusion/resources/...`, from the built library
//! and the compiled-in manifests, [`xrfusion_driver::files::assemble`]) under the user's data
//! directory, then adds that folder to the `external_drivers` list of SteamVR's paths file, the
//! list `vrpathreg adddriver` edits. `uninstall` removes our entry (and our folder) and nothing
//! else.
//!
//! Where, for the user (`--prefix DIR` puts both under DIR, at the same paths relative to the
//! home directory):
//! - the paths file: `$XDG_CONFIG_HOME/openvr/openvrpaths.vrpath` (default
//!   `~/.config/openvr/`) on Linux, `%LOCALAPPDATA%\openvr\openvrpaths.vrpath` on Windows;
//! - the driver folder: `$XDG_DATA_HOME/xrfusion/steamvr/xrfusion` (default
//!   `~/.local/share/...`) on Linux, `%LOCALAPPDATA%\xrfusion\steamvr\xrfusion` on Windows.
//!
//! The library is `XRFUSION_DRIVER_LIB` when set, else the newest `libxrfusion_driver.so` built
//! beside this executable (`target/<profile>/` or its `deps/`).
//!
//! Safety of the edit: the file is parsed first and a malformed one (not JSON, not an object,
//! `external_drivers` neither an array of strings nor null) is refused before anything is
//! written; the rest of the document is kept as it is (same keys and values); the old file is
//! copied to `openvrpaths.vrpath.xrfusion-backup` first; the new one is written to a temporary
//! file, synced and renamed over it; an entry already present is not added twice.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use xrfusion_driver::files;

/// The paths file, relative to the home directory (or `--prefix`).
#[cfg(not(windows))]
const PATHS_FILE_REL: &str = ".config/openvr/openvrpaths.vrpath";
#[cfg(windows)]
const PATHS_FILE_REL: &str = "AppData/Local/openvr/openvrpaths.vrpath";

/// Our driver folder's parent, relative to the home directory (or `--prefix`).
#[cfg(not(windows))]
const DATA_REL: &str = ".local/share/xrfusion/steamvr";
#[cfg(windows)]
const DATA_REL: &str = "AppData/Local/xrfusion/steamvr";

/// The backup written before the paths file is changed.
pub const BACKUP_SUFFIX: &str = ".xrfusion-backup";

fn home() -> Result<PathBuf, String> {
    let var = if cfg!(windows) { "USERPROFILE" } else { "HOME" };
    std::env::var_os(var)
        .filter(|h| !h.is_empty())
        .map(PathBuf::from)
        .ok_or_else(|| format!("{var} is not set; use --prefix"))
}

/// SteamVR's paths file.
pub fn paths_file(prefix: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(p) = prefix {
        return Ok(p.join(PATHS_FILE_REL));
    }
    #[cfg(not(windows))]
    if let Some(x) = std::env::var_os("XDG_CONFIG_HOME").filter(|x| !x.is_empty()) {
        return Ok(PathBuf::from(x).join("openvr/openvrpaths.vrpath"));
    }
    #[cfg(windows)]
    if let Some(x) = std::env::var_os("LOCALAPPDATA").filter(|x| !x.is_empty()) {
        return Ok(PathBuf::from(x).join("openvr/openvrpaths.vrpath"));
    }
    Ok(home()?.join(PATHS_FILE_REL))
}

/// Where our driver folder's parent is.
pub fn data_dir(prefix: Option<&Path>) -> Result<PathBuf, String> {
    if let Some(p) = prefix {
        return Ok(p.join(DATA_REL));
    }
    #[cfg(not(windows))]
    if let Some(x) = std::env::var_os("XDG_DATA_HOME").filter(|x| !x.is_empty()) {
        return Ok(PathBuf::from(x).join("xrfusion/steamvr"));
    }
    #[cfg(windows)]
    if let Some(x) = std::env::var_os("LOCALAPPDATA").filter(|x| !x.is_empty()) {
        return Ok(PathBuf::from(x).join("xrfusion/steamvr"));
    }
    Ok(home()?.join(DATA_REL))
}

fn driver_library() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("XRFUSION_DRIVER_LIB").filter(|p| !p.is_empty()) {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().map_err(|e| format!("where am I: {e}"))?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    files::find_built_library(dir).ok_or_else(|| {
        format!(
            "no {} next to {} (build it with `cargo build --release -p xrfusion-driver`, or set XRFUSION_DRIVER_LIB)",
            files::BUILT_LIBRARY_FILE,
            dir.display()
        )
    })
}

/// Parses the paths file, refusing anything we would not edit safely.
pub fn parse_paths(text: &str) -> Result<Value, String> {
    let v: Value = serde_json::from_str(text).map_err(|e| format!("not valid JSON: {e}"))?;
    let obj = v.as_object().ok_or("not a JSON object")?;
    match obj.get("external_drivers") {
        None | Some(Value::Null) => {}
        Some(Value::Array(a)) if a.iter().all(Value::is_string) => {}
        Some(_) => return Err("\"external_drivers\" is neither null nor a list of paths".into()),
    }
    Ok(v)
}

/// The document with `folder` in `external_drivers` (added at the end), and whether it changed.
/// `doc` is `None` when there is no file yet (a new one like `vrpathreg` writes).
pub fn add_driver(doc: Option<Value>, folder: &str) -> (Value, bool) {
    let mut doc = doc.unwrap_or_else(|| {
        json!({ "config": [], "external_drivers": null, "jsonid": "vrpathreg", "log": [], "runtime": [], "version": 1 })
    });
    let list = doc["external_drivers"].as_array().cloned().unwrap_or_default();
    if list.iter().any(|e| e.as_str() == Some(folder)) {
        return (doc, false);
    }
    let mut list = list;
    list.push(Value::String(folder.to_string()));
    doc["external_drivers"] = Value::Array(list);
    (doc, true)
}

/// The document without `folder` in `external_drivers`, and whether it changed.
pub fn remove_driver(mut doc: Value, folder: &str) -> (Value, bool) {
    let Some(list) = doc["external_drivers"].as_array().cloned() else { return (doc, false) };
    let kept: Vec<Value> = list.iter().filter(|e| e.as_str() != Some(folder)).cloned().collect();
    if kept.len() == list.len() {
        return (doc, false);
    }
    doc["external_drivers"] = Value::Array(kept);
    (doc, true)
}

/// Reads and checks the paths file: `Ok(None)` when it does not exist.
fn read_paths(path: &Path) -> Result<Option<Value>, String> {
    match std::fs::read_to_string(path) {
        Ok(t) => parse_paths(&t)
            .map(Some)
            .map_err(|e| format!("{} is malformed ({e}); left untouched", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(format!("cannot read {}: {e}", path.display())),
    }
}

/// Backs the old file up (when there is one), then writes the new one atomically.
fn write_paths(path: &Path, doc: &Value) -> Result<Option<PathBuf>, String> {
    let dir = path.parent().ok_or("the paths file has no directory")?;
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let backup = if path.exists() {
        let mut b = path.as_os_str().to_owned();
        b.push(BACKUP_SUFFIX);
        let b = PathBuf::from(b);
        std::fs::copy(path, &b).map_err(|e| format!("cannot back up {}: {e}", path.display()))?;
        Some(b)
    } else {
        None
    };
    let text = serde_json::to_string_pretty(doc).map_err(|e| e.to_string())? + "\n";
    let tmp = dir.join(format!(".openvrpaths.vrpath.tmp-{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("cannot write {}: {e}", path.display())
    })?;
    Ok(backup)
}

fn folder_string(p: &Path) -> Result<String, String> {
    let abs = std::path::absolute(p).map_err(|e| format!("{}: {e}", p.display()))?;
    abs.to_str().map(String::from).ok_or_else(|| format!("{} is not UTF-8", abs.display()))
}

/// Registers it; returns what was written, for the user.
pub fn install(prefix: Option<&Path>) -> Result<String, String> {
    let paths = paths_file(prefix)?;
    // Refuse a malformed paths file before writing anything at all.
    let doc = read_paths(&paths)?;
    let lib = driver_library()?;
    let folder = files::assemble(&data_dir(prefix)?, &lib)
        .map_err(|e| format!("cannot lay out the driver folder: {e}"))?;
    let folder_s = folder_string(&folder)?;
    let (doc, changed) = add_driver(doc, &folder_s);
    let mut msg = format!("SteamVR driver folder {folder_s} (library from {})", lib.display());
    if changed {
        let backup = write_paths(&paths, &doc)?;
        msg += &format!("\nregistered in {}", paths.display());
        if let Some(b) = backup {
            msg += &format!(" (previous file backed up as {})", b.display());
        }
    } else {
        msg += &format!("\nalready registered in {}", paths.display());
    }
    msg += "\nrestart SteamVR to load it";
    Ok(msg)
}

/// Removes the registration; returns what was removed.
pub fn uninstall(prefix: Option<&Path>) -> Result<String, String> {
    let paths = paths_file(prefix)?;
    let folder = data_dir(prefix)?.join(xrfusion_driver::logic::DRIVER_NAME);
    let folder_s = folder_string(&folder)?;
    let mut msg = Vec::new();
    match read_paths(&paths)? {
        Some(doc) => {
            let (doc, changed) = remove_driver(doc, &folder_s);
            if changed {
                let backup = write_paths(&paths, &doc)?;
                msg.push(format!(
                    "removed {folder_s} from {}{}",
                    paths.display(),
                    backup.map(|b| format!(" (backup {})", b.display())).unwrap_or_default()
                ));
            } else {
                msg.push(format!("{folder_s} was not registered in {}", paths.display()));
            }
        }
        None => msg.push(format!("no {}: nothing registered", paths.display())),
    }
    if folder.join("driver.vrdrivermanifest").is_file() {
        std::fs::remove_dir_all(&folder)
            .map_err(|e| format!("cannot remove {}: {e}", folder.display()))?;
        msg.push(format!("removed the driver folder {}", folder.display()));
    }
    Ok(msg.join("\n"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn add_and_remove_keep_the_rest_and_never_duplicate() {
        let doc = parse_paths(
            r#"{"config":["/c"],"external_drivers":["/a","/b"],"jsonid":"vrpathreg","log":["/l"],"runtime":["/r"],"version":1}"#,
        )
        .unwrap();
        let (added, changed) = add_driver(Some(doc.clone()), "/x/xrfusion");
        assert!(changed);
        assert_eq!(added["external_drivers"], json!(["/a", "/b", "/x/xrfusion"]));
        let (again, changed) = add_driver(Some(added.clone()), "/x/xrfusion");
        assert!(!changed);
        assert_eq!(again, added);
        let (removed, changed) = remove_driver(added, "/x/xrfusion");
        assert!(changed);
        assert_eq!(removed, doc);
        assert!(!remove_driver(doc.clone(), "/x/xrfusion").1);
        // null and missing lists.
        let (d, _) = add_driver(Some(json!({"external_drivers": null, "version": 1})), "/x");
        assert_eq!(d, json!({"external_drivers": ["/x"], "version": 1}));
        let (d, _) = add_driver(None, "/x");
        assert_eq!(d["jsonid"], "vrpathreg");
        assert_eq!(d["external_drivers"], json!(["/x"]));
    }

    #[test]
    fn malformed_files_are_refused() {
        for bad in [
            "",
            "{",
            "[1]",
            r#"{"external_drivers": "/a"}"#,
            r#"{"external_drivers": [1]}"#,
            r#"{"a":1,}"#,
        ] {
            assert!(parse_paths(bad).is_err(), "{bad:?}");
        }
        assert!(parse_paths(r#"{"external_drivers": null}"#).is_ok());
    }
}
