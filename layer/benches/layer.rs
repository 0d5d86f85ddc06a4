//! What the layer adds to the app's hot calls, measured on the in-process fake runtime:
//! `xrLocateSpace`, `xrLocateViews` and `xrSyncActions` called directly on the fake vs through
//! the pointers the layer hands out, and the full cost of `xrLocateHandJointsEXT` and
//! `xrLocateBodyJointsFB` answered from a live snapshot (a test writer kept alive by a
//! heartbeat thread). With a runtime that has XR_EXT_hand_tracking itself, the runtime's
//! `xrLocateHandJointsEXT` called directly vs through the layer, which pushes the joints to a
//! stand-in hub and answers with the snapshot's hand (its joints marked as native).
//!
//! `cargo bench -p xrfusion-layer --bench layer`; with `XRFUSION_BENCH_CPU=1` the times are the
//! benchmarking thread's CPU time instead of wall-clock time (see [`Clock`]).
#![allow(unsafe_code)]

#[path = "../tests/fake/mod.rs"]
mod fake;

use std::ffi::CString;
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{criterion_group, criterion_main, Criterion};
use fake::harness::App;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use openxr_sys as sys;
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_engine::motion::Segment;
use xrfusion_engine::pipeline::{FusedJoint, JointId, JointSource, Skeleton};
use xrfusion_engine::skeleton::{HandJoint, Side};
use xrfusion_engine::time::Timestamp;

fn fake_fn<T: Copy>(instance: sys::Instance, name: &str) -> T {
    let c = CString::new(name).unwrap();
    let mut f = None;
    // SAFETY: valid pointers; `T` is the pfn type of `name`.
    unsafe {
        fake::gipa(instance, c.as_ptr(), &mut f);
        std::mem::transmute_copy(&f.unwrap())
    }
}

fn skeleton(t: i64) -> Skeleton {
    let j = |id: JointId, p: Vector3<f64>| FusedJoint {
        id,
        segment: match id {
            JointId::Body { segment } => segment,
            JointId::Hand { side, .. } => side.hand_segment(),
        },
        stage_from_joint: Isometry3::from_parts(Translation3::from(p), UnitQuaternion::identity()),
        linear_velocity: Vector3::new(0.1, 0.0, 0.0),
        angular_velocity: Vector3::new(0.0, 0.5, 0.0),
        position_sigma: 0.01,
        rotation_sigma: 0.01,
        valid: true,
        tracked: true,
        source: JointSource::Fused,
        radius: 0.01,
    };
    let mut joints: Vec<FusedJoint> = Segment::ALL
        .iter()
        .enumerate()
        .map(|(i, &segment)| j(JointId::Body { segment }, Vector3::new(0.01 * i as f64, 1.0, 0.0)))
        .collect();
    for side in Side::BOTH {
        for joint in HandJoint::ALL {
            let mut h = j(JointId::Hand { side, joint }, Vector3::new(0.2, 1.2, -0.3));
            // From native data, so the native path answers with it (the emulated path does
            // the same work whatever the source).
            h.source = JointSource::NativeHand;
            joints.push(h);
        }
    }
    Skeleton { time: Timestamp(t), joints }
}

/// What the benches time: wall-clock time (criterion's own measure), or with
/// `XRFUSION_BENCH_CPU` set the benchmarking thread's CPU time, which leaves out the time the
/// thread was preempted: on a machine shared with other work, wall time also counts theirs.
struct Clock {
    cpu: bool,
}

impl Clock {
    fn from_env() -> Clock {
        Clock { cpu: std::env::var_os("XRFUSION_BENCH_CPU").is_some_and(|v| !v.is_empty()) }
    }

    fn now_ns(&self) -> i64 {
        let id = if self.cpu { libc::CLOCK_THREAD_CPUTIME_ID } else { libc::CLOCK_MONOTONIC };
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: a valid clock id and out pointer.
        unsafe { libc::clock_gettime(id, &mut ts) };
        ts.tv_sec * 1_000_000_000 + ts.tv_nsec
    }
}

impl Measurement for Clock {
    type Intermediate = i64;
    type Value = i64;
    fn start(&self) -> i64 {
        self.now_ns()
    }
    fn end(&self, start: i64) -> i64 {
        self.now_ns() - start
    }
    fn add(&self, a: &i64, b: &i64) -> i64 {
        a + b
    }
    fn zero(&self) -> i64 {
        0
    }
    fn to_f64(&self, v: &i64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        // Nanoseconds, formatted as criterion formats its wall time.
        const WALL: &WallTime = &WallTime;
        WALL.formatter()
    }
}

fn bench(c: &mut Criterion<Clock>) {
    let dir = tempfile::tempdir().unwrap();
    xrfusion_ipc::transport::ensure_private_dir(dir.path()).unwrap();
    let mut w =
        xrfusion_ipc::SnapshotWriter::create(&xrfusion_ipc::transport::snapshot_path(dir.path()))
            .unwrap();
    let mut d: xrfusion_ipc::SnapshotData = bytemuck::Zeroable::zeroed();
    xrfusion_ipc::skeleton::write_skeleton(&skeleton(xrfusion_ipc::host_now_ns()), &mut d);
    w.publish(&d);
    let stop = Arc::new(AtomicBool::new(false));
    let hb = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                w.heartbeat();
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
        })
    };
    std::env::set_var(xrfusion_layer::hub::HUB_DIR_ENV, dir.path());
    let app = App::new(&[
        "XR_EXT_hand_tracking",
        "XR_FB_body_tracking",
        "XR_META_body_tracking_full_body",
    ]);
    let stage = app.reference_space(sys::ReferenceSpaceType::STAGE);
    let view = app.reference_space(sys::ReferenceSpaceType::VIEW);

    // xrLocateSpace
    let direct: pfn::LocateSpace = fake_fn(app.instance, "xrLocateSpace");
    let layered: pfn::LocateSpace = app.f("xrLocateSpace");
    let mut loc = sys::SpaceLocation {
        ty: sys::SpaceLocation::TYPE,
        next: std::ptr::null_mut(),
        location_flags: sys::SpaceLocationFlags::EMPTY,
        pose: xrfusion_layer::convert::IDENTITY,
    };
    let t = sys::Time::from_nanos(xrfusion_ipc::host_now_ns());
    for (name, f) in [("xrLocateSpace/runtime", direct), ("xrLocateSpace/through_layer", layered)] {
        // SAFETY: valid handles and out struct.
        c.bench_function(name, |b| b.iter(|| unsafe { f(view, stage, t, black_box(&mut loc)) }));
    }

    // xrLocateViews
    let direct: pfn::LocateViews = fake_fn(app.instance, "xrLocateViews");
    let layered: pfn::LocateViews = app.f("xrLocateViews");
    let info = sys::ViewLocateInfo {
        ty: sys::ViewLocateInfo::TYPE,
        next: std::ptr::null(),
        view_configuration_type: sys::ViewConfigurationType::PRIMARY_STEREO,
        display_time: t,
        space: stage,
    };
    // SAFETY: plain data.
    let mut st: sys::ViewState = unsafe { std::mem::zeroed() };
    // SAFETY: plain data.
    let mut views: [sys::View; 2] = unsafe { std::mem::zeroed() };
    let mut n = 0;
    for (name, f) in [("xrLocateViews/runtime", direct), ("xrLocateViews/through_layer", layered)] {
        // SAFETY: valid pointers.
        c.bench_function(name, |b| {
            b.iter(|| unsafe { f(app.session, &info, &mut st, 2, &mut n, views.as_mut_ptr()) })
        });
    }

    // xrSyncActions: the app's set attached with the layer's appended.
    let cs: pfn::CreateActionSet = app.f("xrCreateActionSet");
    // SAFETY: plain data; the fake ignores the names.
    let mut si: sys::ActionSetCreateInfo = unsafe { std::mem::zeroed() };
    si.ty = sys::ActionSetCreateInfo::TYPE;
    let mut set = sys::ActionSet::NULL;
    // SAFETY: valid pointers.
    unsafe { cs(app.instance, &si, &mut set) };
    let attach: pfn::AttachSessionActionSets = app.f("xrAttachSessionActionSets");
    let sets = [set];
    let ai = sys::SessionActionSetsAttachInfo {
        ty: sys::SessionActionSetsAttachInfo::TYPE,
        next: std::ptr::null(),
        count_action_sets: 1,
        action_sets: sets.as_ptr(),
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { attach(app.session, &ai) }, sys::Result::SUCCESS);
    let ours = fake::attached(app.session).unwrap();
    assert_eq!(ours.len(), 2);
    let direct: pfn::SyncActions = fake_fn(app.instance, "xrSyncActions");
    let layered: pfn::SyncActions = app.f("xrSyncActions");
    let app_sets = [sys::ActiveActionSet { action_set: set, subaction_path: sys::Path::NULL }];
    let both = [
        app_sets[0],
        sys::ActiveActionSet {
            action_set: sys::ActionSet::from_raw(ours[1]),
            subaction_path: sys::Path::NULL,
        },
    ];
    let si1 = sys::ActionsSyncInfo {
        ty: sys::ActionsSyncInfo::TYPE,
        next: std::ptr::null(),
        count_active_action_sets: 1,
        active_action_sets: app_sets.as_ptr(),
    };
    let si2 = sys::ActionsSyncInfo {
        active_action_sets: both.as_ptr(),
        count_active_action_sets: 2,
        ..si1
    };
    // The runtime doing the same work (two sets) directly, and the app's one set through us.
    // SAFETY: valid pointers.
    c.bench_function("xrSyncActions/runtime", |b| {
        b.iter(|| unsafe { direct(app.session, black_box(&si2)) })
    });
    // SAFETY: valid pointers.
    c.bench_function("xrSyncActions/through_layer", |b| {
        b.iter(|| unsafe { layered(app.session, black_box(&si1)) })
    });

    // Joints.
    let (_, hand) = app.hand_tracker(sys::HandEXT::LEFT);
    let lh: pfn::LocateHandJointsEXT = app.f("xrLocateHandJointsEXT");
    let mut joints = fake::harness::empty_hand_joints();
    let mut vels = fake::harness::hand_velocities(sys::SpaceVelocityFlags::EMPTY);
    let mut v = fake::harness::velocities_of(&mut vels, 26);
    let mut hl = fake::harness::hand_locations(&mut joints);
    hl.next = (&mut v as *mut sys::HandJointVelocitiesEXT).cast();
    let li = sys::HandJointsLocateInfoEXT {
        ty: sys::HandJointsLocateInfoEXT::TYPE,
        next: std::ptr::null(),
        base_space: stage,
        time: t,
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { lh(hand, &li, &mut hl) }, sys::Result::SUCCESS);
    assert_eq!(hl.is_active, sys::TRUE, "the bench must measure the active path");
    // SAFETY: valid pointers.
    c.bench_function("xrLocateHandJointsEXT (26 + velocities)", |b| {
        b.iter(|| unsafe { lh(hand, &li, black_box(&mut hl)) })
    });
    // Each call at a new time: no shared prediction (the worst case).
    let mut lt = li;
    c.bench_function("xrLocateHandJointsEXT (26 + velocities, new time each call)", |b| {
        b.iter(|| {
            lt.time = sys::Time::from_nanos(lt.time.as_nanos() + 1);
            // SAFETY: valid pointers.
            unsafe { lh(hand, &lt, black_box(&mut hl)) }
        })
    });

    let cfb: pfn::CreateBodyTrackerFB = app.f("xrCreateBodyTrackerFB");
    let lfb: pfn::LocateBodyJointsFB = app.f("xrLocateBodyJointsFB");
    let ci = sys::BodyTrackerCreateInfoFB {
        ty: sys::BodyTrackerCreateInfoFB::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetFB::DEFAULT,
    };
    let mut bt = sys::BodyTrackerFB::NULL;
    // SAFETY: valid pointers.
    unsafe { cfb(app.session, &ci, &mut bt) };
    let mut bj = vec![
        sys::BodyJointLocationFB {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: xrfusion_layer::convert::IDENTITY
        };
        70
    ];
    let mut bl = sys::BodyJointLocationsFB {
        ty: sys::BodyJointLocationsFB::TYPE,
        next: std::ptr::null_mut(),
        is_active: sys::FALSE,
        confidence: 0.0,
        joint_count: 70,
        joint_locations: bj.as_mut_ptr(),
        skeleton_changed_count: 0,
        time: t,
    };
    let bli = sys::BodyJointsLocateInfoFB {
        ty: sys::BodyJointsLocateInfoFB::TYPE,
        next: std::ptr::null(),
        base_space: stage,
        time: t,
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { lfb(bt, &bli, &mut bl) }, sys::Result::SUCCESS);
    assert_eq!(bl.is_active, sys::TRUE);
    // SAFETY: valid pointers.
    c.bench_function("xrLocateBodyJointsFB (70)", |b| {
        b.iter(|| unsafe { lfb(bt, &bli, black_box(&mut bl)) })
    });
    let mut blt = bli;
    c.bench_function("xrLocateBodyJointsFB (70, new time each call)", |b| {
        b.iter(|| {
            blt.time = sys::Time::from_nanos(blt.time.as_nanos() + 1);
            // SAFETY: valid pointers.
            unsafe { lfb(bt, &blt, black_box(&mut bl)) }
        })
    });

    // XR_META_body_tracking_full_body's 84 joints (the FB 70 and the legs).
    let meta = sys::BodyTrackerCreateInfoFB {
        // XR_BODY_JOINT_SET_FULL_BODY_META (openxr-sys misnames it).
        body_joint_set: sys::BodyJointSetFB::from_raw(1_000_274_000),
        ..ci
    };
    let mut mt = sys::BodyTrackerFB::NULL;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { cfb(app.session, &meta, &mut mt) }, sys::Result::SUCCESS);
    let mut mj = vec![bj[0]; 84];
    let mut ml =
        sys::BodyJointLocationsFB { joint_count: 84, joint_locations: mj.as_mut_ptr(), ..bl };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { lfb(mt, &bli, &mut ml) }, sys::Result::SUCCESS);
    assert_eq!(ml.is_active, sys::TRUE);
    let mut mlt = bli;
    c.bench_function("xrLocateBodyJointsFB (84 META, new time each call)", |b| {
        b.iter(|| {
            mlt.time = sys::Time::from_nanos(mlt.time.as_nanos() + 1);
            // SAFETY: valid pointers.
            unsafe { lfb(mt, &mlt, black_box(&mut ml)) }
        })
    });

    // The runtime's own hand tracking: forwarded, pushed to the (stand-in) hub, answered fused.
    let (hub, hands, hub_stop) = fake::harness::stand_in_hub(dir.path());
    fake::set_runtime_extensions(&["XR_EXT_hand_tracking", "XR_KHR_convert_timespec_time"]);
    let native = App::new(&["XR_EXT_hand_tracking"]);
    let native_stage = native.reference_space(sys::ReferenceSpaceType::STAGE);
    let (_, nh) = native.hand_tracker(sys::HandEXT::LEFT);
    let direct: pfn::LocateHandJointsEXT = fake_fn(native.instance, "xrLocateHandJointsEXT");
    let layered: pfn::LocateHandJointsEXT = native.f("xrLocateHandJointsEXT");
    let mut nli = li;
    nli.base_space = native_stage;
    let start = std::time::Instant::now();
    // SAFETY: valid pointers.
    while !matches!(hands.try_recv(), Ok(xrfusion_ipc::Message::HandJoints { .. }))
        && unsafe { layered(nh, &nli, &mut hl) } == sys::Result::SUCCESS
    {
        assert!(start.elapsed().as_secs() < 5, "the layer never reached the stand-in hub");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: valid pointers.
    assert_eq!(unsafe { layered(nh, &nli, &mut hl) }, sys::Result::SUCCESS);
    // The snapshot's hand is at x = 0.2 m (moving at 0.1 m/s), the runtime's first joint at 0.1.
    assert!(joints_x(&hl) > 0.15, "the bench must measure the fused answer");
    let drain = std::thread::spawn(move || while hands.recv().is_ok() {});
    for (name, f) in [("runtime", direct), ("through_layer (pushed, fused)", layered)] {
        let mut lt = nli;
        c.bench_function(&format!("xrLocateHandJointsEXT native/{name}"), |b| {
            b.iter(|| {
                lt.time = sys::Time::from_nanos(lt.time.as_nanos() + 1);
                // SAFETY: valid pointers.
                unsafe { f(nh, &lt, black_box(&mut hl)) }
            })
        });
    }

    // The runtime's own body tracking (XR_FB_body_tracking, 70 joints): forwarded, pushed, fused.
    fake::set_runtime_extensions(&["XR_FB_body_tracking", "XR_KHR_convert_timespec_time"]);
    let nb_app = App::new(&["XR_FB_body_tracking"]);
    let nb_stage = nb_app.reference_space(sys::ReferenceSpaceType::STAGE);
    let ncfb: pfn::CreateBodyTrackerFB = nb_app.f("xrCreateBodyTrackerFB");
    let mut nbt = sys::BodyTrackerFB::NULL;
    // SAFETY: valid pointers.
    unsafe { ncfb(nb_app.session, &ci, &mut nbt) };
    let direct: pfn::LocateBodyJointsFB = fake_fn(nb_app.instance, "xrLocateBodyJointsFB");
    let layered: pfn::LocateBodyJointsFB = nb_app.f("xrLocateBodyJointsFB");
    let mut nbli = bli;
    nbli.base_space = nb_stage;
    // SAFETY: valid pointers.
    assert_eq!(unsafe { layered(nbt, &nbli, &mut bl) }, sys::Result::SUCCESS);
    // The fake runtime's first joint is at x = -0.2 m; the snapshot's body is elsewhere.
    // SAFETY: the bench's own array of 70 joints.
    let first_x = unsafe { (*bl.joint_locations).pose.position.x };
    assert!((first_x + 0.2).abs() > 1e-3, "the bench must measure the fused answer");
    for (name, f) in [("runtime", direct), ("through_layer (pushed, fused)", layered)] {
        let mut lt = nbli;
        c.bench_function(&format!("xrLocateBodyJointsFB (70) native/{name}"), |b| {
            b.iter(|| {
                lt.time = sys::Time::from_nanos(lt.time.as_nanos() + 1);
                // SAFETY: valid pointers.
                unsafe { f(nbt, &lt, black_box(&mut bl)) }
            })
        });
    }
    // The runtime's own XR_HTC_body_tracking (26 joints): forwarded, pushed, fused like FB's.
    let exts = ["XR_HTC_body_tracking", "XR_KHR_convert_timespec_time"];
    fake::set_runtime_extensions(&exts);
    let htc_app = App::new(&["XR_HTC_body_tracking"]);
    let htc_stage = htc_app.reference_space(sys::ReferenceSpaceType::STAGE);
    let chtc: pfn::CreateBodyTrackerHTC = htc_app.f("xrCreateBodyTrackerHTC");
    let hci = sys::BodyTrackerCreateInfoHTC {
        ty: sys::BodyTrackerCreateInfoHTC::TYPE,
        next: std::ptr::null(),
        body_joint_set: sys::BodyJointSetHTC::FULL,
    };
    let mut htc = sys::BodyTrackerHTC::NULL;
    // SAFETY: valid pointers.
    unsafe { chtc(htc_app.session, &hci, &mut htc) };
    let direct: pfn::LocateBodyJointsHTC = fake_fn(htc_app.instance, "xrLocateBodyJointsHTC");
    let layered: pfn::LocateBodyJointsHTC = htc_app.f("xrLocateBodyJointsHTC");
    let mut hj = vec![
        sys::BodyJointLocationHTC {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: xrfusion_layer::convert::IDENTITY
        };
        26
    ];
    let mut hl = sys::BodyJointLocationsHTC {
        ty: sys::BodyJointLocationsHTC::TYPE,
        next: std::ptr::null_mut(),
        combined_location_flags: sys::SpaceLocationFlags::EMPTY,
        confidence_level: sys::BodyJointConfidenceHTC::NONE,
        joint_location_count: 26,
        joint_locations: hj.as_mut_ptr(),
        skeleton_generation_id: 0,
    };
    let hli = sys::BodyJointsLocateInfoHTC {
        ty: sys::BodyJointsLocateInfoHTC::TYPE,
        next: std::ptr::null(),
        base_space: htc_stage,
        time: t,
    };
    // SAFETY: valid pointers.
    assert_eq!(unsafe { layered(htc, &hli, &mut hl) }, sys::Result::SUCCESS);
    // SAFETY: the bench's own array of 26 joints.
    let first_x = unsafe { (*hl.joint_locations).pose.position.x };
    assert!((first_x + 0.2).abs() > 1e-3, "the bench must measure the fused answer");
    for (name, f) in [("runtime", direct), ("through_layer (pushed, fused)", layered)] {
        let mut lt = hli;
        c.bench_function(&format!("xrLocateBodyJointsHTC (26) native/{name}"), |b| {
            b.iter(|| {
                lt.time = sys::Time::from_nanos(lt.time.as_nanos() + 1);
                // SAFETY: valid pointers.
                unsafe { f(htc, &lt, black_box(&mut hl)) }
            })
        });
    }
    hub_stop.store(true, Ordering::Relaxed);
    let _ = hub.join();
    let _ = drain.join();
    stop.store(true, Ordering::Relaxed);
    let _ = hb.join();
}

/// The first joint's x in a located hand.
fn joints_x(l: &sys::HandJointLocationsEXT) -> f32 {
    // SAFETY: the bench's own array of 26 joints.
    unsafe { (*l.joint_locations).pose.position.x }
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(Clock::from_env()).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
