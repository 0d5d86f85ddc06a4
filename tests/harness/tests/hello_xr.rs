//! Debian's hello_xr, end to end against the mock runtime through Debian's loader, with the core
//! validation layer below everything and lavapipe rendering.

use std::time::Duration;

use xrfusion_harness::XrEnv;

const FRAMES: u64 = 300;

fn hello_xr(graphics: &str) {
    let mut env = XrEnv::new();
    env.enable_core_validation();
    env.set("XRFUSION_MOCK_EXIT_AFTER_FRAMES", FRAMES.to_string());
    let out = env.run(env.hello_xr(graphics), Duration::from_secs(180));
    assert!(
        !out.timed_out,
        "hello_xr -g {graphics} timed out after {:?}\n{}",
        out.elapsed,
        out.log()
    );
    assert!(out.status.success(), "hello_xr -g {graphics}: {}\n{}", out.status, out.log());
    // The validation layer really was loaded (it announces its output type) ...
    let all = format!("{}{}", out.stdout, out.stderr);
    assert!(
        all.contains("Core Validation output type: text"),
        "validation layer not loaded\n{}",
        out.log()
    );
    // ... and found nothing.
    let errors = env.validation_errors();
    assert!(errors.is_empty(), "{} validation errors:\n{}", errors.len(), env.validation_output());
    let r = env.report().unwrap_or_else(|e| panic!("{e}\n{}", out.log()));
    assert!(r.frames >= FRAMES, "{} frames", r.frames);
    assert!(r.frames_with_layers >= FRAMES, "{} frames rendered", r.frames_with_layers);
    assert!(r.images_released >= 2 * FRAMES, "{} images rendered", r.images_released);
    assert_eq!(r.panics, 0);
    for f in [
        "xrCreateInstance",
        "xrCreateSession",
        "xrEndSession",
        "xrDestroySession",
        "xrDestroyInstance",
    ] {
        assert_eq!(r.calls_to(f), 1, "{f}: {:?}", r.calls);
    }
    assert_eq!(r.calls_to("xrEndFrame"), r.frames, "every xrEndFrame succeeded");
    // The only errors the mock returned: the loader asking for extension functions of
    // extensions hello_xr did not enable.
    let other: Vec<_> = r.errors.iter().filter(|(f, _)| *f != "xrGetInstanceProcAddr").collect();
    assert!(other.is_empty(), "errors returned: {other:?}");
    assert_eq!(
        r.session_states.last().map(String::as_str),
        Some("EXITING"),
        "{:?}",
        r.session_states
    );
    let ext = if graphics == "Vulkan2" { "XR_KHR_vulkan_enable2" } else { "XR_KHR_vulkan_enable" };
    assert!(r.enabled_extensions.iter().any(|e| e == ext), "{:?}", r.enabled_extensions);
    // Frames are paced at 90 Hz: 300 frames take at least 300/90 s.
    assert!(out.elapsed >= Duration::from_secs_f64(FRAMES as f64 / 90.0), "{:?}", out.elapsed);
    eprintln!(
        "hello_xr -g {graphics}: exit 0, {} frames ({} with layers), {} images, {:?}, 0 validation errors",
        r.frames, r.frames_with_layers, r.images_released, out.elapsed
    );
}

#[test]
fn hello_xr_vulkan_renders_300_frames_with_no_validation_errors() {
    hello_xr("Vulkan");
}

#[test]
fn hello_xr_vulkan2_renders_300_frames_with_no_validation_errors() {
    hello_xr("Vulkan2");
}
