//! The SteamVR driver folder, assembled from the built library and the files in
//! `manifests/steamvr/` (compiled in, so an installed `xrfusion` needs no source tree):
//!
//! ```text
//! xrfusion/driver.vrdrivermanifest
//! xrfusion/bin/linux64/driver_xrfusion.so        (win64/driver_xrfusion.dll on Windows)
//! xrfusion/resources/settings/default.vrsettings
//! xrfusion/resources/input/xrfusion_tracker_profile.json, xrfusion_tracker_<role>_profile.json
//! ```
//!
//! The folder name, the manifest's `name` and the library's `driver_<name>` must agree, or
//! SteamVR refuses the driver ([`crate::logic::DRIVER_NAME`]).

use std::io;
use std::path::{Path, PathBuf};

use crate::logic::{self, DRIVER_NAME};

pub const MANIFEST: &str = include_str!("../../manifests/steamvr/driver.vrdrivermanifest");
pub const DEFAULT_SETTINGS: &str =
    include_str!("../../manifests/steamvr/resources/settings/default.vrsettings");

macro_rules! profiles {
    ($($name:literal),* $(,)?) => {
        /// The input profiles: `(file name, contents)`.
        pub const INPUT_PROFILES: &[(&str, &str)] = &[
            $(($name, include_str!(concat!("../../manifests/steamvr/resources/input/", $name))),)*
        ];
    };
}

profiles!(
    "xrfusion_tracker_profile.json",
    "xrfusion_tracker_waist_profile.json",
    "xrfusion_tracker_chest_profile.json",
    "xrfusion_tracker_left_foot_profile.json",
    "xrfusion_tracker_right_foot_profile.json",
    "xrfusion_tracker_left_knee_profile.json",
    "xrfusion_tracker_right_knee_profile.json",
    "xrfusion_tracker_left_elbow_profile.json",
    "xrfusion_tracker_right_elbow_profile.json",
    "xrfusion_tracker_left_shoulder_profile.json",
    "xrfusion_tracker_right_shoulder_profile.json",
);

/// Where the library goes inside the driver folder.
#[cfg(not(windows))]
pub const BIN_DIR: &str = "bin/linux64";
#[cfg(windows)]
pub const BIN_DIR: &str = "bin/win64";

/// The installed library's file name (`driver_<name>`).
#[cfg(not(windows))]
pub const LIBRARY_FILE: &str = "driver_xrfusion.so";
#[cfg(windows)]
pub const LIBRARY_FILE: &str = "driver_xrfusion.dll";

/// The file cargo builds for this crate's cdylib.
#[cfg(not(windows))]
pub const BUILT_LIBRARY_FILE: &str = "libxrfusion_driver.so";
#[cfg(windows)]
pub const BUILT_LIBRARY_FILE: &str = "xrfusion_driver.dll";

/// Writes the driver folder `<parent>/xrfusion/` with `library` as the driver binary and
/// returns its path. Existing files are replaced one by one through a temporary file and a
/// rename, so a running vrserver keeps the library it mapped.
pub fn assemble(parent: &Path, library: &Path) -> io::Result<PathBuf> {
    let lib = std::fs::read(library).map_err(|e| {
        io::Error::new(e.kind(), format!("driver library {}: {e}", library.display()))
    })?;
    let root = parent.join(DRIVER_NAME);
    write(&root.join("driver.vrdrivermanifest"), MANIFEST.as_bytes())?;
    write(&root.join(BIN_DIR).join(LIBRARY_FILE), &lib)?;
    write(&root.join("resources/settings/default.vrsettings"), DEFAULT_SETTINGS.as_bytes())?;
    for (name, text) in INPUT_PROFILES {
        write(&root.join("resources/input").join(name), text.as_bytes())?;
    }
    Ok(root)
}

fn write(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        path.file_name().and_then(|n| n.to_str()).unwrap_or("file"),
        std::process::id()
    ));
    std::fs::write(&tmp, bytes)?;
    #[cfg(unix)]
    if path.extension().is_some_and(|e| e == "so") {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o755))?;
    }
    std::fs::rename(&tmp, path)
}

/// The built driver library near an executable of the same build (`target/<profile>/`, its
/// `deps/`, or the parent of `deps/`), the newest when several exist (cargo writes a
/// dependency's cdylib to `deps/` and a directly built one to `target/<profile>/`).
pub fn find_built_library(exe_dir: &Path) -> Option<PathBuf> {
    [exe_dir.to_path_buf(), exe_dir.join("deps"), exe_dir.join("..")]
        .iter()
        .map(|d| d.join(BUILT_LIBRARY_FILE))
        .filter_map(|p| {
            let t = std::fs::metadata(&p).ok().filter(|m| m.is_file())?.modified().ok()?;
            Some((t, p))
        })
        .max_by_key(|(t, _)| *t)
        .map(|(_, p)| p)
}

/// The default settings as JSON (the stand-in host seeds its settings with them).
pub fn default_settings() -> serde_json::Value {
    serde_json::from_str(DEFAULT_SETTINGS).unwrap_or(serde_json::Value::Null)
}

/// Every input profile a tracker property points to exists in [`INPUT_PROFILES`].
pub fn profile_for(
    role: xrfusion_engine::skeleton::joint_sets::TrackerRole,
) -> Option<&'static str> {
    let f = logic::input_profile_file(role);
    INPUT_PROFILES.iter().find(|(n, _)| *n == f).map(|(_, t)| *t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;
    use xrfusion_engine::skeleton::joint_sets::TrackerRole;

    #[test]
    fn manifest_settings_and_profiles_agree_with_the_driver() {
        let m: Value = serde_json::from_str(MANIFEST).unwrap();
        assert_eq!(m["name"], DRIVER_NAME);
        assert_eq!(m["alwaysActivate"], true, "a tracker-only driver must load next to any HMD");
        assert_eq!(LIBRARY_FILE.split('.').next(), Some(format!("driver_{DRIVER_NAME}").as_str()));
        let s = default_settings();
        let sec = &s[logic::SETTINGS_SECTION];
        assert_eq!(sec["enable"], true);
        assert_eq!(sec["blocked_by_safe_mode"], false);
        // The defaults file says what the code defaults to.
        let (cfg, warnings) = logic::Config::from_settings(
            |k| sec[k].as_str().map(String::from),
            |k| sec[k].as_bool(),
        );
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(cfg, logic::Config::default());
        let g: Value = serde_json::from_str(INPUT_PROFILES[0].1).unwrap();
        assert_eq!(g["jsonid"], "input_profile");
        assert_eq!(g["input_source"]["/pose/raw"]["type"], "pose");
        for role in TrackerRole::ALL {
            let p: Value = serde_json::from_str(profile_for(role).unwrap()).unwrap();
            assert_eq!(p["controller_type"], role.controller_type());
            assert_eq!(p["device_class"], "TrackedDeviceClass_GenericTracker");
            assert_eq!(
                g["tracker_types"][role.setting()],
                logic::input_profile_path(role),
                "{role:?}"
            );
        }
    }

    #[test]
    fn assemble_writes_the_steamvr_layout() {
        let dir = std::env::temp_dir().join(format!("xrfusion-files-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let lib = dir.join("libfake.so");
        std::fs::write(&lib, b"\x7fELF fake").unwrap();
        let root = assemble(&dir.join("out"), &lib).unwrap();
        assert_eq!(root, dir.join("out/xrfusion"));
        assert_eq!(std::fs::read(root.join(BIN_DIR).join(LIBRARY_FILE)).unwrap(), b"\x7fELF fake");
        assert_eq!(
            std::fs::read_to_string(root.join("driver.vrdrivermanifest")).unwrap(),
            MANIFEST
        );
        assert!(root.join("resources/settings/default.vrsettings").is_file());
        assert_eq!(std::fs::read_dir(root.join("resources/input")).unwrap().count(), 11);
        // Again, over the existing folder: same result, no temporary files left.
        assemble(&dir.join("out"), &lib).unwrap();
        let leftovers: Vec<_> = std::fs::read_dir(root.join(BIN_DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(leftovers, vec![std::ffi::OsString::from(LIBRARY_FILE)]);
        assert!(assemble(&dir.join("out2"), &dir.join("missing.so")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
