//! The driver in the stand-in without a hub (in-process, ~1.5 s): it loads, answers only its
//! provider version, initialises against the fake interfaces, runs frames quickly, adds no
//! tracker without a calibrated body, and cleans up; a folder whose manifest does not match
//! its name is refused as vrserver would.

use std::path::{Path, PathBuf};

fn scenario() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/scenarios/kinect-skeleton.toml");
    assert!(p.is_file(), "the shared scenarios must be beside the checkout: {}", p.display());
    p
}

fn driver_folder(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let lib = xrfusion_driver::files::find_built_library(exe.parent().unwrap())
        .expect("the driver cdylib is built with the stand-in (a dependency)");
    let dir = std::env::temp_dir().join(format!("xrfusion-standin-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    xrfusion_driver::files::assemble(&dir, &lib).unwrap()
}

#[test]
fn without_a_hub_the_driver_runs_idle_and_adds_nothing() {
    let folder = driver_folder("idle");
    let nohub = folder.parent().unwrap().join("no-hub-here");
    let opts = xrfusion_vrserver_standin::Options {
        driver: folder.clone(),
        scenario: scenario(),
        seed: None,
        epoch_ns: Some(xrfusion_ipc::host_now_ns()),
        duration_s: Some(1.0),
        settings: vec![
            ("driver_xrfusion".into(), "hub_dir".into(), nohub.display().to_string()),
            ("driver_xrfusion".into(), "roles".into(), "waist,left_foot,elbow_of_doom".into()),
        ],
        echo_log: false,
    };
    let r = xrfusion_vrserver_standin::run(&opts).unwrap();
    assert_eq!(r.init_result, 0);
    for (name, non_null, code) in &r.factory_other_names {
        assert!(!non_null && *code == 105, "{name}");
    }
    assert_eq!(
        r.interfaces_requested,
        [
            "IVRServerDriverHost_006",
            "IVRProperties_001",
            "IVRSettings_003",
            "IVRDriverLog_001",
            "IVRDriverInput_003"
        ]
    );
    assert!(r.interfaces_refused.is_empty(), "{:?}", r.interfaces_refused);
    assert!(r.frames > 70, "{} frames in 1 s", r.frames);
    assert!(r.run_frame_us_p50 < 500.0, "RunFrame p50 {} µs", r.run_frame_us_p50);
    assert!(r.devices.is_empty() && r.poses.is_empty());
    assert!(!r.should_block_standby);
    let log = r.log.join("\n");
    assert!(log.contains("unknown tracker role \"elbow_of_doom\""), "{log}");
    assert!(log.contains("trackers [\"waist\", \"left_foot\"]"), "{log}");
    assert!(log.contains("cleanup"), "{log}");
    let _ = std::fs::remove_dir_all(folder.parent().unwrap());
}

#[test]
fn a_folder_that_does_not_match_its_manifest_is_refused() {
    let folder = driver_folder("renamed");
    let renamed = folder.with_file_name("not-xrfusion");
    std::fs::rename(&folder, &renamed).unwrap();
    let opts = xrfusion_vrserver_standin::Options {
        driver: renamed.clone(),
        scenario: scenario(),
        seed: None,
        epoch_ns: None,
        duration_s: Some(0.1),
        settings: Vec::new(),
        echo_log: false,
    };
    let e = xrfusion_vrserver_standin::run(&opts).unwrap_err();
    assert!(e.contains("manifest name"), "{e}");
    let _ = std::fs::remove_dir_all(renamed.parent().unwrap());
}
