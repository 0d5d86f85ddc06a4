//! The layer's entry points called directly on top of the in-process fake runtime (no loader):
//! negotiation, extension stripping, system properties, every validation error of the emulated
//! functions, joints from a snapshot written by a test `SnapshotWriter`, pass-through without a
//! hub, action injection, and a panic switching the instance to pass-through.
#![allow(unsafe_code)]

mod fake;

use std::path::Path;
use std::sync::Mutex;

use fake::harness::{self, App};
use fake::NativeTracker as Native;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use openxr_sys as sys;
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_engine::motion::Segment;
use xrfusion_engine::pipeline::{FusedJoint, JointId, JointSource, Skeleton};
use xrfusion_engine::skeleton::{HandJoint, Side};
use xrfusion_engine::time::Timestamp;
use xrfusion_ipc::{skeleton::write_skeleton, SnapshotData, SnapshotWriter};

const ALL_EXTS: [&str; 6] = [
    "XR_EXT_hand_tracking",
    "XR_EXT_hand_tracking_data_source",
    "XR_FB_body_tracking",
    "XR_META_body_tracking_full_body",
    "XR_HTC_body_tracking",
    "XR_BD_body_tracking",
];

/// Serialises the environment change around instance creation (the consumer reads
/// XRFUSION_HUB_DIR once, at creation).
static ENV: Mutex<()> = Mutex::new(());

fn private_dir() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    xrfusion_ipc::transport::ensure_private_dir(d.path()).unwrap();
    d
}

/// An app whose layer instance reads the hub at `dir` (an empty directory = no hub).
fn app_at(dir: &Path, exts: &[&str]) -> App {
    let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
    std::env::set_var(xrfusion_layer::hub::HUB_DIR_ENV, dir);
    App::new(exts)
}

fn joint(id: JointId, p: Vector3<f64>, tracked: bool) -> FusedJoint {
    FusedJoint {
        id,
        segment: match id {
            JointId::Body { segment } => segment,
            JointId::Hand { side, .. } => side.hand_segment(),
        },
        stage_from_joint: Isometry3::from_parts(
            Translation3::from(p),
            UnitQuaternion::from_euler_angles(0.1, p.x, 0.2),
        ),
        linear_velocity: Vector3::new(0.5, 0.0, 0.0),
        angular_velocity: Vector3::new(0.0, 1.0, 0.0),
        position_sigma: 0.01,
        rotation_sigma: 0.02,
        valid: true,
        tracked,
        source: JointSource::Fused,
        radius: 0.008,
    }
}

/// A full skeleton at `time`: every segment, both hands; the right hand untracked.
fn skeleton(time: i64) -> Skeleton {
    let mut joints: Vec<FusedJoint> = Segment::ALL
        .iter()
        .enumerate()
        .map(|(i, &segment)| {
            joint(JointId::Body { segment }, Vector3::new(0.01 * i as f64, 1.0, -0.5), true)
        })
        .collect();
    for side in Side::BOTH {
        for (i, j) in HandJoint::ALL.into_iter().enumerate() {
            let x = if side == Side::Left { -0.3 } else { 0.3 };
            joints.push(joint(
                JointId::Hand { side, joint: j },
                Vector3::new(x, 1.2 + 0.005 * i as f64, -0.4),
                side == Side::Left,
            ));
        }
    }
    Skeleton { time: Timestamp(time), joints }
}

/// A stand-in hub: a snapshot writer publishing `sk` in `dir`.
fn publish(dir: &Path, sk: &Skeleton) -> SnapshotWriter {
    let mut w = SnapshotWriter::create(&xrfusion_ipc::transport::snapshot_path(dir)).unwrap();
    let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
    write_skeleton(sk, &mut d);
    d.snapshot_time_ns = sk.time.nanos();
    w.publish(&d);
    w
}

fn now() -> sys::Time {
    sys::Time::from_nanos(xrfusion_ipc::host_now_ns())
}

fn locate_hand(
    app: &App,
    t: sys::HandTrackerEXT,
    base: sys::Space,
    time: sys::Time,
    joints: &mut [sys::HandJointLocationEXT],
    vel: Option<&mut sys::HandJointVelocitiesEXT>,
) -> (sys::Result, bool) {
    let f: pfn::LocateHandJointsEXT = app.f("xrLocateHandJointsEXT");
    let info = sys::HandJointsLocateInfoEXT {
        ty: sys::HandJointsLocateInfoEXT::TYPE,
        next: std::ptr::null(),
        base_space: base,
        time,
    };
    let mut l = harness::hand_locations(joints);
    if let Some(v) = vel {
        l.next = (v as *mut sys::HandJointVelocitiesEXT).cast();
    }
    // SAFETY: valid pointers for the call.
    let r = unsafe { f(t, &info, &mut l) };
    (r, l.is_active == sys::TRUE)
}

// ---- negotiation and instance creation -------------------------------------------------------

#[test]
fn negotiation_fills_the_request_and_rejects_every_bad_header() {
    let mut req = harness::request();
    assert_eq!(
        harness::negotiate(&harness::loader_info(), xrfusion_layer::LAYER_NAME, &mut req),
        sys::Result::SUCCESS
    );
    assert_eq!(req.layer_interface_version, 1);
    assert_eq!(req.layer_api_version.major(), 1);
    assert!(req.get_instance_proc_addr.is_some() && req.create_api_layer_instance.is_some());

    let bad = sys::Result::ERROR_INITIALIZATION_FAILED;
    let info = harness::loader_info();
    let mut cases: Vec<(
        &str,
        sys::loader::XrNegotiateLoaderInfo,
        sys::loader::XrNegotiateApiLayerRequest,
        &str,
    )> = Vec::new();
    let mut i = info;
    i.ty = sys::loader::LoaderInterfaceStructureType::API_LAYER_REQUEST;
    cases.push(("info type", i, harness::request(), xrfusion_layer::LAYER_NAME));
    let mut i = info;
    i.struct_version = 2;
    cases.push(("info version", i, harness::request(), xrfusion_layer::LAYER_NAME));
    let mut i = info;
    i.struct_size -= 8;
    cases.push(("info size", i, harness::request(), xrfusion_layer::LAYER_NAME));
    let mut i = info;
    i.min_interface_version = 2;
    i.max_interface_version = 3;
    cases.push(("interface range", i, harness::request(), xrfusion_layer::LAYER_NAME));
    let mut i = info;
    i.min_api_version = sys::Version::new(2, 0, 0);
    i.max_api_version = sys::Version::new(2, 1, 0);
    cases.push(("api range", i, harness::request(), xrfusion_layer::LAYER_NAME));
    let mut r = harness::request();
    r.ty = sys::loader::LoaderInterfaceStructureType::LOADER_INFO;
    cases.push(("request type", info, r, xrfusion_layer::LAYER_NAME));
    let mut r = harness::request();
    r.struct_size = 8;
    cases.push(("request size", info, r, xrfusion_layer::LAYER_NAME));
    cases.push(("layer name", info, harness::request(), "XR_APILAYER_OTHER_layer"));
    for (what, i, mut r, name) in cases {
        assert_eq!(harness::negotiate(&i, name, &mut r), bad, "{what}");
        assert!(r.get_instance_proc_addr.is_none(), "{what}: request must stay unfilled");
    }
    // NULL pointers.
    let mut r = harness::request();
    // SAFETY: the layer must reject NULLs without touching them.
    let res = unsafe {
        xrfusion_layer::abi::xrNegotiateLoaderApiLayerInterface(
            std::ptr::null(),
            c"x".as_ptr(),
            &mut r,
        )
    };
    assert_eq!(res, bad);
    // SAFETY: as above.
    let res = unsafe {
        xrfusion_layer::abi::xrNegotiateLoaderApiLayerInterface(&info, std::ptr::null(), &mut r)
    };
    assert_eq!(res, bad);
}

#[test]
fn create_rejects_a_bad_layer_create_info() {
    let l = harness::layer();
    let mut ni = harness::next_info("XR_APILAYER_SOMEONE_else");
    let li = harness::layer_create_info(&mut ni);
    assert_eq!(harness::create_with(&l, &[], &li).0, sys::Result::ERROR_INITIALIZATION_FAILED);
    let mut ni = harness::next_info(xrfusion_layer::LAYER_NAME);
    let mut li = harness::layer_create_info(&mut ni);
    li.ty = sys::loader::LoaderInterfaceStructureType::API_LAYER_NEXT_INFO;
    assert_eq!(harness::create_with(&l, &[], &li).0, sys::Result::ERROR_INITIALIZATION_FAILED);
    let mut li = harness::layer_create_info(&mut ni);
    li.next_info = std::ptr::null_mut();
    assert_eq!(harness::create_with(&l, &[], &li).0, sys::Result::ERROR_INITIALIZATION_FAILED);
}

#[test]
fn emulated_extensions_are_stripped_and_timespec_added() {
    let dir = private_dir();
    let mut exts = vec!["XR_MND_headless"];
    exts.extend(ALL_EXTS);
    let app = app_at(dir.path(), &exts);
    assert_eq!(
        fake::enabled_extensions(app.instance),
        ["XR_MND_headless", "XR_KHR_convert_timespec_time"]
    );
    app.destroy();
}

#[test]
fn a_runtime_without_timespec_gets_only_the_apps_extensions() {
    let dir = private_dir();
    fake::set_runtime_extensions(&["XR_MND_headless"]);
    let app = app_at(dir.path(), &["XR_MND_headless", "XR_FB_body_tracking"]);
    fake::set_runtime_extensions(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]);
    assert_eq!(fake::enabled_extensions(app.instance), ["XR_MND_headless"]);
    app.destroy();
}

#[test]
fn native_hand_tracking_passes_through_to_the_runtime() {
    let dir = private_dir();
    fake::set_runtime_extensions(&["XR_EXT_hand_tracking", "XR_KHR_convert_timespec_time"]);
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking", "XR_FB_body_tracking"]);
    fake::set_runtime_extensions(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]);
    assert_eq!(
        fake::enabled_extensions(app.instance),
        ["XR_EXT_hand_tracking", "XR_KHR_convert_timespec_time"]
    );
    let (r, t) = app.hand_tracker(sys::HandEXT::LEFT);
    assert_eq!(r, sys::Result::SUCCESS);
    assert!(fake::is_native_tracker(t.into_raw(), Native::Hand), "the runtime's own, not ours");
    app.destroy();
}

#[test]
fn emulated_functions_are_unsupported_unless_enabled_and_the_rest_is_forwarded() {
    let dir = private_dir();
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking"]);
    for name in [
        "xrCreateBodyTrackerFB",
        "xrLocateBodyJointsHTC",
        "xrCreateBodyTrackerBD",
        "xrGetBodySkeletonFB",
    ] {
        let (r, f) = harness::get::<pfn::VoidFunction>(&app.layer, app.instance, name);
        assert_eq!(r, sys::Result::ERROR_FUNCTION_UNSUPPORTED, "{name}");
        assert!(f.is_none(), "{name}");
    }
    let (r, f) =
        harness::get::<pfn::VoidFunction>(&app.layer, app.instance, "xrLocateHandJointsEXT");
    assert!(r == sys::Result::SUCCESS && f.is_some());
    // Untouched: the layer hands out the runtime's own pointers for what it does not need.
    for name in ["xrLocateSpace", "xrLocateViews", "xrCreateReferenceSpace", "xrStringToPath"] {
        let (_, ours) = harness::get::<pfn::VoidFunction>(&app.layer, app.instance, name);
        let mut theirs = None;
        let c = std::ffi::CString::new(name).unwrap();
        // SAFETY: valid pointers.
        unsafe { fake::gipa(app.instance, c.as_ptr(), &mut theirs) };
        assert_eq!(ours.map(|f| f as usize), theirs.map(|f| f as usize), "{name}");
    }
    // A bad instance.
    let (r, _) = harness::get::<pfn::VoidFunction>(
        &app.layer,
        sys::Instance::from_raw(0xdead),
        "xrLocateSpace",
    );
    assert_eq!(r, sys::Result::ERROR_HANDLE_INVALID);
    app.destroy();
}

#[test]
fn enumerate_extensions_lists_ours_and_merges_with_the_runtime() {
    let dir = private_dir();
    let app = app_at(dir.path(), &[]);
    let f: pfn::EnumerateInstanceExtensionProperties =
        app.f("xrEnumerateInstanceExtensionProperties");
    let list = |layer: Option<&std::ffi::CStr>| -> Vec<(String, u32)> {
        let lp = layer.map_or(std::ptr::null(), |c| c.as_ptr());
        let mut n = 0;
        // SAFETY: two-call idiom with valid pointers.
        assert_eq!(unsafe { f(lp, 0, &mut n, std::ptr::null_mut()) }, sys::Result::SUCCESS);
        let mut v = vec![
            sys::ExtensionProperties {
                ty: sys::ExtensionProperties::TYPE,
                next: std::ptr::null_mut(),
                extension_name: [0; sys::MAX_EXTENSION_NAME_SIZE],
                extension_version: 0
            };
            n as usize
        ];
        if n > 1 {
            let mut m = 0;
            // SAFETY: as above, capacity one short.
            let r = unsafe { f(lp, n - 1, &mut m, v.as_mut_ptr()) };
            assert_eq!(r, sys::Result::ERROR_SIZE_INSUFFICIENT);
        }
        // SAFETY: as above.
        assert_eq!(unsafe { f(lp, n, &mut n, v.as_mut_ptr()) }, sys::Result::SUCCESS);
        v.iter()
            .map(|p| {
                // SAFETY: NUL-terminated by the layer.
                let s = unsafe { std::ffi::CStr::from_ptr(p.extension_name.as_ptr()) };
                (s.to_string_lossy().into_owned(), p.extension_version)
            })
            .collect()
    };
    let name = std::ffi::CString::new(xrfusion_layer::LAYER_NAME).unwrap();
    let ours = list(Some(&name));
    assert_eq!(ours.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), ALL_EXTS);
    assert_eq!(ours[0].1, 4, "XR_EXT_hand_tracking spec version 4");
    let merged = list(None);
    for e in ALL_EXTS.iter().chain(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]) {
        assert_eq!(merged.iter().filter(|(n, _)| n == e).count(), 1, "{e} exactly once");
    }
    // SAFETY: NULL count is rejected without a write.
    let r = unsafe { f(std::ptr::null(), 0, std::ptr::null_mut(), std::ptr::null_mut()) };
    assert_eq!(r, sys::Result::ERROR_VALIDATION_FAILURE);
    app.destroy();
}

#[test]
fn system_properties_structs_are_hidden_from_the_runtime_and_answered() {
    let dir = private_dir();
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking", "XR_FB_body_tracking"]);
    let f: pfn::GetSystemProperties = app.f("xrGetSystemProperties");
    let mut htc = sys::SystemBodyTrackingPropertiesHTC {
        ty: sys::SystemBodyTrackingPropertiesHTC::TYPE,
        next: std::ptr::null_mut(),
        supports_body_tracking: sys::TRUE,
    };
    let mut fb = sys::SystemBodyTrackingPropertiesFB {
        ty: sys::SystemBodyTrackingPropertiesFB::TYPE,
        next: (&mut htc as *mut sys::SystemBodyTrackingPropertiesHTC).cast(),
        supports_body_tracking: sys::FALSE,
    };
    let mut hand = sys::SystemHandTrackingPropertiesEXT {
        ty: sys::SystemHandTrackingPropertiesEXT::TYPE,
        next: (&mut fb as *mut sys::SystemBodyTrackingPropertiesFB).cast(),
        supports_hand_tracking: sys::FALSE,
    };
    // SAFETY: zeroed SystemProperties is a valid value (plain data).
    let mut props: sys::SystemProperties = unsafe { std::mem::zeroed() };
    props.ty = sys::SystemProperties::TYPE;
    props.next = (&mut hand as *mut sys::SystemHandTrackingPropertiesEXT).cast();
    // SAFETY: valid chain.
    let r = unsafe { f(app.instance, sys::SystemId::from_raw(1), &mut props) };
    assert_eq!(r, sys::Result::SUCCESS, "the fake fails if our structs reach it");
    assert_eq!(hand.supports_hand_tracking, sys::TRUE);
    assert_eq!(fb.supports_body_tracking, sys::TRUE);
    assert_eq!(htc.supports_body_tracking, sys::FALSE, "HTC not enabled");
    // The chain is restored in its original order.
    assert_eq!(props.next, (&mut hand as *mut sys::SystemHandTrackingPropertiesEXT).cast());
    assert_eq!(hand.next, (&mut fb as *mut sys::SystemBodyTrackingPropertiesFB).cast());
    assert_eq!(fb.next, (&mut htc as *mut sys::SystemBodyTrackingPropertiesHTC).cast());
    assert!(htc.next.is_null());
    app.destroy();
}

// ---- validation of the emulated functions ----------------------------------------------------

const VALIDATION: sys::Result = sys::Result::ERROR_VALIDATION_FAILURE;
const HANDLE: sys::Result = sys::Result::ERROR_HANDLE_INVALID;

#[test]
fn hand_tracking_validation_errors() {
    let dir = private_dir();
    let app = app_at(dir.path(), &ALL_EXTS);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let create: pfn::CreateHandTrackerEXT = app.f("xrCreateHandTrackerEXT");
    let destroy: pfn::DestroyHandTrackerEXT = app.f("xrDestroyHandTrackerEXT");
    let locate: pfn::LocateHandJointsEXT = app.f("xrLocateHandJointsEXT");
    let good = sys::HandTrackerCreateInfoEXT {
        ty: sys::HandTrackerCreateInfoEXT::TYPE,
        next: std::ptr::null(),
        hand: sys::HandEXT::LEFT,
        hand_joint_set: sys::HandJointSetEXT::DEFAULT,
    };
    let try_create = |session: sys::Session, info: Option<&sys::HandTrackerCreateInfoEXT>| {
        let mut t = sys::HandTrackerEXT::NULL;
        let p = info.map_or(std::ptr::null(), |i| i as *const _);
        // SAFETY: valid or NULL pointers (the layer must reject NULL).
        (unsafe { create(session, p, &mut t) }, t)
    };
    assert_eq!(try_create(app.session, None).0, VALIDATION, "NULL create info");
    let mut i = good;
    i.ty = sys::StructureType::BODY_TRACKER_CREATE_INFO_FB;
    assert_eq!(try_create(app.session, Some(&i)).0, VALIDATION, "wrong struct type");
    let mut i = good;
    i.hand = sys::HandEXT::from_raw(3);
    assert_eq!(try_create(app.session, Some(&i)).0, VALIDATION, "bad hand");
    let mut i = good;
    i.hand_joint_set = sys::HandJointSetEXT::from_raw(1);
    assert_eq!(try_create(app.session, Some(&i)).0, VALIDATION, "bad joint set");
    assert_eq!(try_create(sys::Session::from_raw(0xbad), Some(&good)).0, HANDLE, "bad session");
    // SAFETY: NULL out pointer must be rejected.
    assert_eq!(unsafe { create(app.session, &good, std::ptr::null_mut()) }, VALIDATION);
    // Data source info: zero count or unknown source.
    let mut none = [sys::HandTrackingDataSourceEXT::UNOBSTRUCTED];
    let _ = &mut none;
    let mut ds = sys::HandTrackingDataSourceInfoEXT {
        ty: sys::HandTrackingDataSourceInfoEXT::TYPE,
        next: std::ptr::null(),
        requested_data_source_count: 0,
        requested_data_sources: none.as_mut_ptr(),
    };
    let mut i = good;
    i.next = (&ds as *const sys::HandTrackingDataSourceInfoEXT).cast();
    assert_eq!(try_create(app.session, Some(&i)).0, VALIDATION, "zero data sources");
    let mut unknown = [sys::HandTrackingDataSourceEXT::from_raw(7)];
    ds.requested_data_sources = unknown.as_mut_ptr();
    ds.requested_data_source_count = 1;
    let mut i = good;
    i.next = (&ds as *const sys::HandTrackingDataSourceInfoEXT).cast();
    assert_eq!(try_create(app.session, Some(&i)).0, VALIDATION, "unknown data source");

    let (r, t) = try_create(app.session, Some(&good));
    assert_eq!(r, sys::Result::SUCCESS);
    assert_ne!(t, sys::HandTrackerEXT::NULL);

    let mut joints = harness::empty_hand_joints();
    let info = sys::HandJointsLocateInfoEXT {
        ty: sys::HandJointsLocateInfoEXT::TYPE,
        next: std::ptr::null(),
        base_space: stage,
        time: now(),
    };
    let call = |t: sys::HandTrackerEXT,
                info: Option<&sys::HandJointsLocateInfoEXT>,
                l: Option<&mut sys::HandJointLocationsEXT>| {
        let ip = info.map_or(std::ptr::null(), |i| i as *const _);
        let lp = l.map_or(std::ptr::null_mut(), |l| l as *mut _);
        // SAFETY: valid or NULL pointers.
        unsafe { locate(t, ip, lp) }
    };
    let mut l = harness::hand_locations(&mut joints);
    assert_eq!(call(t, Some(&info), Some(&mut l)), sys::Result::SUCCESS);
    assert_eq!(call(t, None, Some(&mut l)), VALIDATION, "NULL locate info");
    assert_eq!(call(t, Some(&info), None), VALIDATION, "NULL locations");
    let mut bad_info = info;
    bad_info.ty = sys::StructureType::BODY_JOINTS_LOCATE_INFO_FB;
    assert_eq!(call(t, Some(&bad_info), Some(&mut l)), VALIDATION, "wrong locate info type");
    let mut l2 = harness::hand_locations(&mut joints);
    l2.ty = sys::StructureType::BODY_JOINT_LOCATIONS_FB;
    assert_eq!(call(t, Some(&info), Some(&mut l2)), VALIDATION, "wrong locations type");
    let mut l2 = harness::hand_locations(&mut joints);
    l2.joint_count = 25;
    assert_eq!(call(t, Some(&info), Some(&mut l2)), VALIDATION, "25 joints");
    let mut l2 = harness::hand_locations(&mut joints);
    l2.joint_count = 27;
    assert_eq!(call(t, Some(&info), Some(&mut l2)), VALIDATION, "27 joints");
    let mut l2 = harness::hand_locations(&mut joints);
    l2.joint_locations = std::ptr::null_mut();
    assert_eq!(call(t, Some(&info), Some(&mut l2)), VALIDATION, "NULL joint array");
    let mut vels = harness::hand_velocities(sys::SpaceVelocityFlags::EMPTY);
    let mut v = harness::velocities_of(&mut vels, 20);
    let (r, _) = locate_hand(&app, t, stage, now(), &mut joints, Some(&mut v));
    assert_eq!(r, VALIDATION, "20 velocities");
    let mut ti = info;
    ti.time = sys::Time::from_nanos(0);
    let mut l = harness::hand_locations(&mut joints);
    assert_eq!(call(t, Some(&ti), Some(&mut l)), sys::Result::ERROR_TIME_INVALID, "time 0");
    let mut bi = info;
    bi.base_space = sys::Space::from_raw(0xbad);
    assert_eq!(call(t, Some(&bi), Some(&mut l)), HANDLE, "bad base space");
    assert_eq!(
        call(sys::HandTrackerEXT::from_raw(0x1234), Some(&info), Some(&mut l)),
        HANDLE,
        "bogus tracker"
    );

    // A body tracker's handle is not a hand tracker.
    let cfb: pfn::CreateBodyTrackerFB = app.f("xrCreateBodyTrackerFB");
    let fbi = sys::BodyTrackerCreateInfoFB {
        ty: sys::BodyTrackerCreateInfoFB::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetFB::DEFAULT,
    };
    let mut fbt = sys::BodyTrackerFB::NULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { cfb(app.session, &fbi, &mut fbt) }, sys::Result::SUCCESS);
    assert_eq!(
        call(sys::HandTrackerEXT::from_raw(fbt.into_raw()), Some(&info), Some(&mut l)),
        HANDLE,
        "FB handle"
    );

    // Destroyed.
    // SAFETY: a tracker handle (valid, then destroyed).
    unsafe {
        assert_eq!(destroy(t), sys::Result::SUCCESS);
        assert_eq!(destroy(t), HANDLE, "double destroy");
    }
    assert_eq!(call(t, Some(&info), Some(&mut l)), HANDLE, "destroyed tracker");
    app.destroy();
}

/// Locate with the given count through one of the body APIs; returns the result.
fn body_calls(app: &App, stage: sys::Space) {
    let time = now();
    // FB: 70 joints for the default set, 84 for META's.
    let cfb: pfn::CreateBodyTrackerFB = app.f("xrCreateBodyTrackerFB");
    let lfb: pfn::LocateBodyJointsFB = app.f("xrLocateBodyJointsFB");
    let sfb: pfn::GetBodySkeletonFB = app.f("xrGetBodySkeletonFB");
    let dfb: pfn::DestroyBodyTrackerFB = app.f("xrDestroyBodyTrackerFB");
    for (set, n) in [
        (sys::BodyJointSetFB::DEFAULT, 70usize),
        (sys::BodyJointSetFB::from_raw(1_000_274_000), 84),
    ] {
        let ci = sys::BodyTrackerCreateInfoFB {
            ty: sys::BodyTrackerCreateInfoFB::TYPE,
            next: std::ptr::null(),
            body_joint_set: set,
        };
        let mut t = sys::BodyTrackerFB::NULL;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { cfb(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
        let li = sys::BodyJointsLocateInfoFB {
            ty: sys::BodyJointsLocateInfoFB::TYPE,
            next: std::ptr::null(),
            base_space: stage,
            time,
        };
        for count in [n - 1, n + 1, if n == 70 { 84 } else { 70 }] {
            let mut j = vec![
                sys::BodyJointLocationFB {
                    location_flags: sys::SpaceLocationFlags::EMPTY,
                    pose: xrfusion_layer::convert::IDENTITY
                };
                count
            ];
            let mut l = sys::BodyJointLocationsFB {
                ty: sys::BodyJointLocationsFB::TYPE,
                next: std::ptr::null_mut(),
                is_active: sys::FALSE,
                confidence: 0.0,
                joint_count: count as u32,
                joint_locations: j.as_mut_ptr(),
                skeleton_changed_count: 0,
                time: sys::Time::from_nanos(0),
            };
            // SAFETY: valid pointers.
            assert_eq!(unsafe { lfb(t, &li, &mut l) }, VALIDATION, "FB {n}: {count} joints");
        }
        let mut j = vec![
            sys::BodyJointLocationFB {
                location_flags: sys::SpaceLocationFlags::EMPTY,
                pose: xrfusion_layer::convert::IDENTITY
            };
            n
        ];
        let mut l = sys::BodyJointLocationsFB {
            ty: sys::BodyJointLocationsFB::TYPE,
            next: std::ptr::null_mut(),
            is_active: sys::FALSE,
            confidence: 0.0,
            joint_count: n as u32,
            joint_locations: std::ptr::null_mut(),
            skeleton_changed_count: 0,
            time: sys::Time::from_nanos(0),
        };
        // SAFETY: NULL array is rejected.
        assert_eq!(unsafe { lfb(t, &li, &mut l) }, VALIDATION, "FB NULL array");
        l.joint_locations = j.as_mut_ptr();
        l.ty = sys::StructureType::BODY_JOINT_LOCATIONS_HTC;
        // SAFETY: valid pointers, wrong type.
        assert_eq!(unsafe { lfb(t, &li, &mut l) }, VALIDATION, "FB wrong type");
        l.ty = sys::BodyJointLocationsFB::TYPE;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { lfb(t, &li, &mut l) }, sys::Result::SUCCESS);
        assert_eq!(l.time, time);
        let mut sj = vec![
            sys::BodySkeletonJointFB {
                joint: 0,
                parent_joint: 0,
                pose: xrfusion_layer::convert::IDENTITY
            };
            n
        ];
        let mut sk = sys::BodySkeletonFB {
            ty: sys::BodySkeletonFB::TYPE,
            next: std::ptr::null_mut(),
            joint_count: n as u32 - 1,
            joints: sj.as_mut_ptr(),
        };
        // SAFETY: valid pointers, wrong count.
        assert_eq!(unsafe { sfb(t, &mut sk) }, VALIDATION, "FB skeleton count");
        sk.joint_count = n as u32;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { sfb(t, &mut sk) }, sys::Result::SUCCESS);
        assert_eq!(sj[0].parent_joint, -1);
        assert_eq!(sj[1].parent_joint, 0, "hips under root");
        assert_eq!(sj[7].parent_joint, 6, "head under neck");
        assert_eq!(sj[n - 1].joint, n as i32 - 1);
        // SAFETY: valid, then destroyed handle.
        unsafe {
            assert_eq!(dfb(t), sys::Result::SUCCESS);
            assert_eq!(lfb(t, &li, &mut l), HANDLE, "destroyed FB tracker");
            assert_eq!(sfb(t, &mut sk), HANDLE);
        }
    }
    let bad = sys::BodyTrackerCreateInfoFB {
        ty: sys::BodyTrackerCreateInfoFB::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetFB::from_raw(5),
    };
    let mut t = sys::BodyTrackerFB::NULL;
    // SAFETY: valid pointers; a bad joint set.
    assert_eq!(unsafe { cfb(app.session, &bad, &mut t) }, VALIDATION);
    // SAFETY: NULL create info.
    assert_eq!(unsafe { cfb(app.session, std::ptr::null(), &mut t) }, VALIDATION);

    // HTC: 26 joints, FULL set only, skeleton generation checked.
    let chtc: pfn::CreateBodyTrackerHTC = app.f("xrCreateBodyTrackerHTC");
    let lhtc: pfn::LocateBodyJointsHTC = app.f("xrLocateBodyJointsHTC");
    let shtc: pfn::GetBodySkeletonHTC = app.f("xrGetBodySkeletonHTC");
    let mut ci = sys::BodyTrackerCreateInfoHTC {
        ty: sys::BodyTrackerCreateInfoHTC::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetHTC::from_raw(1),
    };
    let mut t = sys::BodyTrackerHTC::NULL;
    // SAFETY: valid pointers; bad set.
    assert_eq!(unsafe { chtc(app.session, &ci, &mut t) }, VALIDATION);
    ci.body_joint_set = sys::BodyJointSetHTC::FULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { chtc(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
    let li = sys::BodyJointsLocateInfoHTC {
        ty: sys::BodyJointsLocateInfoHTC::TYPE,
        next: std::ptr::null(),
        base_space: stage,
        time,
    };
    let mut j = vec![
        sys::BodyJointLocationHTC {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: xrfusion_layer::convert::IDENTITY
        };
        26
    ];
    let mut l = sys::BodyJointLocationsHTC {
        ty: sys::BodyJointLocationsHTC::TYPE,
        next: std::ptr::null_mut(),
        combined_location_flags: sys::SpaceLocationFlags::EMPTY,
        confidence_level: sys::BodyJointConfidenceHTC::HIGH,
        joint_location_count: 24,
        joint_locations: j.as_mut_ptr(),
        skeleton_generation_id: 0,
    };
    // SAFETY: valid pointers, wrong count.
    assert_eq!(unsafe { lhtc(t, &li, &mut l) }, VALIDATION, "HTC 24 joints");
    l.joint_location_count = 26;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { lhtc(t, &li, &mut l) }, sys::Result::SUCCESS);
    let mut sj = vec![sys::BodySkeletonJointHTC { pose: xrfusion_layer::convert::IDENTITY }; 26];
    let mut sk = sys::BodySkeletonHTC {
        ty: sys::BodySkeletonHTC::TYPE,
        next: std::ptr::null_mut(),
        joint_count: 26,
        joints: sj.as_mut_ptr(),
    };
    // SAFETY: valid pointers; an id never handed out.
    assert_eq!(unsafe { shtc(t, stage, l.skeleton_generation_id + 7, &mut sk) }, VALIDATION);
    // SAFETY: valid pointers.
    assert_eq!(unsafe { shtc(t, stage, l.skeleton_generation_id, &mut sk) }, sys::Result::SUCCESS);
    // An HTC handle is not an FB tracker.
    let mut fl = sys::BodyJointLocationsFB {
        ty: sys::BodyJointLocationsFB::TYPE,
        next: std::ptr::null_mut(),
        is_active: sys::FALSE,
        confidence: 0.0,
        joint_count: 70,
        joint_locations: std::ptr::null_mut(),
        skeleton_changed_count: 0,
        time: sys::Time::from_nanos(0),
    };
    let fli = sys::BodyJointsLocateInfoFB {
        ty: sys::BodyJointsLocateInfoFB::TYPE,
        next: std::ptr::null(),
        base_space: stage,
        time,
    };
    // SAFETY: a handle of the wrong type.
    assert_eq!(unsafe { lfb(sys::BodyTrackerFB::from_raw(t.into_raw()), &fli, &mut fl) }, HANDLE);

    // BD: 16 or 24 joints by set, no set 0.
    let cbd: pfn::CreateBodyTrackerBD = app.f("xrCreateBodyTrackerBD");
    let lbd: pfn::LocateBodyJointsBD = app.f("xrLocateBodyJointsBD");
    let mut t = sys::BodyTrackerBD::NULL;
    let mut ci = sys::BodyTrackerCreateInfoBD {
        ty: sys::BodyTrackerCreateInfoBD::TYPE,
        next: std::ptr::null(),
        joint_set: sys::BodyJointSetBD::from_raw(0),
    };
    // SAFETY: valid pointers; no set 0.
    assert_eq!(unsafe { cbd(app.session, &ci, &mut t) }, VALIDATION);
    for (set, n) in [
        (sys::BodyJointSetBD::BODY_WITHOUT_ARM, 16u32),
        (sys::BodyJointSetBD::FULL_BODY_JOINTS, 24),
    ] {
        ci.joint_set = set;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { cbd(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
        let li = sys::BodyJointsLocateInfoBD {
            ty: sys::BodyJointsLocateInfoBD::TYPE,
            next: std::ptr::null(),
            base_space: stage,
            time,
        };
        let mut j = vec![
            sys::BodyJointLocationBD {
                location_flags: sys::SpaceLocationFlags::EMPTY,
                pose: xrfusion_layer::convert::IDENTITY
            };
            24
        ];
        let other = if n == 16 { 24 } else { 16 };
        let mut l = sys::BodyJointLocationsBD {
            ty: sys::BodyJointLocationsBD::TYPE,
            next: std::ptr::null_mut(),
            all_joint_poses_tracked: sys::TRUE,
            joint_location_count: other,
            joint_locations: j.as_mut_ptr(),
        };
        // SAFETY: valid pointers, wrong count.
        assert_eq!(unsafe { lbd(t, &li, &mut l) }, VALIDATION, "BD {n}: {other} joints");
        l.joint_location_count = n;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { lbd(t, &li, &mut l) }, sys::Result::SUCCESS);
    }
}

#[test]
fn body_tracking_validation_errors() {
    let dir = private_dir();
    let app = app_at(dir.path(), &ALL_EXTS);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    body_calls(&app, stage);
    app.destroy();
}

#[test]
fn meta_joint_set_needs_the_meta_extension() {
    let dir = private_dir();
    let app = app_at(dir.path(), &["XR_FB_body_tracking"]);
    let cfb: pfn::CreateBodyTrackerFB = app.f("xrCreateBodyTrackerFB");
    let ci = sys::BodyTrackerCreateInfoFB {
        ty: sys::BodyTrackerCreateInfoFB::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetFB::from_raw(1_000_274_000),
    };
    let mut t = sys::BodyTrackerFB::NULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { cfb(app.session, &ci, &mut t) }, VALIDATION);
    app.destroy();
}

#[test]
fn destroying_the_session_destroys_its_trackers() {
    let dir = private_dir();
    let app = app_at(dir.path(), &ALL_EXTS);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let (_, t) = app.hand_tracker(sys::HandEXT::RIGHT);
    let ds: pfn::DestroySession = app.f("xrDestroySession");
    // SAFETY: the app's session.
    assert_eq!(unsafe { ds(app.session) }, sys::Result::SUCCESS);
    assert_eq!(fake::session_spaces(app.session), 0);
    let mut joints = harness::empty_hand_joints();
    assert_eq!(locate_hand(&app, t, stage, now(), &mut joints, None).0, HANDLE);
    let di: pfn::DestroyInstance = app.f("xrDestroyInstance");
    // SAFETY: the app's instance.
    assert_eq!(unsafe { di(app.instance) }, sys::Result::SUCCESS);
    assert!(!fake::instance_exists(app.instance));
}

// ---- joints from the hub ---------------------------------------------------------------------

fn assert_inactive(joints: &[sys::HandJointLocationEXT]) {
    for j in joints {
        assert_eq!(j.location_flags, sys::SpaceLocationFlags::EMPTY);
    }
}

#[test]
fn without_a_hub_joints_are_inactive() {
    let dir = private_dir();
    let app = app_at(dir.path(), &ALL_EXTS);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let (_, t) = app.hand_tracker(sys::HandEXT::LEFT);
    let mut joints = harness::empty_hand_joints();
    let mut vels = harness::hand_velocities(sys::SpaceVelocityFlags::LINEAR_VALID);
    let mut v = harness::velocities_of(&mut vels, 26);
    let (r, active) = locate_hand(&app, t, stage, now(), &mut joints, Some(&mut v));
    assert_eq!(r, sys::Result::SUCCESS);
    assert!(!active);
    assert_inactive(&joints);
    assert!(vels.iter().all(|v| v.velocity_flags == sys::SpaceVelocityFlags::EMPTY));
    app.destroy();
}

#[test]
fn joints_come_from_the_snapshot_predicted_and_in_the_base_space() {
    let dir = private_dir();
    let t0 = xrfusion_ipc::host_now_ns();
    let sk = skeleton(t0);
    let _hub = publish(dir.path(), &sk);
    let app = app_at(dir.path(), &ALL_EXTS);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let local = app.reference_space(sys::ReferenceSpaceType::LOCAL);
    let (_, left) = app.hand_tracker(sys::HandEXT::LEFT);
    let (_, right) = app.hand_tracker(sys::HandEXT::RIGHT);

    // Query 20 ms after the snapshot: positions move along the 0.5 m/s x velocity.
    let dt = 20_000_000;
    let time = sys::Time::from_nanos(t0 + dt);
    let mut joints = harness::empty_hand_joints();
    let mut vels = harness::hand_velocities(sys::SpaceVelocityFlags::EMPTY);
    let mut v = harness::velocities_of(&mut vels, 26);
    let (r, active) = locate_hand(&app, left, stage, time, &mut joints, Some(&mut v));
    assert_eq!(r, sys::Result::SUCCESS);
    assert!(active, "a fresh snapshot with a full skeleton");
    let all = sys::SpaceLocationFlags::ORIENTATION_VALID
        | sys::SpaceLocationFlags::POSITION_VALID
        | sys::SpaceLocationFlags::ORIENTATION_TRACKED
        | sys::SpaceLocationFlags::POSITION_TRACKED;
    let truth = |side: Side, j: HandJoint| {
        sk.joints
            .iter()
            .find(|f| f.id == JointId::Hand { side, joint: j })
            .unwrap()
            .stage_from_joint
            .translation
            .vector
            + Vector3::new(0.5, 0.0, 0.0) * dt as f64 * 1e-9
    };
    for (i, j) in HandJoint::ALL.into_iter().enumerate() {
        assert_eq!(joints[i].location_flags, all, "left joint {i} tracked");
        assert!((joints[i].radius - 0.008).abs() < 1e-6);
        let p = joints[i].pose.position;
        let want = truth(Side::Left, j);
        assert!(
            (Vector3::new(p.x as f64, p.y as f64, p.z as f64) - want).norm() < 1e-5,
            "joint {i}"
        );
        assert_eq!(
            vels[i].velocity_flags,
            sys::SpaceVelocityFlags::LINEAR_VALID | sys::SpaceVelocityFlags::ANGULAR_VALID
        );
        assert!((vels[i].linear_velocity.x - 0.5).abs() < 1e-6);
    }
    // The right hand is valid but untracked: VALID bits only.
    let (_, active) = locate_hand(&app, right, stage, time, &mut joints, None);
    assert!(active);
    let valid =
        sys::SpaceLocationFlags::ORIENTATION_VALID | sys::SpaceLocationFlags::POSITION_VALID;
    assert!(joints.iter().all(|j| j.location_flags == valid));

    // In LOCAL (the fake's LOCAL sits at local_pose() in STAGE): local_from_stage * p.
    let (_, active) = locate_hand(&app, left, local, time, &mut joints, Some(&mut v));
    assert!(active);
    let local_from_stage = fake::local_pose().inverse();
    let wrist = HandJoint::Wrist.index();
    let p = joints[wrist].pose.position;
    let want = local_from_stage * nalgebra::Point3::from(truth(Side::Left, HandJoint::Wrist));
    assert!((Vector3::new(p.x as f64, p.y as f64, p.z as f64) - want.coords).norm() < 1e-5);
    let lv = vels[wrist].linear_velocity;
    let want_v = local_from_stage.rotation * Vector3::new(0.5, 0.0, 0.0);
    assert!(
        (Vector3::new(lv.x as f64, lv.y as f64, lv.z as f64) - want_v).norm() < 1e-5,
        "velocity rotated"
    );

    // Every body set is active with every joint valid.
    let lfb: pfn::LocateBodyJointsFB = app.f("xrLocateBodyJointsFB");
    let cfb: pfn::CreateBodyTrackerFB = app.f("xrCreateBodyTrackerFB");
    for (set, n) in [
        (sys::BodyJointSetFB::DEFAULT, 70usize),
        (sys::BodyJointSetFB::from_raw(1_000_274_000), 84),
    ] {
        let ci = sys::BodyTrackerCreateInfoFB {
            ty: sys::BodyTrackerCreateInfoFB::TYPE,
            next: std::ptr::null(),
            body_joint_set: set,
        };
        let mut t = sys::BodyTrackerFB::NULL;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { cfb(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
        let li = sys::BodyJointsLocateInfoFB {
            ty: sys::BodyJointsLocateInfoFB::TYPE,
            next: std::ptr::null(),
            base_space: stage,
            time,
        };
        let mut j = vec![
            sys::BodyJointLocationFB {
                location_flags: sys::SpaceLocationFlags::EMPTY,
                pose: xrfusion_layer::convert::IDENTITY
            };
            n
        ];
        let mut l = sys::BodyJointLocationsFB {
            ty: sys::BodyJointLocationsFB::TYPE,
            next: std::ptr::null_mut(),
            is_active: sys::FALSE,
            confidence: 0.0,
            joint_count: n as u32,
            joint_locations: j.as_mut_ptr(),
            skeleton_changed_count: 0,
            time: sys::Time::from_nanos(0),
        };
        // SAFETY: valid pointers.
        assert_eq!(unsafe { lfb(t, &li, &mut l) }, sys::Result::SUCCESS);
        assert_eq!(l.is_active, sys::TRUE, "FB {n}");
        assert!(l.confidence > 0.5);
        assert!(j.iter().all(|j| j.location_flags.contains(valid)), "FB {n}: all valid");
    }
    let chtc: pfn::CreateBodyTrackerHTC = app.f("xrCreateBodyTrackerHTC");
    let lhtc: pfn::LocateBodyJointsHTC = app.f("xrLocateBodyJointsHTC");
    let ci = sys::BodyTrackerCreateInfoHTC {
        ty: sys::BodyTrackerCreateInfoHTC::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetHTC::FULL,
    };
    let mut t = sys::BodyTrackerHTC::NULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { chtc(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
    let li = sys::BodyJointsLocateInfoHTC {
        ty: sys::BodyJointsLocateInfoHTC::TYPE,
        next: std::ptr::null(),
        base_space: stage,
        time,
    };
    let mut j = vec![
        sys::BodyJointLocationHTC {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: xrfusion_layer::convert::IDENTITY
        };
        26
    ];
    let mut l = sys::BodyJointLocationsHTC {
        ty: sys::BodyJointLocationsHTC::TYPE,
        next: std::ptr::null_mut(),
        combined_location_flags: sys::SpaceLocationFlags::EMPTY,
        confidence_level: sys::BodyJointConfidenceHTC::NONE,
        joint_location_count: 26,
        joint_locations: j.as_mut_ptr(),
        skeleton_generation_id: 0,
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { lhtc(t, &li, &mut l) }, sys::Result::SUCCESS);
    assert!(l.combined_location_flags.contains(valid));
    assert_ne!(l.confidence_level, sys::BodyJointConfidenceHTC::NONE);
    let cbd: pfn::CreateBodyTrackerBD = app.f("xrCreateBodyTrackerBD");
    let lbd: pfn::LocateBodyJointsBD = app.f("xrLocateBodyJointsBD");
    let ci = sys::BodyTrackerCreateInfoBD {
        ty: sys::BodyTrackerCreateInfoBD::TYPE,
        next: std::ptr::null(),
        joint_set: sys::BodyJointSetBD::FULL_BODY_JOINTS,
    };
    let mut t = sys::BodyTrackerBD::NULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { cbd(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
    let li = sys::BodyJointsLocateInfoBD {
        ty: sys::BodyJointsLocateInfoBD::TYPE,
        next: std::ptr::null(),
        base_space: stage,
        time,
    };
    let mut j = vec![
        sys::BodyJointLocationBD {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: xrfusion_layer::convert::IDENTITY
        };
        24
    ];
    let mut l = sys::BodyJointLocationsBD {
        ty: sys::BodyJointLocationsBD::TYPE,
        next: std::ptr::null_mut(),
        all_joint_poses_tracked: sys::FALSE,
        joint_location_count: 24,
        joint_locations: j.as_mut_ptr(),
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { lbd(t, &li, &mut l) }, sys::Result::SUCCESS);
    assert!(j.iter().all(|j| j.location_flags.contains(valid)));
    // BD's RIGHT_HAND is the right palm, which this skeleton has untracked.
    assert_eq!(l.all_joint_poses_tracked, sys::FALSE);
    // The 16 joints without arms are all tracked body segments.
    let ci = sys::BodyTrackerCreateInfoBD {
        ty: sys::BodyTrackerCreateInfoBD::TYPE,
        next: std::ptr::null(),
        joint_set: sys::BodyJointSetBD::BODY_WITHOUT_ARM,
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { cbd(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
    l.joint_location_count = 16;
    // SAFETY: valid pointers (16 of the 24 entries used).
    assert_eq!(unsafe { lbd(t, &li, &mut l) }, sys::Result::SUCCESS);
    assert_eq!(l.all_joint_poses_tracked, sys::TRUE);
    assert!(j[..16].iter().all(|j| j.location_flags.into_raw() == 0xf));
    app.destroy();
}

#[test]
fn data_source_filter_and_state() {
    let dir = private_dir();
    let t0 = xrfusion_ipc::host_now_ns();
    let _hub = publish(dir.path(), &skeleton(t0));
    let app = app_at(dir.path(), &ALL_EXTS);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let create: pfn::CreateHandTrackerEXT = app.f("xrCreateHandTrackerEXT");
    let locate: pfn::LocateHandJointsEXT = app.f("xrLocateHandJointsEXT");
    for (src, want_active) in [
        (sys::HandTrackingDataSourceEXT::UNOBSTRUCTED, true),
        (sys::HandTrackingDataSourceEXT::CONTROLLER, false),
    ] {
        let mut sources = [src];
        let ds = sys::HandTrackingDataSourceInfoEXT {
            ty: sys::HandTrackingDataSourceInfoEXT::TYPE,
            next: std::ptr::null(),
            requested_data_source_count: 1,
            requested_data_sources: sources.as_mut_ptr(),
        };
        let info = sys::HandTrackerCreateInfoEXT {
            ty: sys::HandTrackerCreateInfoEXT::TYPE,
            next: (&ds as *const sys::HandTrackingDataSourceInfoEXT).cast(),
            hand: sys::HandEXT::LEFT,
            hand_joint_set: sys::HandJointSetEXT::DEFAULT,
        };
        let mut t = sys::HandTrackerEXT::NULL;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { create(app.session, &info, &mut t) }, sys::Result::SUCCESS);
        let mut state = sys::HandTrackingDataSourceStateEXT {
            ty: sys::HandTrackingDataSourceStateEXT::TYPE,
            next: std::ptr::null_mut(),
            is_active: sys::TRUE,
            data_source: sys::HandTrackingDataSourceEXT::from_raw(0),
        };
        let mut joints = harness::empty_hand_joints();
        let mut l = harness::hand_locations(&mut joints);
        l.next = (&mut state as *mut sys::HandTrackingDataSourceStateEXT).cast();
        let li = sys::HandJointsLocateInfoEXT {
            ty: sys::HandJointsLocateInfoEXT::TYPE,
            next: std::ptr::null(),
            base_space: stage,
            time: sys::Time::from_nanos(t0),
        };
        // SAFETY: valid pointers.
        assert_eq!(unsafe { locate(t, &li, &mut l) }, sys::Result::SUCCESS);
        assert_eq!(l.is_active == sys::TRUE, want_active, "{src:?}");
        assert_eq!(state.is_active == sys::TRUE, want_active);
        assert_eq!(
            state.data_source,
            sys::HandTrackingDataSourceEXT::UNOBSTRUCTED,
            "fused hands are unobstructed"
        );
    }
    app.destroy();
}

#[test]
fn joints_go_inactive_when_the_hub_dies_and_return_when_it_restarts() {
    let dir = private_dir();
    let hub = publish(dir.path(), &skeleton(xrfusion_ipc::host_now_ns()));
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let (_, t) = app.hand_tracker(sys::HandEXT::LEFT);
    let mut joints = harness::empty_hand_joints();
    assert!(locate_hand(&app, t, stage, now(), &mut joints, None).1);
    drop(hub); // a clean exit marks the file dead
    let (r, active) = locate_hand(&app, t, stage, now(), &mut joints, None);
    assert_eq!(r, sys::Result::SUCCESS);
    assert!(!active);
    assert_inactive(&joints);
    // A restarted hub: the reader reopens the path within its reopen period.
    let _hub2 = publish(dir.path(), &skeleton(xrfusion_ipc::host_now_ns()));
    let start = std::time::Instant::now();
    let mut back = false;
    while start.elapsed() < std::time::Duration::from_secs(3) && !back {
        std::thread::sleep(std::time::Duration::from_millis(20));
        back = locate_hand(&app, t, stage, now(), &mut joints, None).1;
    }
    assert!(back, "joints came back after the restart");
    app.destroy();
}

// ---- actions ---------------------------------------------------------------------------------

fn suggest(app: &App, profile: &str, bindings: &[(sys::Action, &str)]) -> sys::Result {
    let f: pfn::SuggestInteractionProfileBindings = app.f("xrSuggestInteractionProfileBindings");
    let b: Vec<sys::ActionSuggestedBinding> = bindings
        .iter()
        .map(|(a, p)| sys::ActionSuggestedBinding { action: *a, binding: app.path(p) })
        .collect();
    let s = sys::InteractionProfileSuggestedBinding {
        ty: sys::InteractionProfileSuggestedBinding::TYPE,
        next: std::ptr::null(),
        interaction_profile: app.path(profile),
        count_suggested_bindings: b.len() as u32,
        suggested_bindings: b.as_ptr(),
    };
    // SAFETY: valid pointers.
    unsafe { f(app.instance, &s) }
}

fn app_action_set(app: &App) -> (sys::ActionSet, sys::Action) {
    let cs: pfn::CreateActionSet = app.f("xrCreateActionSet");
    let ca: pfn::CreateAction = app.f("xrCreateAction");
    // SAFETY: zeroed create infos are plain data; the fake ignores their names.
    let (mut si, mut ai): (sys::ActionSetCreateInfo, sys::ActionCreateInfo) =
        unsafe { (std::mem::zeroed(), std::mem::zeroed()) };
    si.ty = sys::ActionSetCreateInfo::TYPE;
    ai.ty = sys::ActionCreateInfo::TYPE;
    ai.action_type = sys::ActionType::BOOLEAN_INPUT;
    let mut set = sys::ActionSet::NULL;
    let mut a = sys::Action::NULL;
    // SAFETY: valid pointers.
    unsafe {
        assert_eq!(cs(app.instance, &si, &mut set), sys::Result::SUCCESS);
        assert_eq!(ca(set, &ai, &mut a), sys::Result::SUCCESS);
    }
    (set, a)
}

fn attach(app: &App, sets: &[sys::ActionSet]) -> sys::Result {
    let f: pfn::AttachSessionActionSets = app.f("xrAttachSessionActionSets");
    let i = sys::SessionActionSetsAttachInfo {
        ty: sys::SessionActionSetsAttachInfo::TYPE,
        next: std::ptr::null(),
        count_action_sets: sets.len() as u32,
        action_sets: sets.as_ptr(),
    };
    // SAFETY: valid pointers.
    unsafe { f(app.session, &i) }
}

fn sync(app: &App, sets: &[sys::ActionSet]) -> sys::Result {
    let f: pfn::SyncActions = app.f("xrSyncActions");
    let a: Vec<sys::ActiveActionSet> = sets
        .iter()
        .map(|s| sys::ActiveActionSet { action_set: *s, subaction_path: sys::Path::NULL })
        .collect();
    let i = sys::ActionsSyncInfo {
        ty: sys::ActionsSyncInfo::TYPE,
        next: std::ptr::null(),
        count_active_action_sets: a.len() as u32,
        active_action_sets: a.as_ptr(),
    };
    // SAFETY: valid pointers.
    unsafe { f(app.session, &i) }
}

fn frame(app: &App) {
    let w: pfn::WaitFrame = app.f("xrWaitFrame");
    let b: pfn::BeginFrame = app.f("xrBeginFrame");
    // SAFETY: zeroed frame structs are plain data.
    let mut st: sys::FrameState = unsafe { std::mem::zeroed() };
    st.ty = sys::FrameState::TYPE;
    let wi = sys::FrameWaitInfo { ty: sys::FrameWaitInfo::TYPE, next: std::ptr::null() };
    let bi = sys::FrameBeginInfo { ty: sys::FrameBeginInfo::TYPE, next: std::ptr::null() };
    // SAFETY: valid pointers.
    unsafe {
        assert_eq!(w(app.session, &wi, &mut st), sys::Result::SUCCESS);
        assert_eq!(b(app.session, &bi), sys::Result::SUCCESS);
    }
}

#[test]
fn the_layers_action_set_rides_on_the_apps_suggest_attach_and_sync() {
    let dir = private_dir();
    let app = app_at(dir.path(), &[]);
    let (set, a) = app_action_set(&app);
    let touch = "/interaction_profiles/oculus/touch_controller";
    assert_eq!(suggest(&app, touch, &[(a, "/user/hand/left/input/x/click")]), sys::Result::SUCCESS);
    let gamepad = "/interaction_profiles/microsoft/xbox_controller";
    assert_eq!(suggest(&app, gamepad, &[(a, "/user/gamepad/input/a/click")]), sys::Result::SUCCESS);
    let ours = *fake::action_sets(app.instance)
        .iter()
        .find(|s| **s != set.into_raw())
        .expect("the layer's set");
    let sugg = fake::suggested(app.instance);
    let t = sugg.iter().find(|(p, _)| p == touch).unwrap();
    assert_eq!(t.1.len(), 3, "the app's binding plus our two grips");
    assert_eq!(t.1[0], (a.into_raw(), "/user/hand/left/input/x/click".to_string()));
    assert!(t.1[1..].iter().all(|(_, p)| p.ends_with("/input/grip/pose")));
    let g = sugg.iter().find(|(p, _)| p == gamepad).unwrap();
    assert_eq!(g.1.len(), 1, "a profile without grips is left alone");
    // A suggestion the runtime refuses is the app's own answer, not ours.
    assert_eq!(
        suggest(&app, touch, &[(a, "/user/hand/left/input/bogus")]),
        sys::Result::ERROR_PATH_UNSUPPORTED
    );

    assert_eq!(attach(&app, &[set]), sys::Result::SUCCESS);
    assert_eq!(fake::attached(app.session).unwrap(), [set.into_raw(), ours]);
    assert_eq!(
        attach(&app, &[set]),
        sys::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED,
        "the app's second attach fails as it would without us"
    );
    for _ in 0..3 {
        frame(&app);
        assert_eq!(sync(&app, &[set]), sys::Result::SUCCESS);
    }
    let syncs = fake::syncs(app.session);
    assert_eq!(syncs.len(), 3, "never a second sync");
    assert!(syncs.iter().all(|s| s == &[set.into_raw(), ours]));
    app.destroy();
}

#[test]
fn an_app_without_actions_gets_the_layers_set_attached_and_synced() {
    let dir = private_dir();
    let app = app_at(dir.path(), &[]);
    let wait = xrfusion_layer::abi::hooks::ATTACH_ALONE_AFTER_FRAMES;
    for _ in 0..wait {
        frame(&app);
    }
    assert!(fake::attached(app.session).is_none(), "a lazy app still gets to attach first");
    frame(&app);
    let ours = fake::action_sets(app.instance);
    assert_eq!(ours.len(), 1);
    assert_eq!(fake::attached(app.session).unwrap(), ours);
    frame(&app);
    frame(&app);
    let syncs = fake::syncs(app.session);
    assert_eq!(syncs.len(), 2, "one sync per xrWaitFrame after the attach");
    let _ = wait;
    assert!(syncs.iter().all(|s| s == &ours));
    assert!(
        !fake::suggested(app.instance).is_empty(),
        "grip bindings suggested for the known profiles"
    );
    app.destroy();
}

// ---- panics ----------------------------------------------------------------------------------

#[test]
fn a_panic_switches_the_instance_to_pass_through() {
    let dir = private_dir();
    let _hub = publish(dir.path(), &skeleton(xrfusion_ipc::host_now_ns()));
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let (set, _) = app_action_set(&app);
    assert_eq!(attach(&app, &[set]), sys::Result::SUCCESS);
    let (_, t) = app.hand_tracker(sys::HandEXT::LEFT);
    let mut joints = harness::empty_hand_joints();
    assert!(locate_hand(&app, t, stage, now(), &mut joints, None).1);
    assert_eq!(xrfusion_layer::testing::is_bypassed(app.instance), Some(false));

    assert!(xrfusion_layer::testing::arm_panic(app.instance, "xrLocateHandJointsEXT"));
    let (r, _) = locate_hand(&app, t, stage, now(), &mut joints, None);
    assert_eq!(r, sys::Result::ERROR_RUNTIME_FAILURE);
    assert_eq!(xrfusion_layer::testing::is_bypassed(app.instance), Some(true));
    // From now on: joints inactive, calls forwarded untouched.
    let (r, active) = locate_hand(&app, t, stage, now(), &mut joints, None);
    assert_eq!(r, sys::Result::SUCCESS);
    assert!(!active);
    assert_inactive(&joints);
    assert_eq!(sync(&app, &[set]), sys::Result::SUCCESS);
    assert_eq!(
        fake::syncs(app.session).last().unwrap(),
        &[set.into_raw()],
        "our set no longer appended"
    );
    app.destroy();
}

#[test]
fn a_panic_in_a_forwarding_hook_still_forwards_the_apps_call() {
    let dir = private_dir();
    let app = app_at(dir.path(), &[]);
    let (set, a) = app_action_set(&app);
    assert!(xrfusion_layer::testing::arm_panic(
        app.instance,
        "xrSuggestInteractionProfileBindings"
    ));
    let touch = "/interaction_profiles/oculus/touch_controller";
    assert_eq!(suggest(&app, touch, &[(a, "/user/hand/left/input/x/click")]), sys::Result::SUCCESS);
    let sugg = fake::suggested(app.instance);
    assert_eq!(sugg.len(), 1);
    assert_eq!(sugg[0].1.len(), 1, "the app's own bindings, untouched");
    assert_eq!(xrfusion_layer::testing::is_bypassed(app.instance), Some(true));
    assert_eq!(attach(&app, &[set]), sys::Result::SUCCESS);
    assert_eq!(fake::attached(app.session).unwrap(), [set.into_raw()]);
    app.destroy();
}

#[test]
fn query_times_are_converted_with_the_runtimes_timespec_functions() {
    // The fake's XrTime runs 5 s ahead of CLOCK_MONOTONIC: a layer that took XrTime for host
    // time would predict 5 s ahead (clamped to 100 ms) instead of 20 ms.
    let offset = 5_000_000_000;
    fake::set_time_offset(offset);
    let dir = private_dir();
    let t0 = xrfusion_ipc::host_now_ns();
    let sk = skeleton(t0);
    let _hub = publish(dir.path(), &sk);
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let (_, t) = app.hand_tracker(sys::HandEXT::LEFT);
    let mut joints = harness::empty_hand_joints();
    let dt = 20_000_000;
    let (r, active) =
        locate_hand(&app, t, stage, sys::Time::from_nanos(t0 + offset + dt), &mut joints, None);
    fake::set_time_offset(0);
    assert!(r == sys::Result::SUCCESS && active);
    let wrist = HandJoint::Wrist;
    let at = |dt: i64| {
        sk.joints
            .iter()
            .find(|f| f.id == JointId::Hand { side: Side::Left, joint: wrist })
            .unwrap()
            .stage_from_joint
            .translation
            .vector
            + Vector3::new(0.5, 0.0, 0.0) * dt as f64 * 1e-9
    };
    let p = joints[wrist.index()].pose.position;
    let got = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
    assert!(
        (got - at(dt)).norm() < 1e-5,
        "predicted to the converted time: {got:?} vs {:?}",
        at(dt)
    );
    app.destroy();
}

#[test]
fn joints_are_inactive_while_the_session_is_not_focused() {
    let dir = private_dir();
    let _hub = publish(dir.path(), &skeleton(xrfusion_ipc::host_now_ns()));
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let (_, t) = app.hand_tracker(sys::HandEXT::LEFT);
    let mut joints = harness::empty_hand_joints();
    assert!(locate_hand(&app, t, stage, now(), &mut joints, None).1, "focused");
    fake::queue_state(app.session, sys::SessionState::VISIBLE);
    app.poll_events();
    let (r, active) = locate_hand(&app, t, stage, now(), &mut joints, None);
    assert!(r == sys::Result::SUCCESS && !active, "visible, not focused");
    assert_inactive(&joints);
    fake::queue_state(app.session, sys::SessionState::FOCUSED);
    app.poll_events();
    assert!(locate_hand(&app, t, stage, now(), &mut joints, None).1, "focused again");
    app.destroy();
}

#[test]
fn a_panic_while_registering_a_session_leaves_the_session_working() {
    let dir = private_dir();
    let l = harness::layer();
    let (r, instance) = {
        let _g = ENV.lock().unwrap_or_else(|e| e.into_inner());
        std::env::set_var(xrfusion_layer::hub::HUB_DIR_ENV, dir.path());
        harness::create(&l, &[])
    };
    assert_eq!(r, sys::Result::SUCCESS);
    assert!(xrfusion_layer::testing::arm_panic(instance, "xrCreateSession"));
    let cs: pfn::CreateSession = harness::must(&l, instance, "xrCreateSession");
    let info = sys::SessionCreateInfo {
        ty: sys::SessionCreateInfo::TYPE,
        next: std::ptr::null(),
        create_flags: sys::SessionCreateFlags::EMPTY,
        system_id: sys::SystemId::from_raw(1),
    };
    let mut session = sys::Session::NULL;
    // SAFETY: valid pointers.
    assert_eq!(
        unsafe { cs(instance, &info, &mut session) },
        sys::Result::SUCCESS,
        "the runtime's session"
    );
    assert_eq!(xrfusion_layer::testing::is_bypassed(instance), Some(true));
    let app = App { layer: l, instance, session };
    let (set, _) = app_action_set(&app);
    assert_eq!(attach(&app, &[set]), sys::Result::SUCCESS);
    frame(&app);
    assert_eq!(sync(&app, &[set]), sys::Result::SUCCESS);
    assert_eq!(fake::syncs(app.session), [vec![set.into_raw()]]);
    app.destroy();
}

#[test]
fn joints_go_inactive_when_the_hub_hangs_without_a_clean_exit() {
    let dir = private_dir();
    let hub = publish(dir.path(), &skeleton(xrfusion_ipc::host_now_ns()));
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let (_, t) = app.hand_tracker(sys::HandEXT::LEFT);
    let mut joints = harness::empty_hand_joints();
    assert!(locate_hand(&app, t, stage, now(), &mut joints, None).1);
    // No more heartbeats (a hung or SIGKILLed hub never marks its file dead).
    std::thread::sleep(std::time::Duration::from_millis(
        xrfusion_ipc::layout::STALE_AFTER_MS as u64 + 100,
    ));
    let (r, active) = locate_hand(&app, t, stage, now(), &mut joints, None);
    assert!(r == sys::Result::SUCCESS && !active, "a stale snapshot is not used");
    assert_inactive(&joints);
    hub.heartbeat();
    assert!(locate_hand(&app, t, stage, now(), &mut joints, None).1, "alive again");
    drop(hub);
    app.destroy();
}

// ---- native hand tracking as a fusion source -------------------------------------------------

/// `sk` with its `side` hand's joints marked as coming from `source`.
fn with_hand_source(mut sk: Skeleton, side: Side, source: JointSource) -> Skeleton {
    for j in sk.joints.iter_mut() {
        if matches!(j.id, JointId::Hand { side: s, .. } if s == side) {
            j.source = source;
        }
    }
    sk
}

fn xyz(p: &sys::Posef) -> Vector3<f64> {
    Vector3::new(p.position.x as f64, p.position.y as f64, p.position.z as f64)
}

/// A runtime with its own XR_EXT_hand_tracking: every located hand is pushed to the hub in
/// STAGE (from a LOCAL query here, so the layer's conversion shows), and the app gets the hub's
/// fused hand (predicted, velocities filled) while that hand comes from the native data; with a
/// controller-modelled hub hand or a dead hub the runtime's answer is untouched (inactive when
/// the runtime's is and the hub has nothing), and a hub hand from native data answers even a
/// query the runtime just lost.
#[test]
fn native_hand_joints_feed_the_hub_and_the_app_gets_the_fused_hand() {
    let dir = private_dir();
    // A stand-in hub: the control socket (collecting hands) and the snapshot.
    let (hub_thread, rx, stop) = harness::stand_in_hub(dir.path());
    let t0 = xrfusion_ipc::host_now_ns();
    let hub =
        publish(dir.path(), &with_hand_source(skeleton(t0), Side::Left, JointSource::NativeHand));
    fake::set_runtime_extensions(&["XR_EXT_hand_tracking", "XR_KHR_convert_timespec_time"]);
    let app = app_at(dir.path(), &["XR_EXT_hand_tracking"]);
    fake::set_runtime_extensions(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let local = app.reference_space(sys::ReferenceSpaceType::LOCAL);
    let (r, t) = app.hand_tracker(sys::HandEXT::LEFT);
    assert_eq!(r, sys::Result::SUCCESS);
    assert!(fake::is_native_tracker(t.into_raw(), Native::Hand));
    let mut joints = harness::empty_hand_joints();

    // 1. The pushed hand: the runtime's joints in STAGE, at the query's host time.
    let start = std::time::Instant::now();
    let (pushed, query_ns) = loop {
        let q = now();
        assert_eq!(locate_hand(&app, t, local, q, &mut joints, None).0, sys::Result::SUCCESS);
        if let Ok(xrfusion_ipc::Message::HandJoints { hand }) =
            rx.recv_timeout(std::time::Duration::from_millis(10))
        {
            break (hand, q.as_nanos());
        }
        assert!(start.elapsed().as_secs() < 5, "no hand reached the hub");
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    hub_thread.join().unwrap();
    assert_eq!(pushed.side, xrfusion_ipc::HandSide::Left);
    assert!(pushed.time_ns <= query_ns && pushed.time_ns > t0, "the query's time");
    assert_eq!(pushed.joints.len(), 26);
    for (k, j) in pushed.joints.iter().enumerate() {
        let e = (Vector3::from(j.position) - fake::native_joint_in_world(k)).norm();
        assert!(e < 1e-5, "joint {k} in stage: {e}");
        assert_eq!(
            j.flags,
            xrfusion_ipc::layout::JOINT_VALID | xrfusion_ipc::layout::JOINT_TRACKED
        );
        assert!((j.radius - 0.01).abs() < 1e-6);
    }

    // 2. The hub's hand comes from the native data: the app gets it, predicted, with its
    // velocities (0.5 m/s along x), not the runtime's (1 m/s along y).
    let sk = skeleton(t0);
    let q = now();
    let mut vels = harness::hand_velocities(sys::SpaceVelocityFlags::EMPTY);
    let mut v = harness::velocities_of(&mut vels, 26);
    let (r, active) = locate_hand(&app, t, stage, q, &mut joints, Some(&mut v));
    assert!(r == sys::Result::SUCCESS && active);
    let dt = (q.as_nanos() - t0) as f64 * 1e-9;
    for (k, j) in joints.iter().enumerate() {
        let want =
            sk.hand(Side::Left, HandJoint::ALL[k]).unwrap().stage_from_joint.translation.vector
                + Vector3::new(0.5 * dt, 0.0, 0.0);
        assert!((xyz(&j.pose) - want).norm() < 1e-4, "fused joint {k}");
        assert!((vels[k].linear_velocity.x - 0.5).abs() < 1e-6 && vels[k].linear_velocity.y == 0.0);
    }

    // 3. A hub hand modelled from the controller: the runtime's answer, untouched.
    let hub = {
        drop(hub);
        publish(
            dir.path(),
            &with_hand_source(skeleton(now().as_nanos()), Side::Left, JointSource::Controller),
        )
    };
    let untouched = |app: &App, joints: &mut Vec<sys::HandJointLocationEXT>| {
        let start = std::time::Instant::now();
        loop {
            let (r, active) = locate_hand(app, t, stage, now(), joints, None);
            assert_eq!(r, sys::Result::SUCCESS);
            let native = joints
                .iter()
                .enumerate()
                .all(|(k, j)| (xyz(&j.pose) - fake::native_joint_in_world(k)).norm() < 1e-5);
            if native {
                return active;
            }
            // The reader picks the new file up within its reopen period.
            assert!(start.elapsed().as_secs() < 3, "still fused");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    };
    assert!(untouched(&app, &mut joints), "the runtime's active hand");
    // The runtime loses the hand and the hub has nothing from native data: inactive.
    fake::set_native_hand_active(false);
    let (_, active) = locate_hand(&app, t, stage, now(), &mut joints, None);
    assert!(!active);
    assert!(joints.iter().all(|j| j.location_flags == sys::SpaceLocationFlags::EMPTY));
    // ... but a fresh hub hand from native data (the runtime lost it only now) answers.
    drop(hub);
    let hub = publish(
        dir.path(),
        &with_hand_source(skeleton(now().as_nanos()), Side::Left, JointSource::NativeHand),
    );
    let start = std::time::Instant::now();
    while !locate_hand(&app, t, stage, now(), &mut joints, None).1 {
        assert!(start.elapsed().as_secs() < 3, "the hub's hand never answered");
        // Alive as a hub is: a single publish goes stale after 500 ms, which a loaded machine
        // can spend before the reader's next reopen.
        hub.heartbeat();
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    fake::set_native_hand_active(true);
    // 4. A dead hub: the runtime's answer, untouched.
    drop(hub);
    assert!(untouched(&app, &mut joints));
    app.destroy();
}

/// Locates the app's FB body `t` (70 joints) into `joints`: the result, `isActive` and the
/// confidence.
fn locate_fb(
    app: &App,
    t: sys::BodyTrackerFB,
    base: sys::Space,
    time: sys::Time,
    joints: &mut [sys::BodyJointLocationFB],
) -> (sys::Result, bool, f32) {
    let f: pfn::LocateBodyJointsFB = app.f("xrLocateBodyJointsFB");
    let info = sys::BodyJointsLocateInfoFB {
        ty: sys::BodyJointsLocateInfoFB::TYPE,
        next: std::ptr::null(),
        base_space: base,
        time,
    };
    let mut l = sys::BodyJointLocationsFB {
        ty: sys::BodyJointLocationsFB::TYPE,
        next: std::ptr::null_mut(),
        is_active: sys::FALSE,
        confidence: 0.0,
        joint_count: joints.len() as u32,
        joint_locations: joints.as_mut_ptr(),
        skeleton_changed_count: 0,
        time: sys::Time::from_nanos(0),
    };
    // SAFETY: valid pointers for this call.
    let r = unsafe { f(t, &info, &mut l) };
    (r, l.is_active == sys::TRUE, l.confidence)
}

/// A runtime with its own XR_FB_body_tracking: every located body is pushed to the hub in
/// STAGE (from a LOCAL query here, so the layer's conversion shows), its invalid joint without
/// flags and its inferred joint valid but not tracked; the app gets the hub's fused body
/// (predicted to the query's time) while the hub's body is measured, the runtime's confidence
/// kept; with a dead hub the runtime's answer is untouched.
#[test]
fn native_fb_body_joints_feed_the_hub_and_the_app_gets_the_fused_body() {
    use xrfusion_ipc::layout::{JOINT_TRACKED, JOINT_VALID};
    let dir = private_dir();
    let (hub_thread, rx, stop) = harness::stand_in_hub(dir.path());
    let t0 = xrfusion_ipc::host_now_ns();
    let hub = publish(dir.path(), &skeleton(t0));
    fake::set_runtime_extensions(&["XR_FB_body_tracking", "XR_KHR_convert_timespec_time"]);
    let app = app_at(dir.path(), &["XR_FB_body_tracking"]);
    fake::set_runtime_extensions(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let local = app.reference_space(sys::ReferenceSpaceType::LOCAL);
    let create: pfn::CreateBodyTrackerFB = app.f("xrCreateBodyTrackerFB");
    let ci = sys::BodyTrackerCreateInfoFB {
        ty: sys::BodyTrackerCreateInfoFB::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetFB::DEFAULT,
    };
    let mut t = sys::BodyTrackerFB::NULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { create(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
    assert!(fake::is_native_tracker(t.into_raw(), Native::Fb), "the runtime's own handle");
    let empty = sys::BodyJointLocationFB {
        location_flags: sys::SpaceLocationFlags::EMPTY,
        pose: xrfusion_layer::convert::IDENTITY,
    };
    let mut joints = vec![empty; 70];

    // 1. The pushed body: the runtime's joints in STAGE, at the query's host time.
    let start = std::time::Instant::now();
    let (pushed, query_ns) = loop {
        let q = now();
        assert_eq!(locate_fb(&app, t, local, q, &mut joints).0, sys::Result::SUCCESS);
        if let Ok(xrfusion_ipc::Message::BodyJoints { body }) =
            rx.recv_timeout(std::time::Duration::from_millis(10))
        {
            break (body, q.as_nanos());
        }
        assert!(start.elapsed().as_secs() < 5, "no body reached the hub");
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    hub_thread.join().unwrap();
    assert_eq!(pushed.set, xrfusion_ipc::BodyJointSet::FbBody);
    assert!(pushed.time_ns <= query_ns && pushed.time_ns > t0, "the query's time");
    assert_eq!(pushed.joints.len(), 70);
    assert!(xrfusion_ipc::skeleton::validate_native_body(&pushed).is_ok());
    for (k, j) in pushed.joints.iter().enumerate() {
        match k {
            fake::NATIVE_BODY_INVALID => {
                assert_eq!((j.flags, j.orientation), (0, [0.0, 0.0, 0.0, 1.0]));
                continue;
            }
            fake::NATIVE_BODY_INFERRED => assert_eq!(j.flags, JOINT_VALID),
            _ => assert_eq!(j.flags, JOINT_VALID | JOINT_TRACKED),
        }
        let e = (Vector3::from(j.position) - fake::native_body_joint_in_world(k)).norm();
        assert!(e < 1e-5, "joint {k} in stage: {e}");
    }

    // 2. The hub's body is measured (hips tracked): the app gets it, predicted (0.5 m/s along
    // x), with the runtime's confidence.
    let sk = skeleton(t0);
    let q = now();
    let (r, active, confidence) = locate_fb(&app, t, stage, q, &mut joints);
    assert!(r == sys::Result::SUCCESS && active);
    assert_eq!(confidence, 0.75);
    let dt = (q.as_nanos() - t0) as f64 * 1e-9;
    for (k, seg) in [(1, Segment::Hips), (7, Segment::Head), (11, Segment::LeftLowerArm)] {
        let want = sk.body(seg).unwrap().stage_from_joint.translation.vector
            + Vector3::new(0.5 * dt, 0.0, 0.0);
        assert!((xyz(&joints[k].pose) - want).norm() < 1e-4, "fused joint {k}");
    }

    // 3. A dead hub: the runtime's answer, untouched.
    let untouched = |app: &App, joints: &mut Vec<sys::BodyJointLocationFB>| {
        let start = std::time::Instant::now();
        loop {
            let (r, active, _) = locate_fb(app, t, stage, now(), joints);
            assert!(r == sys::Result::SUCCESS && active);
            let native = joints.iter().enumerate().all(|(k, j)| {
                k == fake::NATIVE_BODY_INVALID
                    || (xyz(&j.pose) - fake::native_body_joint_in_world(k)).norm() < 1e-5
            });
            if native {
                assert_eq!(joints[fake::NATIVE_BODY_INVALID].location_flags.into_raw(), 0);
                return;
            }
            // The reader picks the new file up within its reopen period.
            assert!(start.elapsed().as_secs() < 3, "still fused");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    };
    // A dead hub: the runtime's answer.
    drop(hub);
    untouched(&app, &mut joints);
    let destroy: pfn::DestroyBodyTrackerFB = app.f("xrDestroyBodyTrackerFB");
    // SAFETY: the runtime's handle, destroyed once.
    assert_eq!(unsafe { destroy(t) }, sys::Result::SUCCESS);
    app.destroy();
}

/// Locates the app's HTC body `t` (26 joints) into `joints`: the result, the combined flags,
/// the confidence and the skeleton generation.
fn locate_htc(
    app: &App,
    t: sys::BodyTrackerHTC,
    base: sys::Space,
    time: sys::Time,
    joints: &mut [sys::BodyJointLocationHTC],
) -> (sys::Result, sys::SpaceLocationFlags, sys::BodyJointConfidenceHTC, u32) {
    let f: pfn::LocateBodyJointsHTC = app.f("xrLocateBodyJointsHTC");
    let info = sys::BodyJointsLocateInfoHTC {
        ty: sys::BodyJointsLocateInfoHTC::TYPE,
        next: std::ptr::null(),
        base_space: base,
        time,
    };
    let mut l = sys::BodyJointLocationsHTC {
        ty: sys::BodyJointLocationsHTC::TYPE,
        next: std::ptr::null_mut(),
        combined_location_flags: sys::SpaceLocationFlags::EMPTY,
        confidence_level: sys::BodyJointConfidenceHTC::NONE,
        joint_location_count: joints.len() as u32,
        joint_locations: joints.as_mut_ptr(),
        skeleton_generation_id: 77,
    };
    // SAFETY: valid pointers for this call.
    let r = unsafe { f(t, &info, &mut l) };
    (r, l.combined_location_flags, l.confidence_level, l.skeleton_generation_id)
}

/// Locates the app's BD body `t` (16 or 24 joints) into `joints`: the result and
/// `allJointPosesTracked`.
fn locate_bd(
    app: &App,
    t: sys::BodyTrackerBD,
    base: sys::Space,
    time: sys::Time,
    joints: &mut [sys::BodyJointLocationBD],
) -> (sys::Result, bool) {
    let f: pfn::LocateBodyJointsBD = app.f("xrLocateBodyJointsBD");
    let info = sys::BodyJointsLocateInfoBD {
        ty: sys::BodyJointsLocateInfoBD::TYPE,
        next: std::ptr::null(),
        base_space: base,
        time,
    };
    let mut l = sys::BodyJointLocationsBD {
        ty: sys::BodyJointLocationsBD::TYPE,
        next: std::ptr::null_mut(),
        all_joint_poses_tracked: sys::TRUE,
        joint_location_count: joints.len() as u32,
        joint_locations: joints.as_mut_ptr(),
    };
    // SAFETY: valid pointers for this call.
    let r = unsafe { f(t, &info, &mut l) };
    (r, l.all_joint_poses_tracked == sys::TRUE)
}

/// A runtime with its own XR_HTC_body_tracking and XR_BD_body_tracking (24 joints): the app's
/// trackers are the runtime's and every located body is pushed to the hub in STAGE with its
/// set, the invalid joint without flags and the inferred one not tracked. Without a snapshot
/// the app gets the runtime's answer untouched; while the hub's body is measured, the fused
/// one (predicted to the query's time) with the spec's flags for it: HTC's combined flags and
/// confidence, BD's allJointPosesTracked, HTC's skeleton generation still the runtime's; with
/// the hub gone, the runtime's answer again.
#[test]
fn native_htc_and_bd_bodies_feed_the_hub_and_the_app_gets_the_fused_body() {
    use xrfusion_ipc::layout::{JOINT_TRACKED, JOINT_VALID};
    use xrfusion_ipc::BodyJointSet;
    let dir = private_dir();
    let (hub_thread, rx, stop) = harness::stand_in_hub(dir.path());
    let exts = ["XR_HTC_body_tracking", "XR_BD_body_tracking", "XR_KHR_convert_timespec_time"];
    fake::set_runtime_extensions(&exts);
    let app = app_at(dir.path(), &["XR_HTC_body_tracking", "XR_BD_body_tracking"]);
    fake::set_runtime_extensions(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]);
    let local = app.reference_space(sys::ReferenceSpaceType::LOCAL);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let chtc: pfn::CreateBodyTrackerHTC = app.f("xrCreateBodyTrackerHTC");
    let cbd: pfn::CreateBodyTrackerBD = app.f("xrCreateBodyTrackerBD");
    let mut th = sys::BodyTrackerHTC::NULL;
    let ci = sys::BodyTrackerCreateInfoHTC {
        ty: sys::BodyTrackerCreateInfoHTC::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetHTC::FULL,
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { chtc(app.session, &ci, &mut th) }, sys::Result::SUCCESS);
    assert!(fake::is_native_tracker(th.into_raw(), Native::Htc), "the runtime's own handle");
    let mut tb = sys::BodyTrackerBD::NULL;
    let ci = sys::BodyTrackerCreateInfoBD {
        ty: sys::BodyTrackerCreateInfoBD::TYPE,
        next: std::ptr::null(),
        joint_set: sys::BodyJointSetBD::FULL_BODY_JOINTS,
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { cbd(app.session, &ci, &mut tb) }, sys::Result::SUCCESS);
    assert!(fake::is_native_tracker(tb.into_raw(), Native::Bd(24)), "the runtime's own handle");
    let id = xrfusion_layer::convert::IDENTITY;
    let flags = sys::SpaceLocationFlags::EMPTY;
    let mut hj = vec![sys::BodyJointLocationHTC { location_flags: flags, pose: id }; 26];
    let mut bj = vec![sys::BodyJointLocationBD { location_flags: flags, pose: id }; 24];
    let all_bits = sys::SpaceLocationFlags::from_raw(0b1111);

    // 1. No snapshot: the runtime's answers, and the pushed bodies.
    let (mut htc, mut bd) = (None, None);
    let start = std::time::Instant::now();
    while htc.is_none() || bd.is_none() {
        let time = now();
        let (r, combined, confidence, generation) = locate_htc(&app, th, local, time, &mut hj);
        assert_eq!(r, sys::Result::SUCCESS);
        assert_eq!((combined, confidence), (all_bits, sys::BodyJointConfidenceHTC::HIGH));
        assert_eq!(generation, 77, "the fake leaves it");
        assert_eq!(locate_bd(&app, tb, local, time, &mut bj), (sys::Result::SUCCESS, false));
        while let Ok(m) = rx.recv_timeout(std::time::Duration::from_millis(10)) {
            if let xrfusion_ipc::Message::BodyJoints { body } = m {
                match body.set {
                    BodyJointSet::HtcBody => htc = Some(body),
                    BodyJointSet::BdBody => bd = Some(body),
                    _ => panic!("{body:?}"),
                }
            }
        }
        assert!(start.elapsed().as_secs() < 5, "no HTC and BD bodies reached the hub");
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    hub_thread.join().unwrap();
    for (body, n) in [(htc.unwrap(), 26), (bd.unwrap(), 24)] {
        assert_eq!(body.joints.len(), n);
        assert!(xrfusion_ipc::skeleton::validate_native_body(&body).is_ok());
        for (k, j) in body.joints.iter().enumerate() {
            match k {
                fake::NATIVE_BODY_INVALID => {
                    assert_eq!(j.flags, 0);
                    continue;
                }
                fake::NATIVE_BODY_INFERRED => assert_eq!(j.flags, JOINT_VALID),
                _ => assert_eq!(j.flags, JOINT_VALID | JOINT_TRACKED),
            }
            let e = (Vector3::from(j.position) - fake::native_body_joint_in_world(k)).norm();
            assert!(e < 1e-5, "{:?} joint {k} in stage: {e}", body.set);
        }
    }

    // 2. A measured body on the hub: the app's answers are the fused ones.
    let mut hub = publish(dir.path(), &skeleton(xrfusion_ipc::host_now_ns()));
    let native_first =
        |p: &sys::Posef| (xyz(p) - fake::native_body_joint_in_world(0)).norm() < 1e-5;
    let start = std::time::Instant::now();
    loop {
        let q = now();
        locate_htc(&app, th, stage, q, &mut hj);
        locate_bd(&app, tb, stage, q, &mut bj);
        if !native_first(&hj[0].pose) && !native_first(&bj[0].pose) {
            break;
        }
        // The reader picks the new file up within its reopen period.
        assert!(start.elapsed().as_secs() < 3, "never fused");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // A fresh snapshot, so the query is within the prediction horizon.
    let t0 = xrfusion_ipc::host_now_ns();
    let sk = skeleton(t0);
    let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
    write_skeleton(&sk, &mut d);
    d.snapshot_time_ns = t0;
    hub.publish(&d);
    let q = now();
    let (r, combined, confidence, generation) = locate_htc(&app, th, stage, q, &mut hj);
    assert_eq!(r, sys::Result::SUCCESS);
    // Every fused body joint is tracked (the skeleton's untracked right hand has no HTC joint):
    // all four bits everywhere, high confidence, the runtime's invalid and inferred joints
    // included.
    assert_eq!((combined, confidence), (all_bits, sys::BodyJointConfidenceHTC::HIGH));
    assert_eq!(generation, 77, "the runtime's skeleton generation stays");
    assert!(hj.iter().all(|j| j.location_flags == all_bits));
    // BD's 23 RIGHT_HAND is the (untracked) right palm: valid only, so not all tracked.
    assert_eq!(locate_bd(&app, tb, stage, q, &mut bj), (sys::Result::SUCCESS, false));
    assert_eq!(bj[23].location_flags, sys::SpaceLocationFlags::from_raw(0b0011));
    assert!(bj[..23].iter().all(|j| j.location_flags == all_bits));
    let dt = (q.as_nanos() - t0).min(xrfusion_ipc::skeleton::MAX_PREDICTION_NS) as f64 * 1e-9;
    let want = |seg: Segment| {
        sk.body(seg).unwrap().stage_from_joint.translation.vector + Vector3::new(0.5 * dt, 0.0, 0.0)
    };
    // HTC: 0 PELVIS, 15 HEAD, 19 LEFT_ELBOW; BD: 0 PELVIS, 15 HEAD, 18 LEFT_ELBOW.
    for (k, seg) in [(0, Segment::Hips), (15, Segment::Head), (19, Segment::LeftLowerArm)] {
        assert!((xyz(&hj[k].pose) - want(seg)).norm() < 1e-4, "fused HTC joint {k}");
    }
    for (k, seg) in [(0, Segment::Hips), (15, Segment::Head), (18, Segment::LeftLowerArm)] {
        assert!((xyz(&bj[k].pose) - want(seg)).norm() < 1e-4, "fused BD joint {k}");
    }

    // 3. A dead hub: the runtime's answers, untouched.
    drop(hub);
    let start = std::time::Instant::now();
    loop {
        let q = now();
        let (r, combined, confidence, _) = locate_htc(&app, th, stage, q, &mut hj);
        assert_eq!(r, sys::Result::SUCCESS);
        let (r, all) = locate_bd(&app, tb, stage, q, &mut bj);
        assert_eq!(r, sys::Result::SUCCESS);
        let native = |k: usize, p: &sys::Posef| {
            k == fake::NATIVE_BODY_INVALID
                || (xyz(p) - fake::native_body_joint_in_world(k)).norm() < 1e-5
        };
        if hj.iter().enumerate().all(|(k, j)| native(k, &j.pose))
            && bj.iter().enumerate().all(|(k, j)| native(k, &j.pose))
        {
            assert_eq!((combined, confidence), (all_bits, sys::BodyJointConfidenceHTC::HIGH));
            assert!(!all, "the runtime's allJointPosesTracked");
            assert_eq!(hj[fake::NATIVE_BODY_INVALID].location_flags, flags);
            assert_eq!(bj[fake::NATIVE_BODY_INVALID].location_flags, flags);
            break;
        }
        assert!(start.elapsed().as_secs() < 3, "still fused");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    app.destroy();
}

/// A runtime with its own XR_BD_body_tracking and an app tracker of its 16-joint set
/// (BODY_WITHOUT_ARM: joints 0-15 of the 24, pelvis to head): the app's tracker is the
/// runtime's, each located body reaches the hub as the 24-joint set with the arms (16-23) not
/// valid, which the hub's conversion leaves out. Without a snapshot the app gets the runtime's
/// answer; while the hub's body is measured, the fused body's first 16 joints, with
/// allJointPosesTracked over those (the skeleton's untracked right palm is joint 23, not among
/// them); a wrong joint count is the runtime's validation failure either way; with the hub
/// gone, the runtime's answer again.
#[test]
fn a_native_bd_body_without_arms_feeds_the_hub_and_the_app_gets_16_fused_joints() {
    use xrfusion_engine::skeleton::joint_sets::{JointSet, JointSourceRef};
    use xrfusion_ipc::layout::{JOINT_TRACKED, JOINT_VALID};
    let dir = private_dir();
    let (hub_thread, rx, stop) = harness::stand_in_hub(dir.path());
    fake::set_runtime_extensions(&["XR_BD_body_tracking", "XR_KHR_convert_timespec_time"]);
    let app = app_at(dir.path(), &["XR_BD_body_tracking"]);
    fake::set_runtime_extensions(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]);
    let local = app.reference_space(sys::ReferenceSpaceType::LOCAL);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let cbd: pfn::CreateBodyTrackerBD = app.f("xrCreateBodyTrackerBD");
    let ci = sys::BodyTrackerCreateInfoBD {
        ty: sys::BodyTrackerCreateInfoBD::TYPE,
        next: std::ptr::null(),
        joint_set: sys::BodyJointSetBD::BODY_WITHOUT_ARM,
    };
    let mut t = sys::BodyTrackerBD::NULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { cbd(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
    assert!(fake::is_native_tracker(t.into_raw(), Native::Bd(16)), "the runtime's own handle");
    let flags = sys::SpaceLocationFlags::EMPTY;
    let empty =
        sys::BodyJointLocationBD { location_flags: flags, pose: xrfusion_layer::convert::IDENTITY };
    let (mut j16, mut j24) = (vec![empty; 16], vec![empty; 24]);
    let all_bits = sys::SpaceLocationFlags::from_raw(0b1111);
    let validation = sys::Result::ERROR_VALIDATION_FAILURE;
    let native = |js: &[sys::BodyJointLocationBD]| {
        js.iter().enumerate().all(|(k, j)| {
            k == fake::NATIVE_BODY_INVALID
                || (xyz(&j.pose) - fake::native_body_joint_in_world(k)).norm() < 1e-5
        })
    };

    // 1. No snapshot: the runtime's answer, and the pushed body.
    let mut bd = None;
    let start = std::time::Instant::now();
    while bd.is_none() {
        assert_eq!(locate_bd(&app, t, local, now(), &mut j16), (sys::Result::SUCCESS, false));
        assert_eq!(locate_bd(&app, t, stage, now(), &mut j16), (sys::Result::SUCCESS, false));
        assert!(native(&j16), "the runtime's answer");
        assert_eq!(locate_bd(&app, t, stage, now(), &mut j24).0, validation, "24 joints");
        while let Ok(m) = rx.recv_timeout(std::time::Duration::from_millis(10)) {
            if let xrfusion_ipc::Message::BodyJoints { body } = m {
                assert_eq!(body.set, xrfusion_ipc::BodyJointSet::BdBody);
                bd = Some(body);
            }
        }
        assert!(start.elapsed().as_secs() < 5, "no BD body reached the hub");
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    hub_thread.join().unwrap();
    let body = bd.unwrap();
    assert_eq!(body.joints.len(), 24);
    assert!(xrfusion_ipc::skeleton::validate_native_body(&body).is_ok());
    for (k, j) in body.joints.iter().enumerate() {
        match k {
            16.. | fake::NATIVE_BODY_INVALID => {
                assert_eq!(j.flags, 0, "joint {k}");
                continue;
            }
            fake::NATIVE_BODY_INFERRED => assert_eq!(j.flags, JOINT_VALID),
            _ => assert_eq!(j.flags, JOINT_VALID | JOINT_TRACKED),
        }
        let e = (Vector3::from(j.position) - fake::native_body_joint_in_world(k)).norm();
        assert!(e < 1e-5, "joint {k} in stage: {e}");
    }
    // The hub's conversion keeps the measured segments and leaves the arms out.
    let sample = xrfusion_ipc::skeleton::native_body_sample(&body, 0).unwrap();
    for (k, def) in JointSet::BdBody.joints().iter().enumerate() {
        if let JointSourceRef::Segment(seg) = def.source {
            let present = sample.joints[seg.index()].is_some();
            assert_eq!(present, k < 16 && k != fake::NATIVE_BODY_INVALID, "BD joint {k}");
        }
    }

    // 2. A measured body on the hub: the fused body's first 16 joints.
    let mut hub = publish(dir.path(), &skeleton(xrfusion_ipc::host_now_ns()));
    let start = std::time::Instant::now();
    loop {
        locate_bd(&app, t, stage, now(), &mut j16);
        if !native(&j16) {
            break;
        }
        assert!(start.elapsed().as_secs() < 3, "never fused");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let t0 = xrfusion_ipc::host_now_ns();
    let sk = skeleton(t0);
    let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
    write_skeleton(&sk, &mut d);
    d.snapshot_time_ns = t0;
    hub.publish(&d);
    let q = now();
    // Every one of the 16 is tracked, the runtime's invalid and inferred joints included.
    assert_eq!(locate_bd(&app, t, stage, q, &mut j16), (sys::Result::SUCCESS, true));
    assert!(j16.iter().all(|j| j.location_flags == all_bits));
    let dt = (q.as_nanos() - t0).min(xrfusion_ipc::skeleton::MAX_PREDICTION_NS) as f64 * 1e-9;
    let want = |seg: Segment| {
        sk.body(seg).unwrap().stage_from_joint.translation.vector + Vector3::new(0.5 * dt, 0.0, 0.0)
    };
    for (k, seg) in [(0, Segment::Hips), (15, Segment::Head)] {
        assert!((xyz(&j16[k].pose) - want(seg)).norm() < 1e-4, "fused BD joint {k}");
    }
    assert_eq!(locate_bd(&app, t, stage, q, &mut j24).0, validation, "24 joints, fused");
    assert!(j24.iter().all(|j| j.location_flags == flags), "nothing written on an error");

    // 3. A dead hub: the runtime's answer, untouched.
    drop(hub);
    let start = std::time::Instant::now();
    loop {
        let (r, all) = locate_bd(&app, t, stage, now(), &mut j16);
        assert_eq!(r, sys::Result::SUCCESS);
        if native(&j16) {
            assert!(!all, "the runtime's allJointPosesTracked");
            assert_eq!(j16[fake::NATIVE_BODY_INVALID].location_flags, flags);
            break;
        }
        assert!(start.elapsed().as_secs() < 3, "still fused");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    app.destroy();
}

/// A runtime with its own XR_FB_body_tracking but without XR_META_body_tracking_full_body: the
/// layer advertised META, so an app's META tracker is the layer's own (emulated from the hub's
/// snapshot, with the spec's validation and skeleton) while its default FB tracker stays the
/// runtime's; each call goes to the one that made the tracker.
#[test]
fn meta_on_a_runtime_with_only_fb_is_the_layers_own_tracker() {
    let dir = private_dir();
    fake::set_runtime_extensions(&["XR_FB_body_tracking", "XR_KHR_convert_timespec_time"]);
    let app = app_at(dir.path(), &["XR_FB_body_tracking", "XR_META_body_tracking_full_body"]);
    fake::set_runtime_extensions(&["XR_KHR_convert_timespec_time", "XR_MND_headless"]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let create: pfn::CreateBodyTrackerFB = app.f("xrCreateBodyTrackerFB");
    let destroy: pfn::DestroyBodyTrackerFB = app.f("xrDestroyBodyTrackerFB");
    let skeleton_fb: pfn::GetBodySkeletonFB = app.f("xrGetBodySkeletonFB");
    let tracker = |set: sys::BodyJointSetFB| {
        let ci = sys::BodyTrackerCreateInfoFB {
            ty: sys::BodyTrackerCreateInfoFB::TYPE,
            next: std::ptr::null(),
            body_joint_set: set,
        };
        let mut t = sys::BodyTrackerFB::NULL;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { create(app.session, &ci, &mut t) }, sys::Result::SUCCESS);
        t
    };
    let native = tracker(sys::BodyJointSetFB::DEFAULT);
    assert!(fake::is_native_tracker(native.into_raw(), Native::Fb), "the runtime's own handle");
    let meta = tracker(sys::BodyJointSetFB::from_raw(1_000_274_000));
    assert!(!fake::is_native_tracker(meta.into_raw(), Native::Fb), "the layer's own");
    let empty = sys::BodyJointLocationFB {
        location_flags: sys::SpaceLocationFlags::EMPTY,
        pose: xrfusion_layer::convert::IDENTITY,
    };
    let (mut j70, mut j84) = (vec![empty; 70], vec![empty; 84]);
    // No hub: the layer's tracker is inactive, the runtime's answers.
    assert_eq!(locate_fb(&app, meta, stage, now(), &mut j84).0, sys::Result::SUCCESS);
    assert!(!locate_fb(&app, meta, stage, now(), &mut j84).1);
    assert!(locate_fb(&app, native, stage, now(), &mut j70).1);
    assert_eq!(
        locate_fb(&app, meta, stage, now(), &mut j70).0,
        sys::Result::ERROR_VALIDATION_FAILURE,
        "84 joints for META's set"
    );
    // A measured body on the hub: the layer's tracker answers from it, legs included.
    let t0 = xrfusion_ipc::host_now_ns();
    let sk = skeleton(t0);
    let _hub = publish(dir.path(), &sk);
    let start = std::time::Instant::now();
    while !locate_fb(&app, meta, stage, now(), &mut j84).1 {
        assert!(start.elapsed().as_secs() < 3, "never active");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // 73 LEFT_FOOT_ANKLE is the left foot segment; predicted at most 0.1 s at 0.5 m/s along x.
    let foot = sk.body(Segment::LeftFoot).unwrap().stage_from_joint.translation.vector;
    let d = xyz(&j84[73].pose) - foot;
    assert!(d.x >= -1e-4 && d.x <= 0.05 + 1e-4 && d.y.abs() < 1e-4 && d.z.abs() < 1e-4, "{d:?}");
    let mut joints = vec![
        sys::BodySkeletonJointFB {
            joint: 0,
            parent_joint: 0,
            pose: xrfusion_layer::convert::IDENTITY
        };
        84
    ];
    let mut s = sys::BodySkeletonFB {
        ty: sys::BodySkeletonFB::TYPE,
        next: std::ptr::null_mut(),
        joint_count: 84,
        joints: joints.as_mut_ptr(),
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { skeleton_fb(meta, &mut s) }, sys::Result::SUCCESS);
    assert_eq!((joints[83].joint, joints[73].parent_joint), (83, 72));
    // SAFETY: the handles, destroyed once each; then stale.
    unsafe {
        assert_eq!(destroy(meta), sys::Result::SUCCESS);
        assert_eq!(destroy(native), sys::Result::SUCCESS);
        // No longer the layer's: it goes down (to whichever instance the layer has, when it
        // knows no tracker of that handle), and is refused.
        assert_ne!(destroy(meta), sys::Result::SUCCESS);
    }
    assert_ne!(locate_fb(&app, meta, stage, now(), &mut j84).0, sys::Result::SUCCESS);
    app.destroy();
}
