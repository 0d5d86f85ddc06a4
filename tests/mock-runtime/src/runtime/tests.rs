//! State machine and validation tests of the runtime, without a loader (safe API only).

use super::*;

#[derive(Debug, Default)]
struct FakeImages {
    next: u64,
    live: Vec<u64>,
}

impl ImageAllocator for FakeImages {
    fn create(&mut self, _: &SwapchainParams, count: usize) -> XrResult<Vec<u64>> {
        let v: Vec<u64> = (0..count as u64).map(|i| 0x1000 + self.next + i).collect();
        self.next += count as u64;
        self.live.extend(&v);
        Ok(v)
    }
    fn destroy(&mut self, images: &[u64]) {
        self.live.retain(|i| !images.contains(i));
    }
}

fn config() -> Config {
    Config { rate_hz: 1000.0, ..Config::default() }
}

fn info(exts: &[&str]) -> InstanceInfo {
    InstanceInfo {
        application_name: "test".into(),
        api_version: xr::Version::new(1, 0, 0),
        extensions: exts.iter().map(|s| s.to_string()).collect(),
    }
}

fn drain(rt: &mut Runtime, inst: u64) -> Vec<xr::SessionState> {
    let mut v = Vec::new();
    while let Some(e) = rt.poll_event(inst).unwrap() {
        if let Event::SessionState { state, .. } = e {
            v.push(state);
        }
    }
    v
}

fn vulkan_binding() -> Graphics {
    Graphics::Vulkan { instance: 1, physical_device: 2, device: 3, queue_family: 0, queue_index: 0 }
}

const IDENTITY: xr::Posef = xr::Posef {
    orientation: xr::Quaternionf { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
    position: xr::Vector3f { x: 0.0, y: 0.0, z: 0.0 },
};

/// A Vulkan session that has begun, with the instance.
fn vulkan_session(rt: &mut Runtime, cfg: Config) -> (u64, u64) {
    let inst = rt.create_instance(&info(&[EXT_VULKAN]), cfg).unwrap();
    rt.vulkan_requirements(inst, SYSTEM_ID).unwrap();
    let s = rt
        .create_session(
            inst,
            SYSTEM_ID,
            Some(vulkan_binding()),
            Some(Box::new(FakeImages::default())),
        )
        .unwrap();
    (inst, s)
}

#[test]
fn instance_creation_validates_version_name_and_extensions() {
    let mut rt = Runtime::default();
    let mut bad = info(&[]);
    bad.api_version = xr::Version::new(2, 0, 0);
    assert_eq!(rt.create_instance(&bad, config()), Err(xr::Result::ERROR_API_VERSION_UNSUPPORTED));
    let mut bad = info(&[]);
    bad.application_name.clear();
    assert_eq!(rt.create_instance(&bad, config()), Err(xr::Result::ERROR_NAME_INVALID));
    assert_eq!(
        rt.create_instance(&info(&["XR_FB_body_tracking"]), config()),
        Err(xr::Result::ERROR_EXTENSION_NOT_PRESENT)
    );
    // Hand tracking only when configured.
    assert_eq!(
        rt.create_instance(&info(&[EXT_HAND]), config()),
        Err(xr::Result::ERROR_EXTENSION_NOT_PRESENT)
    );
    let cfg = Config { native_hand_tracking: true, ..config() };
    let i = rt.create_instance(&info(&[EXT_HAND, EXT_HEADLESS]), cfg).unwrap();
    assert!(rt.enabled(i).unwrap().hand_tracking);
    assert_eq!(rt.get_system(i, xr::FormFactor::HEAD_MOUNTED_DISPLAY), Ok(SYSTEM_ID));
    assert_eq!(
        rt.get_system(i, xr::FormFactor::HANDHELD_DISPLAY),
        Err(xr::Result::ERROR_FORM_FACTOR_UNSUPPORTED)
    );
    assert_eq!(rt.check_system(i, 7), Err(xr::Result::ERROR_SYSTEM_INVALID));
    rt.destroy_instance(i).unwrap();
    assert_eq!(rt.destroy_instance(i), Err(xr::Result::ERROR_HANDLE_INVALID));
    let bad_scenario = Config { scenario: Some("/nonexistent/x.toml".into()), ..config() };
    assert_eq!(
        rt.create_instance(&info(&[]), bad_scenario),
        Err(xr::Result::ERROR_RUNTIME_FAILURE)
    );
    assert_eq!(rt.report.config_errors.len(), 1);
}

#[test]
fn sessions_need_graphics_requirements_or_headless() {
    let mut rt = Runtime::default();
    let inst = rt.create_instance(&info(&[EXT_VULKAN]), config()).unwrap();
    assert_eq!(
        rt.create_session(inst, SYSTEM_ID, None, None),
        Err(xr::Result::ERROR_GRAPHICS_DEVICE_INVALID)
    );
    assert_eq!(
        rt.create_session(inst, SYSTEM_ID, Some(vulkan_binding()), None),
        Err(xr::Result::ERROR_GRAPHICS_REQUIREMENTS_CALL_MISSING)
    );
    rt.vulkan_requirements(inst, SYSTEM_ID).unwrap();
    rt.note_vulkan_physical_device(inst, 99).unwrap();
    assert_eq!(
        rt.create_session(inst, SYSTEM_ID, Some(vulkan_binding()), None),
        Err(xr::Result::ERROR_GRAPHICS_DEVICE_INVALID),
        "the physical device must be the one handed out"
    );
    let headless = rt.create_instance(&info(&[EXT_HEADLESS]), config()).unwrap();
    let s = rt.create_session(headless, SYSTEM_ID, None, None).unwrap();
    assert_eq!(rt.session_graphics(s), Ok(Graphics::Headless));
    assert_eq!(rt.swapchain_formats(s), Ok(vec![]));
    assert_eq!(
        rt.create_session(headless, SYSTEM_ID, None, None),
        Err(xr::Result::ERROR_LIMIT_REACHED)
    );
}

#[test]
fn the_lifecycle_runs_to_exiting_after_the_configured_frames() {
    let mut rt = Runtime::default();
    let cfg = Config { exit_after_frames: Some(5), ..config() };
    let (inst, s) = vulkan_session(&mut rt, cfg);
    assert_eq!(drain(&mut rt, inst), [xr::SessionState::IDLE, xr::SessionState::READY]);
    assert_eq!(rt.end_session(s), Err(xr::Result::ERROR_SESSION_NOT_RUNNING));
    assert_eq!(rt.begin_frame(s), Err(xr::Result::ERROR_SESSION_NOT_RUNNING));
    assert_eq!(
        rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_MONO),
        Err(xr::Result::ERROR_VIEW_CONFIGURATION_TYPE_UNSUPPORTED)
    );
    rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
    assert_eq!(
        rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO),
        Err(xr::Result::ERROR_SESSION_RUNNING)
    );
    // Begin without a wait is out of order; end without begin too.
    assert_eq!(rt.begin_frame(s), Err(xr::Result::ERROR_CALL_ORDER_INVALID));
    assert_eq!(
        rt.end_frame(s, 1, xr::EnvironmentBlendMode::OPAQUE, &[]),
        Err(xr::Result::ERROR_CALL_ORDER_INVALID)
    );
    let mut last = 0;
    for k in 0..5 {
        let w = rt.wait_frame_reserve(s).unwrap();
        let f = rt.wait_frame_finish(s, w).unwrap();
        assert!(f.predicted_display_time > last, "display times increase");
        last = f.predicted_display_time;
        assert_eq!(f.predicted_display_period, 1_000_000);
        assert!(f.should_render);
        if k == 0 {
            assert_eq!(
                drain(&mut rt, inst),
                [
                    xr::SessionState::SYNCHRONIZED,
                    xr::SessionState::VISIBLE,
                    xr::SessionState::FOCUSED
                ]
            );
            assert_eq!(rt.end_session(s), Err(xr::Result::ERROR_SESSION_NOT_STOPPING));
        }
        assert_eq!(rt.begin_frame(s), Ok(xr::Result::SUCCESS));
        assert_eq!(
            rt.end_frame(s, 0, xr::EnvironmentBlendMode::OPAQUE, &[]),
            Err(xr::Result::ERROR_TIME_INVALID)
        );
        assert_eq!(
            rt.end_frame(s, last, xr::EnvironmentBlendMode::ADDITIVE, &[]),
            Err(xr::Result::ERROR_ENVIRONMENT_BLEND_MODE_UNSUPPORTED)
        );
        rt.end_frame(s, last, xr::EnvironmentBlendMode::OPAQUE, &[]).unwrap();
    }
    assert_eq!(rt.frames(s), Ok(5));
    assert_eq!(
        drain(&mut rt, inst),
        [xr::SessionState::VISIBLE, xr::SessionState::SYNCHRONIZED, xr::SessionState::STOPPING]
    );
    rt.end_session(s).unwrap();
    assert_eq!(drain(&mut rt, inst), [xr::SessionState::IDLE, xr::SessionState::EXITING]);
    assert_eq!(rt.request_exit_session(s), Err(xr::Result::ERROR_SESSION_NOT_RUNNING));
}

#[test]
fn a_second_begin_frame_discards_and_headless_sessions_focus_at_once() {
    let mut rt = Runtime::default();
    let inst = rt.create_instance(&info(&[EXT_HEADLESS]), config()).unwrap();
    let s = rt.create_session(inst, SYSTEM_ID, None, None).unwrap();
    drain(&mut rt, inst);
    // Headless: any view configuration is ignored.
    rt.begin_session(s, xr::ViewConfigurationType::from_raw(0)).unwrap();
    assert_eq!(
        drain(&mut rt, inst),
        [xr::SessionState::SYNCHRONIZED, xr::SessionState::VISIBLE, xr::SessionState::FOCUSED]
    );
    for _ in 0..2 {
        let w = rt.wait_frame_reserve(s).unwrap();
        let f = rt.wait_frame_finish(s, w).unwrap();
        assert!(!f.should_render, "headless never renders");
    }
    assert_eq!(rt.begin_frame(s), Ok(xr::Result::SUCCESS));
    assert_eq!(rt.begin_frame(s), Ok(xr::Result::FRAME_DISCARDED));
    assert_eq!(rt.begin_frame(s), Err(xr::Result::ERROR_CALL_ORDER_INVALID));
    rt.request_exit_session(s).unwrap();
    assert_eq!(
        drain(&mut rt, inst),
        [xr::SessionState::VISIBLE, xr::SessionState::SYNCHRONIZED, xr::SessionState::STOPPING]
    );
    rt.end_session(s).unwrap();
    assert_eq!(drain(&mut rt, inst), [xr::SessionState::IDLE, xr::SessionState::EXITING]);
}

#[test]
fn wait_frame_paces_in_real_time() {
    let mut cfg = config();
    cfg.rate_hz = 100.0;
    let (inst, s) = with(|rt| vulkan_session(rt, cfg));
    with(|rt| rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO)).unwrap();
    let t0 = now_ns();
    let mut times = Vec::new();
    for _ in 0..11 {
        let f = wait_frame(s).unwrap();
        times.push(f.predicted_display_time);
        with(|rt| {
            rt.begin_frame(s).unwrap();
            rt.end_frame(s, f.predicted_display_time, xr::EnvironmentBlendMode::OPAQUE, &[])
        })
        .unwrap();
    }
    let elapsed = (now_ns() - t0) as f64 * 1e-9;
    // 10 periods of 10 ms after the first frame, which does not wait.
    assert!(elapsed >= 0.099, "{elapsed} s for 10 paced frames");
    assert!(elapsed < 0.5, "{elapsed} s");
    for w in times.windows(2) {
        assert!(w[1] - w[0] >= 9_000_000, "{:?}", w);
    }
    with(|rt| rt.destroy_instance(inst)).unwrap();
}

#[test]
fn swapchain_images_follow_acquire_wait_release_order_and_layers_are_checked() {
    let mut rt = Runtime::default();
    let (inst, s) = vulkan_session(&mut rt, config());
    let mut p = SwapchainParams {
        create_flags: 0,
        usage_flags: 0x21,
        format: 50,
        sample_count: 1,
        width: 64,
        height: 32,
        face_count: 1,
        array_size: 1,
        mip_count: 1,
    };
    p.format = 1;
    assert_eq!(rt.create_swapchain(s, &p), Err(xr::Result::ERROR_SWAPCHAIN_FORMAT_UNSUPPORTED));
    p.format = 50;
    p.width = 0;
    assert_eq!(rt.create_swapchain(s, &p), Err(xr::Result::ERROR_VALIDATION_FAILURE));
    p.width = 64;
    let sc = rt.create_swapchain(s, &p).unwrap();
    let (images, _) = rt.swapchain_images(sc).unwrap();
    assert_eq!(images.len(), SWAPCHAIN_IMAGES);
    assert_eq!(rt.wait_image(sc, 0), Err(xr::Result::ERROR_CALL_ORDER_INVALID));
    assert_eq!(rt.release_image(sc), Err(xr::Result::ERROR_CALL_ORDER_INVALID));
    assert_eq!(rt.acquire_image(sc), Ok(0));
    assert_eq!(rt.release_image(sc), Err(xr::Result::ERROR_CALL_ORDER_INVALID));
    assert_eq!(rt.acquire_image(sc), Ok(1));
    assert_eq!(rt.acquire_image(sc), Ok(2));
    assert_eq!(rt.acquire_image(sc), Err(xr::Result::ERROR_CALL_ORDER_INVALID));
    rt.wait_image(sc, 0).unwrap();
    rt.release_image(sc).unwrap();
    assert_eq!(rt.acquire_image(sc), Ok(0), "round robin");

    let space = rt.create_reference_space(s, xr::ReferenceSpaceType::LOCAL, &IDENTITY).unwrap();
    rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
    let w = rt.wait_frame_reserve(s).unwrap();
    let f = rt.wait_frame_finish(s, w).unwrap();
    rt.begin_frame(s).unwrap();
    let view = SubImage { swapchain: sc, x: 0, y: 0, width: 64, height: 32, array_index: 0 };
    let t = f.predicted_display_time;
    let opaque = xr::EnvironmentBlendMode::OPAQUE;
    let one_view = [Layer::Projection { space, views: vec![view] }];
    assert_eq!(rt.end_frame(s, t, opaque, &one_view), Err(xr::Result::ERROR_VALIDATION_FAILURE));
    let big = SubImage { width: 65, ..view };
    let l = [Layer::Projection { space, views: vec![view, big] }];
    assert_eq!(rt.end_frame(s, t, opaque, &l), Err(xr::Result::ERROR_SWAPCHAIN_RECT_INVALID));
    let l = [Layer::Projection { space: 12345, views: vec![view, view] }];
    assert_eq!(rt.end_frame(s, t, opaque, &l), Err(xr::Result::ERROR_HANDLE_INVALID));
    let l = [Layer::Unsupported(1000)];
    assert_eq!(rt.end_frame(s, t, opaque, &l), Err(xr::Result::ERROR_LAYER_INVALID));
    let l = [Layer::Projection { space, views: vec![view, view] }];
    rt.end_frame(s, t, opaque, &l).unwrap();
    assert_eq!(rt.report.frames_with_layers, 1);

    // Destroying the session frees the images.
    rt.destroy_session(s).unwrap();
    assert_eq!(rt.swapchain_images(sc), Err(xr::Result::ERROR_HANDLE_INVALID));
    assert_eq!(rt.locate_space(space, space, 1), Err(xr::Result::ERROR_HANDLE_INVALID));
    rt.destroy_instance(inst).unwrap();
}

#[test]
fn an_unreleased_swapchain_is_an_invalid_layer() {
    let mut rt = Runtime::default();
    let (_, s) = vulkan_session(&mut rt, config());
    let p = SwapchainParams {
        create_flags: 0,
        usage_flags: 0x21,
        format: 43,
        sample_count: 1,
        width: 8,
        height: 8,
        face_count: 1,
        array_size: 1,
        mip_count: 1,
    };
    let sc = rt.create_swapchain(s, &p).unwrap();
    let space = rt.create_reference_space(s, xr::ReferenceSpaceType::STAGE, &IDENTITY).unwrap();
    rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
    let w = rt.wait_frame_reserve(s).unwrap();
    let f = rt.wait_frame_finish(s, w).unwrap();
    rt.begin_frame(s).unwrap();
    let v = SubImage { swapchain: sc, x: 0, y: 0, width: 8, height: 8, array_index: 0 };
    let l = [Layer::Projection { space, views: vec![v, v] }];
    assert_eq!(
        rt.end_frame(s, f.predicted_display_time, xr::EnvironmentBlendMode::OPAQUE, &l),
        Err(xr::Result::ERROR_LAYER_INVALID)
    );
}

/// hello_xr's action set-up, in miniature.
fn actions(rt: &mut Runtime, inst: u64) -> (u64, u64, u64, u64, [u64; 2]) {
    let set = rt.create_action_set(inst, "gameplay", "Gameplay", 0).unwrap();
    let left = rt.string_to_path(inst, "/user/hand/left").unwrap();
    let right = rt.string_to_path(inst, "/user/hand/right").unwrap();
    let pose = rt
        .create_action(set, "hand_pose", xr::ActionType::POSE_INPUT, &[left, right], "Hand Pose")
        .unwrap();
    let grab = rt
        .create_action(
            set,
            "grab_object",
            xr::ActionType::FLOAT_INPUT,
            &[left, right],
            "Grab Object",
        )
        .unwrap();
    (set, pose, grab, left, [left, right])
}

#[test]
fn action_names_paths_and_bindings_are_validated() {
    let mut rt = Runtime::default();
    let inst = rt.create_instance(&info(&[EXT_HEADLESS]), config()).unwrap();
    assert_eq!(rt.string_to_path(inst, "/user/Hand"), Err(xr::Result::ERROR_PATH_FORMAT_INVALID));
    assert_eq!(rt.path_to_string(inst, 999), Err(xr::Result::ERROR_PATH_INVALID));
    let p = rt.string_to_path(inst, "/user/hand/left").unwrap();
    assert_eq!(rt.string_to_path(inst, "/user/hand/left"), Ok(p), "paths are interned");
    assert_eq!(rt.path_to_string(inst, p).as_deref(), Ok("/user/hand/left"));
    assert_eq!(
        rt.create_action_set(inst, "Bad", "Bad", 0),
        Err(xr::Result::ERROR_PATH_FORMAT_INVALID)
    );
    assert_eq!(
        rt.create_action_set(inst, "ok", "", 0),
        Err(xr::Result::ERROR_LOCALIZED_NAME_INVALID)
    );
    let (set, pose, grab, left, _) = actions(&mut rt, inst);
    assert_eq!(
        rt.create_action_set(inst, "gameplay", "Other", 0),
        Err(xr::Result::ERROR_NAME_DUPLICATED)
    );
    assert_eq!(
        rt.create_action(set, "hand_pose", xr::ActionType::POSE_INPUT, &[], "X"),
        Err(xr::Result::ERROR_NAME_DUPLICATED)
    );
    assert_eq!(
        rt.create_action(set, "x", xr::ActionType::POSE_INPUT, &[], "Hand Pose"),
        Err(xr::Result::ERROR_LOCALIZED_NAME_DUPLICATED)
    );
    let input = rt.string_to_path(inst, "/user/hand/left/input").unwrap();
    assert_eq!(
        rt.create_action(set, "y", xr::ActionType::BOOLEAN_INPUT, &[input], "Y"),
        Err(xr::Result::ERROR_PATH_UNSUPPORTED)
    );
    assert_eq!(
        rt.create_action(set, "y", xr::ActionType::BOOLEAN_INPUT, &[left, left], "Y"),
        Err(xr::Result::ERROR_PATH_UNSUPPORTED)
    );
    let touch = rt.string_to_path(inst, paths::TOUCH).unwrap();
    let simple = rt.string_to_path(inst, paths::SIMPLE).unwrap();
    let acme = rt.string_to_path(inst, "/interaction_profiles/acme/stick").unwrap();
    let grip_l = rt.string_to_path(inst, "/user/hand/left/input/grip/pose").unwrap();
    let squeeze_l = rt.string_to_path(inst, "/user/hand/left/input/squeeze/value").unwrap();
    let select_l = rt.string_to_path(inst, "/user/hand/left/input/select/click").unwrap();
    assert_eq!(
        rt.suggest_bindings(inst, acme, &[(pose, grip_l)]),
        Err(xr::Result::ERROR_PATH_UNSUPPORTED)
    );
    assert_eq!(
        rt.suggest_bindings(inst, simple, &[(grab, squeeze_l)]),
        Err(xr::Result::ERROR_PATH_UNSUPPORTED),
        "simple_controller has no squeeze"
    );
    assert_eq!(
        rt.suggest_bindings(inst, touch, &[(12345, grip_l)]),
        Err(xr::Result::ERROR_HANDLE_INVALID)
    );
    rt.suggest_bindings(inst, simple, &[(pose, grip_l), (grab, select_l)]).unwrap();
    rt.suggest_bindings(inst, touch, &[(pose, grip_l), (grab, squeeze_l)]).unwrap();

    let s = rt.create_session(inst, SYSTEM_ID, None, None).unwrap();
    assert_eq!(
        rt.action_state(s, grab, 0, xr::ActionType::FLOAT_INPUT),
        Err(xr::Result::ERROR_ACTIONSET_NOT_ATTACHED)
    );
    assert_eq!(rt.sync_actions(s, &[(set, 0)]), Err(xr::Result::ERROR_ACTIONSET_NOT_ATTACHED));
    rt.attach_action_sets(s, &[set]).unwrap();
    assert_eq!(
        rt.attach_action_sets(s, &[set]),
        Err(xr::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED)
    );
    assert_eq!(
        rt.create_action(set, "late", xr::ActionType::BOOLEAN_INPUT, &[], "Late"),
        Err(xr::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED)
    );
    assert_eq!(
        rt.suggest_bindings(inst, touch, &[(pose, grip_l)]),
        Err(xr::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED)
    );
    assert_eq!(rt.current_interaction_profile(s, left), Ok(touch), "touch is preferred");
    assert_eq!(
        rt.action_state(s, grab, 0, xr::ActionType::BOOLEAN_INPUT),
        Err(xr::Result::ERROR_ACTION_TYPE_MISMATCH)
    );
    assert_eq!(
        rt.action_state(s, grab, input, xr::ActionType::FLOAT_INPUT),
        Err(xr::Result::ERROR_PATH_UNSUPPORTED)
    );
    // Not focused yet: sync says so and nothing is active.
    assert_eq!(rt.sync_actions(s, &[(set, 0)]), Ok(xr::Result::SESSION_NOT_FOCUSED));
    assert_eq!(rt.action_state(s, grab, left, xr::ActionType::FLOAT_INPUT), Ok(false));
    rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
    assert_eq!(rt.sync_actions(s, &[(set, 0)]), Ok(xr::Result::SUCCESS));
    assert_eq!(rt.action_state(s, grab, left, xr::ActionType::FLOAT_INPUT), Ok(true));
    assert_eq!(rt.action_state(s, pose, 0, xr::ActionType::POSE_INPUT), Ok(true));
    let bound = rt.enumerate_bound_sources(s, grab).unwrap();
    assert_eq!(bound, vec![squeeze_l]);
    let name = rt.localized_source_name(s, squeeze_l, 0b111).unwrap();
    assert_eq!(name, "Left Hand Oculus Touch Controller squeeze value");
    assert!(matches!(
        rt.poll_event(inst).unwrap(),
        Some(Event::SessionState { state: xr::SessionState::IDLE, .. })
    ));
}

#[test]
fn spaces_follow_the_scenario_truth() {
    let mut rt = Runtime::default();
    let inst = rt.create_instance(&info(&[EXT_HEADLESS]), config()).unwrap();
    let truth = rt.truth(inst).unwrap();
    let (set, pose, _, left, [_, right]) = actions(&mut rt, inst);
    let touch = rt.string_to_path(inst, paths::TOUCH).unwrap();
    let grip_l = rt.string_to_path(inst, "/user/hand/left/input/grip/pose").unwrap();
    let aim_r = rt.string_to_path(inst, "/user/hand/right/input/aim/pose").unwrap();
    rt.suggest_bindings(inst, touch, &[(pose, grip_l), (pose, aim_r)]).unwrap();
    let s = rt.create_session(inst, SYSTEM_ID, None, None).unwrap();
    let stage = rt.create_reference_space(s, xr::ReferenceSpaceType::STAGE, &IDENTITY).unwrap();
    let view = rt.create_reference_space(s, xr::ReferenceSpaceType::VIEW, &IDENTITY).unwrap();
    let local = rt.create_reference_space(s, xr::ReferenceSpaceType::LOCAL, &IDENTITY).unwrap();
    let bad =
        xr::Posef { orientation: xr::Quaternionf { x: 0.0, y: 0.0, z: 0.0, w: 2.0 }, ..IDENTITY };
    assert_eq!(
        rt.create_reference_space(s, xr::ReferenceSpaceType::STAGE, &bad),
        Err(xr::Result::ERROR_POSE_INVALID)
    );
    assert_eq!(
        rt.create_reference_space(s, xr::ReferenceSpaceType::UNBOUNDED_MSFT, &IDENTITY),
        Err(xr::Result::ERROR_REFERENCE_SPACE_UNSUPPORTED)
    );
    let hand_l = rt.create_action_space(s, pose, left, &IDENTITY).unwrap();
    let hand_r = rt.create_action_space(s, pose, right, &IDENTITY).unwrap();
    let t = truth.epoch_ns() + 1_500_000_000;
    assert_eq!(rt.locate_space(view, stage, 0), Err(xr::Result::ERROR_TIME_INVALID));
    let head = rt.locate_space(view, stage, t).unwrap();
    assert_eq!(head.flags, 0b1111);
    let want = truth.device_pose(DeviceRole::Head, t).unwrap();
    assert!((head.pose.translation.vector - want.translation.vector).norm() < 1e-9);
    assert!(head.pose.rotation.angle_to(&want.rotation) < 1e-9);
    let (v, _) = head.velocity.unwrap();
    let p2 = truth.device_pose(DeviceRole::Head, t + 10_000_000).unwrap().translation.vector;
    let p0 = truth.device_pose(DeviceRole::Head, t - 10_000_000).unwrap().translation.vector;
    assert!((v - (p2 - p0) / 0.02).norm() < 0.05, "velocity {v}");
    // VIEW in LOCAL composes through stage.
    let in_local = rt.locate_space(view, local, t).unwrap();
    let stage_from_local = rt.locate_space(local, stage, t).unwrap().pose;
    assert!(
        ((stage_from_local * in_local.pose).translation.vector - want.translation.vector).norm()
            < 1e-9
    );

    // Inactive until the session is focused and the actions synced.
    assert_eq!(rt.locate_space(hand_l, stage, t).unwrap().flags, 0);
    rt.attach_action_sets(s, &[set]).unwrap();
    rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
    assert_eq!(rt.locate_space(hand_l, stage, t).unwrap().flags, 0);
    rt.sync_actions(s, &[(set, 0)]).unwrap();
    let l = rt.locate_space(hand_l, stage, t).unwrap();
    assert_eq!(l.flags, 0b1111);
    let grip = truth.device_pose(DeviceRole::LeftHand, t).unwrap();
    assert!((l.pose.translation.vector - grip.translation.vector).norm() < 1e-9);
    let r = rt.locate_space(hand_r, stage, t).unwrap();
    let aim = truth.device_pose(DeviceRole::RightHand, t).unwrap()
        * Isometry3::translation(0.0, 0.0, -AIM_FROM_GRIP_FORWARD_M);
    assert!((r.pose.translation.vector - aim.translation.vector).norm() < 1e-9);

    // Views: two eyes an IPD apart around the head.
    let (flags, views) =
        rt.locate_views(s, xr::ViewConfigurationType::PRIMARY_STEREO, t, stage).unwrap();
    assert_eq!((flags, views.len()), (0b1111, 2));
    let d = views[1].pose.translation.vector - views[0].pose.translation.vector;
    assert!((d.norm() - IPD_M).abs() < 1e-9);
    assert!((d.normalize() - want.rotation * Vector3::x()).norm() < 1e-9, "right eye on +X");
}

#[test]
fn native_hand_joints_are_the_truth_and_need_focus_and_26_joints() {
    let mut rt = Runtime::default();
    let cfg = Config { native_hand_tracking: true, ..config() };
    let inst = rt.create_instance(&info(&[EXT_HEADLESS, EXT_HAND]), cfg).unwrap();
    let truth = rt.truth(inst).unwrap();
    let s = rt.create_session(inst, SYSTEM_ID, None, None).unwrap();
    let stage = rt.create_reference_space(s, xr::ReferenceSpaceType::STAGE, &IDENTITY).unwrap();
    assert_eq!(
        rt.create_hand_tracker(s, xr::HandEXT::from_raw(3), xr::HandJointSetEXT::DEFAULT),
        Err(xr::Result::ERROR_VALIDATION_FAILURE)
    );
    let ht = rt.create_hand_tracker(s, xr::HandEXT::RIGHT, xr::HandJointSetEXT::DEFAULT).unwrap();
    let t = truth.epoch_ns() + 700_000_000;
    assert_eq!(rt.locate_hand_joints(ht, stage, t, 25), Err(xr::Result::ERROR_VALIDATION_FAILURE));
    assert_eq!(rt.locate_hand_joints(ht, stage, t, 26), Ok(None), "inactive before focus");
    rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
    let joints = rt.locate_hand_joints(ht, stage, t, 26).unwrap().unwrap();
    let want = truth.hand_joints(Side::Right, t);
    for (j, w) in joints.iter().zip(want.iter()) {
        assert_eq!(j.flags, 0b1111);
        assert!((j.pose.translation.vector - w.0.translation.vector).norm() < 1e-9);
        assert!(j.radius > 0.0);
    }
    // Without the extension enabled there is no hand tracking.
    let plain = rt.create_instance(&info(&[EXT_HEADLESS]), config()).unwrap();
    let s2 = rt.create_session(plain, SYSTEM_ID, None, None).unwrap();
    assert_eq!(
        rt.create_hand_tracker(s2, xr::HandEXT::LEFT, xr::HandJointSetEXT::DEFAULT),
        Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED)
    );
}

/// The native FB body: the spec's errors (joint set, joint count, time, handle), inactive
/// before focus; then the truth's body through the simulated estimator: every joint valid,
/// about the configured error off the truth (none at 0 mm), some joints only inferred over a
/// minute with frequent gaps; a skeleton of 70 joints rooted at ROOT.
#[test]
fn native_body_joints_are_the_truth_with_estimator_error_and_the_specs_errors() {
    use xrfusion_engine::skeleton::joint_sets::{locate_body, JointSet};
    let mean_error = |mm: f64, per_min: f64| {
        let mut rt = Runtime::default();
        let fb = crate::config::NativeBodies { fb: true, ..Default::default() };
        let mut cfg = Config { native_bodies: fb, ..config() };
        let k = mm * 1e-3 / crate::config::native_body_rms_m(&cfg.native_body_noise);
        let n = &mut cfg.native_body_noise;
        (n.bias_m, n.white_m, n.rotation_rad) = (n.bias_m * k, n.white_m * k, n.rotation_rad * k);
        n.untracked_per_min = per_min;
        let inst = rt.create_instance(&info(&[EXT_HEADLESS, EXT_FB_BODY]), cfg).unwrap();
        assert!(rt.supports_body_tracking(inst, BodyExt::Fb).unwrap());
        assert!(!rt.supports_body_tracking(inst, BodyExt::Htc).unwrap());
        let truth = rt.truth(inst).unwrap();
        let s = rt.create_session(inst, SYSTEM_ID, None, None).unwrap();
        let stage = rt.create_reference_space(s, xr::ReferenceSpaceType::STAGE, &IDENTITY).unwrap();
        assert_eq!(
            rt.create_body_tracker_fb(s, xr::BodyJointSetFB::from_raw(7)),
            Err(xr::Result::ERROR_VALIDATION_FAILURE)
        );
        let bt = rt.create_body_tracker_fb(s, xr::BodyJointSetFB::DEFAULT).unwrap();
        let t0 = truth.epoch_ns() + 500_000_000;
        assert_eq!(
            rt.locate_body_joints(BodyExt::Fb, bt, stage, t0, 84),
            Err(xr::Result::ERROR_VALIDATION_FAILURE)
        );
        assert_eq!(
            rt.locate_body_joints(BodyExt::Fb, bt, stage, 0, 70),
            Err(xr::Result::ERROR_TIME_INVALID)
        );
        assert_eq!(
            rt.locate_body_joints(BodyExt::Fb, bt + 1, stage, t0, 70),
            Err(xr::Result::ERROR_HANDLE_INVALID)
        );
        assert_eq!(
            rt.locate_body_joints(BodyExt::Fb, bt, stage, t0, 70),
            Ok(None),
            "inactive before focus"
        );
        rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
        let (mut sum, mut n, mut inferred) = (0.0, 0.0, 0);
        let mut want = Vec::new();
        for f in 0..(60 * 30) {
            let t = t0 + f * 33_333_333;
            let joints = rt.locate_body_joints(BodyExt::Fb, bt, stage, t, 70).unwrap().unwrap();
            assert!(locate_body(Some(&truth.skeleton(t)), JointSet::FbBody, &mut want));
            // The body joints (0-17); the hands (18-69) are the truth's.
            for (j, w) in joints.iter().zip(&want).take(18) {
                assert_eq!(j.flags & 0b11, 0b11, "always valid");
                inferred += (j.flags & 0b1100 == 0) as usize;
                sum += (j.pose.translation.vector - w.pose.translation.vector).norm();
                n += 1.0;
            }
        }
        let skel = rt.get_body_skeleton_fb(bt, 70).unwrap();
        assert_eq!(skel.len(), 70);
        assert_eq!(skel[0].0, -1, "ROOT has no parent");
        assert!(skel.iter().skip(1).all(|(p, _)| (0..70).contains(p)));
        assert_eq!(rt.get_body_skeleton_fb(bt, 69), Err(xr::Result::ERROR_VALIDATION_FAILURE));
        rt.destroy_body_tracker(BodyExt::Fb, bt).unwrap();
        assert_eq!(rt.destroy_body_tracker(BodyExt::Fb, bt), Err(xr::Result::ERROR_HANDLE_INVALID));
        (sum / n, inferred)
    };
    let (exact, none) = mean_error(0.0, 0.0);
    assert!(exact < 1e-9 && none == 0, "{exact} {none}");
    let (e, inferred) = mean_error(30.0, 20.0);
    // Mean 3-D error of a 30 mm RMS Gaussian-like error: ~25 mm (inferred joints twice that).
    assert!((0.015..0.04).contains(&e), "{e}");
    assert!(inferred > 100, "{inferred}");
    // Without the extension enabled there is no body tracking.
    let mut rt = Runtime::default();
    let plain = rt.create_instance(&info(&[EXT_HEADLESS]), config()).unwrap();
    let s2 = rt.create_session(plain, SYSTEM_ID, None, None).unwrap();
    assert_eq!(
        rt.create_body_tracker_fb(s2, xr::BodyJointSetFB::DEFAULT),
        Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED)
    );
}

/// XR_META_body_tracking_full_body, XR_HTC_body_tracking and XR_BD_body_tracking offered
/// natively: each tracker locates its set's joints of the same estimated body (the legs of
/// META's and BD's sets too), with the spec's validation: a joint set the app did not enable
/// or that does not exist, a wrong count, another extension's handle.
#[test]
fn native_meta_htc_and_bd_bodies_locate_their_sets_with_the_specs_errors() {
    use crate::config::NativeBodies;
    use xrfusion_engine::skeleton::joint_sets::{locate_body, JointSet};
    let all = NativeBodies { fb: true, meta: true, htc: true, bd: true };
    let names: Vec<&str> = offered_extensions(&Config { native_bodies: all, ..config() })
        .iter()
        .map(|e| e.name)
        .collect();
    for e in [EXT_FB_BODY, EXT_META_BODY, EXT_HTC_BODY, EXT_BD_BODY] {
        assert!(names.contains(&e), "{e} offered: {names:?}");
    }
    let mut cfg = Config { native_bodies: all, ..config() };
    cfg.native_body_noise.untracked_per_min = 0.0;
    let mut rt = Runtime::default();
    // FB without META: the META set is a validation error.
    let fb_only = rt.create_instance(&info(&[EXT_HEADLESS, EXT_FB_BODY]), cfg.clone()).unwrap();
    let s = rt.create_session(fb_only, SYSTEM_ID, None, None).unwrap();
    assert!(!rt.supports_full_body_tracking(fb_only).unwrap());
    assert_eq!(
        rt.create_body_tracker_fb(s, FULL_BODY_META),
        Err(xr::Result::ERROR_VALIDATION_FAILURE)
    );
    assert_eq!(
        rt.create_body_tracker_htc(s, xr::BodyJointSetHTC::FULL),
        Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED)
    );
    rt.destroy_instance(fb_only).unwrap();

    let exts = [EXT_HEADLESS, EXT_FB_BODY, EXT_META_BODY, EXT_HTC_BODY, EXT_BD_BODY];
    let inst = rt.create_instance(&info(&exts), cfg).unwrap();
    assert!(rt.supports_full_body_tracking(inst).unwrap());
    for ext in [BodyExt::Fb, BodyExt::Htc, BodyExt::Bd] {
        assert!(rt.supports_body_tracking(inst, ext).unwrap());
    }
    let truth = rt.truth(inst).unwrap();
    let s = rt.create_session(inst, SYSTEM_ID, None, None).unwrap();
    let stage = rt.create_reference_space(s, xr::ReferenceSpaceType::STAGE, &IDENTITY).unwrap();
    assert_eq!(
        rt.create_body_tracker_htc(s, xr::BodyJointSetHTC::from_raw(1)),
        Err(xr::Result::ERROR_VALIDATION_FAILURE)
    );
    assert_eq!(
        rt.create_body_tracker_bd(s, xr::BodyJointSetBD::from_raw(0)),
        Err(xr::Result::ERROR_VALIDATION_FAILURE),
        "BD has no set 0"
    );
    let meta = rt.create_body_tracker_fb(s, FULL_BODY_META).unwrap();
    let htc = rt.create_body_tracker_htc(s, xr::BodyJointSetHTC::FULL).unwrap();
    let bd = rt.create_body_tracker_bd(s, xr::BodyJointSetBD::FULL_BODY_JOINTS).unwrap();
    let bd16 = rt.create_body_tracker_bd(s, xr::BodyJointSetBD::BODY_WITHOUT_ARM).unwrap();
    let trackers = [
        (BodyExt::Fb, meta, JointSet::MetaFullBody, 84),
        (BodyExt::Htc, htc, JointSet::HtcBody, 26),
        (BodyExt::Bd, bd, JointSet::BdBody, 24),
        (BodyExt::Bd, bd16, JointSet::BdBody, 16),
    ];
    let t0 = truth.epoch_ns() + 500_000_000;
    for (ext, t, _, n) in trackers {
        assert_eq!(rt.locate_body_joints(ext, t, stage, t0, n), Ok(None), "inactive before focus");
        assert_eq!(
            rt.locate_body_joints(ext, t, stage, t0, n + 1),
            Err(xr::Result::ERROR_VALIDATION_FAILURE)
        );
    }
    assert_eq!(
        rt.locate_body_joints(BodyExt::Htc, bd, stage, t0, 24),
        Err(xr::Result::ERROR_HANDLE_INVALID),
        "a BD handle is no HTC tracker"
    );
    assert_eq!(rt.destroy_body_tracker(BodyExt::Fb, htc), Err(xr::Result::ERROR_HANDLE_INVALID));
    rt.begin_session(s, xr::ViewConfigurationType::PRIMARY_STEREO).unwrap();
    let mut want = Vec::new();
    for (ext, t, set, n) in trackers {
        let (mut sum, mut count) = (0.0, 0.0);
        for f in 0..300 {
            let time = t0 + f * 33_333_333;
            let joints = rt.locate_body_joints(ext, t, stage, time, n).unwrap().unwrap();
            assert_eq!(joints.len(), n as usize);
            assert!(locate_body(Some(&truth.skeleton(time)), set, &mut want));
            for (j, w) in joints.iter().zip(&want) {
                assert_eq!(j.flags, 0b1111, "{ext:?} {n}: valid and tracked (no gaps)");
                sum += (j.pose.translation.vector - w.pose.translation.vector).norm();
                count += 1.0;
            }
        }
        // The configured ~28 mm RMS (hands, of the 84, are the truth's).
        let mean = sum / count;
        assert!((0.005..0.04).contains(&mean), "{ext:?} {n}: {mean}");
    }
    let skel = rt.get_body_skeleton_fb(meta, 84).unwrap();
    assert_eq!(skel.len(), 84);
    assert!(skel.iter().skip(1).all(|(p, _)| (0..84).contains(p)), "every joint but ROOT parented");
    assert_eq!(rt.get_body_skeleton_fb(meta, 70), Err(xr::Result::ERROR_VALIDATION_FAILURE));
    let gen = HTC_SKELETON_GENERATION;
    assert_eq!(rt.get_body_skeleton_htc(htc, stage, gen, 26).unwrap().len(), 26);
    assert_eq!(
        rt.get_body_skeleton_htc(htc, stage, gen + 1, 26),
        Err(xr::Result::ERROR_VALIDATION_FAILURE),
        "an id never returned"
    );
    for (ext, t, _, _) in trackers {
        rt.destroy_body_tracker(ext, t).unwrap();
        assert_eq!(rt.destroy_body_tracker(ext, t), Err(xr::Result::ERROR_HANDLE_INVALID));
    }
}

#[test]
fn timespec_conversion_is_one_to_one() {
    let mut rt = Runtime::default();
    let inst = rt.create_instance(&info(&[EXT_TIMESPEC]), config()).unwrap();
    assert_eq!(rt.timespec_to_time(inst, 12, 345), Ok(12_000_000_345));
    assert_eq!(rt.time_to_timespec(inst, 12_000_000_345), Ok((12, 345)));
    assert_eq!(rt.time_to_timespec(inst, 0), Err(xr::Result::ERROR_TIME_INVALID));
    assert_eq!(
        rt.timespec_to_time(inst, 1, 2_000_000_000),
        Err(xr::Result::ERROR_VALIDATION_FAILURE)
    );
    let other = rt.create_instance(&info(&[]), config()).unwrap();
    assert_eq!(rt.timespec_to_time(other, 1, 0), Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED));
}

#[test]
fn every_function_hello_xr_calls_is_implemented() {
    for f in [
        "xrEnumerateInstanceExtensionProperties",
        "xrEnumerateApiLayerProperties",
        "xrCreateInstance",
        "xrGetInstanceProperties",
        "xrGetSystem",
        "xrEnumerateViewConfigurations",
        "xrGetViewConfigurationProperties",
        "xrEnumerateViewConfigurationViews",
        "xrEnumerateEnvironmentBlendModes",
        "xrGetSystemProperties",
        "xrGetVulkanGraphicsRequirementsKHR",
        "xrGetVulkanInstanceExtensionsKHR",
        "xrGetVulkanGraphicsDeviceKHR",
        "xrGetVulkanDeviceExtensionsKHR",
        "xrGetVulkanGraphicsRequirements2KHR",
        "xrCreateVulkanInstanceKHR",
        "xrGetVulkanGraphicsDevice2KHR",
        "xrCreateVulkanDeviceKHR",
        "xrCreateSession",
        "xrEnumerateReferenceSpaces",
        "xrCreateReferenceSpace",
        "xrCreateActionSet",
        "xrStringToPath",
        "xrCreateAction",
        "xrSuggestInteractionProfileBindings",
        "xrCreateActionSpace",
        "xrAttachSessionActionSets",
        "xrEnumerateSwapchainFormats",
        "xrCreateSwapchain",
        "xrEnumerateSwapchainImages",
        "xrPollEvent",
        "xrBeginSession",
        "xrSyncActions",
        "xrGetActionStateFloat",
        "xrGetActionStatePose",
        "xrGetActionStateBoolean",
        "xrApplyHapticFeedback",
        "xrRequestExitSession",
        "xrWaitFrame",
        "xrBeginFrame",
        "xrLocateViews",
        "xrLocateSpace",
        "xrAcquireSwapchainImage",
        "xrWaitSwapchainImage",
        "xrReleaseSwapchainImage",
        "xrEndFrame",
        "xrEndSession",
        "xrEnumerateBoundSourcesForAction",
        "xrGetInputSourceLocalizedName",
        "xrDestroySpace",
        "xrDestroyActionSet",
        "xrDestroySwapchain",
        "xrDestroySession",
        "xrDestroyInstance",
        "xrConvertTimespecTimeToTimeKHR",
        "xrConvertTimeToTimespecTimeKHR",
        "xrPathToString",
        "xrGetCurrentInteractionProfile",
    ] {
        assert!(crate::implemented(f), "{f}");
    }
    assert!(!crate::implemented("xrLocateSpaces"));
    assert_eq!(crate::result_name(xr::Result::ERROR_HANDLE_INVALID), "XR_ERROR_HANDLE_INVALID");
    assert_eq!(crate::result_name(xr::Result::from_raw(-999_999)), "XR_UNKNOWN_FAILURE_-999999");
}
