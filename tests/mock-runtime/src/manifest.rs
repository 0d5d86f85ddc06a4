//! The runtime manifest (`XR_RUNTIME_JSON`): the template `manifest/xrfusion_mock_runtime.json.in`
//! with `@LIBRARY_PATH@` replaced by the path of `libxrfusion_mock_runtime.so`.

use std::path::{Path, PathBuf};

/// The manifest template.
pub const TEMPLATE: &str = include_str!("../manifest/xrfusion_mock_runtime.json.in");

/// File name of the built runtime library on this platform.
pub const LIBRARY_FILE: &str = "libxrfusion_mock_runtime.so";

/// The manifest text for a runtime library at `library` (best absolute; a relative path is
/// resolved by the loader against the manifest's own directory).
pub fn manifest_json(library: &Path) -> String {
    let lib = serde_json::to_string(&library.to_string_lossy()).unwrap_or_else(|_| "\"\"".into());
    TEMPLATE.replace("\"@LIBRARY_PATH@\"", &lib)
}

/// Writes `xrfusion_mock_runtime.json` into `dir` and returns its path.
pub fn write_manifest(dir: &Path, library: &Path) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let path = dir.join("xrfusion_mock_runtime.json");
    std::fs::write(&path, manifest_json(library))?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_manifest_is_json_with_the_library_path() {
        let text = manifest_json(Path::new("/a b/\"q\"/libx.so"));
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["file_format_version"], "1.0.0");
        assert_eq!(v["runtime"]["library_path"], "/a b/\"q\"/libx.so");
        assert_eq!(v["runtime"]["name"], "xrfusion mock runtime");
    }
}
