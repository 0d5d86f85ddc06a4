//! `xrfusion install --steamvr --prefix DIR` / `uninstall`: the driver folder is laid out and
//! registered in a paths file that already lists other drivers, which survive; nothing is
//! duplicated; a malformed file is refused without being touched.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn xrfusion(args: &[&str], prefix: &Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_xrfusion"))
        .args(args)
        .arg("--prefix")
        .arg(prefix)
        .env_remove("XRFUSION_DRIVER_LIB")
        .output()
        .unwrap();
    (
        out.status.success(),
        format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)),
    )
}

fn prefix(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("xrfusion-install-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const EXISTING: &str = r#"{
	"config" : [ "/home/u/.local/share/Steam/config" ],
	"external_drivers" : [ "/opt/slimevr/driver/slimevr", "/home/u/drivers/amethyst" ],
	"jsonid" : "vrpathreg",
	"log" : [ "/home/u/.local/share/Steam/logs" ],
	"runtime" : [ "/home/u/.local/share/Steam/steamapps/common/SteamVR" ],
	"version" : 1
}
"#;

#[test]
fn install_and_uninstall_round_trip_a_paths_file_with_other_drivers() {
    let p = prefix("roundtrip");
    let paths = p.join(".config/openvr/openvrpaths.vrpath");
    std::fs::create_dir_all(paths.parent().unwrap()).unwrap();
    std::fs::write(&paths, EXISTING).unwrap();
    let original: Value = serde_json::from_str(EXISTING).unwrap();

    let (ok, out) = xrfusion(&["install", "--steamvr"], &p);
    assert!(ok, "{out}");
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&paths).unwrap()).unwrap();
    let drivers: Vec<&str> =
        doc["external_drivers"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    let folder = p.join(".local/share/xrfusion/steamvr/xrfusion");
    assert_eq!(
        drivers,
        vec!["/opt/slimevr/driver/slimevr", "/home/u/drivers/amethyst", folder.to_str().unwrap()]
    );
    for key in ["config", "jsonid", "log", "runtime", "version"] {
        assert_eq!(doc[key], original[key], "{key} changed");
    }
    assert_eq!(doc.as_object().unwrap().len(), original.as_object().unwrap().len());
    // Backed up first.
    let backup = p.join(".config/openvr/openvrpaths.vrpath.xrfusion-backup");
    assert_eq!(std::fs::read_to_string(&backup).unwrap(), EXISTING);
    // The SteamVR layout, with a real ELF library exporting the factory.
    let manifest: Value = serde_json::from_str(
        &std::fs::read_to_string(folder.join("driver.vrdrivermanifest")).unwrap(),
    )
    .unwrap();
    assert_eq!(manifest["name"], "xrfusion");
    let lib = std::fs::read(folder.join("bin/linux64/driver_xrfusion.so")).unwrap();
    assert_eq!(&lib[..4], b"\x7fELF");
    assert!(lib.windows(16).any(|w| w == b"HmdDriverFactory"));
    assert!(folder.join("resources/settings/default.vrsettings").is_file());
    assert!(folder.join("resources/input/xrfusion_tracker_waist_profile.json").is_file());

    // Twice: no duplicate entry.
    let (ok, out) = xrfusion(&["install", "--steamvr"], &p);
    assert!(ok, "{out}");
    assert!(out.contains("already registered"), "{out}");
    let again: Value = serde_json::from_str(&std::fs::read_to_string(&paths).unwrap()).unwrap();
    assert_eq!(again, doc);

    // Uninstall: only our entry goes; the others and the rest are as before.
    let (ok, out) = xrfusion(&["uninstall", "--steamvr"], &p);
    assert!(ok, "{out}");
    let after: Value = serde_json::from_str(&std::fs::read_to_string(&paths).unwrap()).unwrap();
    assert_eq!(after, original);
    assert!(!folder.exists(), "the driver folder is removed");
    let (ok, out) = xrfusion(&["uninstall", "--steamvr"], &p);
    assert!(ok && out.contains("was not registered"), "{out}");
    let _ = std::fs::remove_dir_all(&p);
}

#[test]
fn a_missing_paths_file_is_created() {
    let p = prefix("fresh");
    let (ok, out) = xrfusion(&["install", "--steamvr"], &p);
    assert!(ok, "{out}");
    let doc: Value = serde_json::from_str(
        &std::fs::read_to_string(p.join(".config/openvr/openvrpaths.vrpath")).unwrap(),
    )
    .unwrap();
    assert_eq!(doc["jsonid"], "vrpathreg");
    assert_eq!(doc["external_drivers"].as_array().unwrap().len(), 1);
    let _ = std::fs::remove_dir_all(&p);
}

#[test]
fn a_malformed_paths_file_is_refused_untouched() {
    for (i, bad) in
        ["{ \"external_drivers\": [ \"/a\", ] }", "not json", "{\"external_drivers\": \"/a\"}"]
            .iter()
            .enumerate()
    {
        let p = prefix(&format!("bad{i}"));
        let paths = p.join(".config/openvr/openvrpaths.vrpath");
        std::fs::create_dir_all(paths.parent().unwrap()).unwrap();
        std::fs::write(&paths, bad).unwrap();
        for cmd in ["install", "uninstall"] {
            let (ok, out) = xrfusion(&[cmd, "--steamvr"], &p);
            assert!(!ok, "{cmd} accepted {bad:?}: {out}");
            assert!(out.contains("malformed"), "{out}");
            assert_eq!(std::fs::read_to_string(&paths).unwrap(), *bad);
        }
        assert!(!p.join(".config/openvr/openvrpaths.vrpath.xrfusion-backup").exists());
        assert!(!p.join(".local/share/xrfusion").exists(), "nothing installed");
        let _ = std::fs::remove_dir_all(&p);
    }
}
