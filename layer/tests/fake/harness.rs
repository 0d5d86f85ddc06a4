//! The layer driven by hand, without a loader: negotiation, instance creation on top of the
//! fake runtime, and typed access to the functions the layer hands out.
#![allow(unsafe_code, dead_code)]

use std::ffi::{c_char, CString};

use openxr_sys as sys;
use sys::loader::{
    ApiLayerCreateInfo, LoaderInterfaceStructureType as Lis, XrApiLayerNextInfo,
    XrNegotiateApiLayerRequest, XrNegotiateLoaderInfo,
};
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;

pub fn loader_info() -> XrNegotiateLoaderInfo {
    XrNegotiateLoaderInfo {
        ty: Lis::LOADER_INFO,
        struct_version: XrNegotiateLoaderInfo::VERSION,
        struct_size: std::mem::size_of::<XrNegotiateLoaderInfo>(),
        min_interface_version: 1,
        max_interface_version: 1,
        min_api_version: sys::Version::new(1, 0, 0),
        max_api_version: sys::Version::new(1, 0x3ff, 0xfff),
    }
}

pub fn request() -> XrNegotiateApiLayerRequest {
    XrNegotiateApiLayerRequest {
        ty: Lis::API_LAYER_REQUEST,
        struct_version: XrNegotiateApiLayerRequest::VERSION,
        struct_size: std::mem::size_of::<XrNegotiateApiLayerRequest>(),
        layer_interface_version: 0,
        layer_api_version: sys::Version::from_raw(0),
        get_instance_proc_addr: None,
        create_api_layer_instance: None,
    }
}

/// Calls the layer's negotiation function.
pub fn negotiate(
    info: &XrNegotiateLoaderInfo,
    name: &str,
    req: &mut XrNegotiateApiLayerRequest,
) -> sys::Result {
    let n = CString::new(name).unwrap();
    // SAFETY: valid pointers for the call.
    unsafe { xrfusion_layer::abi::xrNegotiateLoaderApiLayerInterface(info, n.as_ptr(), req) }
}

/// The layer as the loader sees it after negotiation.
#[derive(Clone, Copy)]
pub struct Layer {
    pub gipa: pfn::GetInstanceProcAddr,
    pub create: sys::loader::FnCreateApiLayerInstance,
}

pub fn layer() -> Layer {
    let mut req = request();
    assert_eq!(
        negotiate(&loader_info(), xrfusion_layer::LAYER_NAME, &mut req),
        sys::Result::SUCCESS
    );
    Layer {
        gipa: req.get_instance_proc_addr.unwrap(),
        create: req.create_api_layer_instance.unwrap(),
    }
}

pub fn next_info(name: &str) -> XrApiLayerNextInfo {
    let mut layer_name = [0 as c_char; sys::MAX_API_LAYER_NAME_SIZE];
    for (d, b) in layer_name.iter_mut().zip(name.bytes()) {
        *d = b as c_char;
    }
    XrApiLayerNextInfo {
        ty: Lis::API_LAYER_NEXT_INFO,
        struct_version: XrApiLayerNextInfo::VERSION,
        struct_size: std::mem::size_of::<XrApiLayerNextInfo>(),
        layer_name,
        next_get_instance_proc_addr: super::gipa,
        next_create_api_layer_instance: super::create,
        next: std::ptr::null_mut(),
    }
}

pub fn layer_create_info(next: &mut XrApiLayerNextInfo) -> ApiLayerCreateInfo {
    ApiLayerCreateInfo {
        ty: Lis::API_LAYER_CREATE_INFO,
        struct_version: ApiLayerCreateInfo::VERSION,
        struct_size: std::mem::size_of::<ApiLayerCreateInfo>(),
        loader_instance: std::ptr::null(),
        settings_file_location: [0; sys::loader::API_LAYER_MAX_SETTINGS_PATH_SIZE],
        next_info: next,
    }
}

/// Creates an instance through the layer with the given extensions and layer create info.
pub fn create_with(
    l: &Layer,
    exts: &[&str],
    li: &ApiLayerCreateInfo,
) -> (sys::Result, sys::Instance) {
    let c: Vec<CString> = exts.iter().map(|e| CString::new(*e).unwrap()).collect();
    let p: Vec<*const c_char> = c.iter().map(|c| c.as_ptr()).collect();
    let mut app = sys::ApplicationInfo {
        application_name: [0; sys::MAX_APPLICATION_NAME_SIZE],
        application_version: 1,
        engine_name: [0; sys::MAX_ENGINE_NAME_SIZE],
        engine_version: 1,
        api_version: sys::Version::new(1, 0, 0),
    };
    for (d, b) in app.application_name.iter_mut().zip(b"layer-test") {
        *d = *b as c_char;
    }
    let ci = sys::InstanceCreateInfo {
        ty: sys::InstanceCreateInfo::TYPE,
        next: std::ptr::null(),
        create_flags: sys::InstanceCreateFlags::EMPTY,
        application_info: app,
        enabled_api_layer_count: 0,
        enabled_api_layer_names: std::ptr::null(),
        enabled_extension_count: p.len() as u32,
        enabled_extension_names: if p.is_empty() { std::ptr::null() } else { p.as_ptr() },
    };
    let mut inst = sys::Instance::NULL;
    // SAFETY: valid pointers for the call.
    let r = unsafe { (l.create)(&ci, li, &mut inst) };
    (r, inst)
}

pub fn create(l: &Layer, exts: &[&str]) -> (sys::Result, sys::Instance) {
    let mut ni = next_info(xrfusion_layer::LAYER_NAME);
    let li = layer_create_info(&mut ni);
    create_with(l, exts, &li)
}

/// Resolves a function through the layer's gipa.
pub fn get<T: Copy>(l: &Layer, instance: sys::Instance, name: &str) -> (sys::Result, Option<T>) {
    let c = CString::new(name).unwrap();
    let mut f: Option<pfn::VoidFunction> = None;
    // SAFETY: valid pointers for the call.
    let r = unsafe { (l.gipa)(instance, c.as_ptr(), &mut f) };
    // SAFETY: `T` is the pfn type of `name` (the test's choice), same size as VoidFunction.
    (r, f.map(|f| unsafe { std::mem::transmute_copy::<pfn::VoidFunction, T>(&f) }))
}

pub fn must<T: Copy>(l: &Layer, instance: sys::Instance, name: &str) -> T {
    let (r, f) = get::<T>(l, instance, name);
    assert_eq!(r, sys::Result::SUCCESS, "{name}");
    f.unwrap_or_else(|| panic!("{name} missing"))
}

/// An instance with a session, through the layer.
pub struct App {
    pub layer: Layer,
    pub instance: sys::Instance,
    pub session: sys::Session,
}

impl App {
    pub fn new(exts: &[&str]) -> App {
        let layer = layer();
        let (r, instance) = create(&layer, exts);
        assert_eq!(r, sys::Result::SUCCESS);
        let cs: pfn::CreateSession = must(&layer, instance, "xrCreateSession");
        let info = sys::SessionCreateInfo {
            ty: sys::SessionCreateInfo::TYPE,
            next: std::ptr::null(),
            create_flags: sys::SessionCreateFlags::EMPTY,
            system_id: sys::SystemId::from_raw(1),
        };
        let mut session = sys::Session::NULL;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { cs(instance, &info, &mut session) }, sys::Result::SUCCESS);
        let app = App { layer, instance, session };
        app.poll_events();
        app
    }

    /// Drains the app's events through the layer (the fake queues FOCUSED at session creation).
    pub fn poll_events(&self) {
        let f: pfn::PollEvent = self.f("xrPollEvent");
        loop {
            // SAFETY: a zeroed event buffer is plain data.
            let mut buf: sys::EventDataBuffer = unsafe { std::mem::zeroed() };
            buf.ty = sys::StructureType::EVENT_DATA_BUFFER;
            // SAFETY: valid pointers.
            if unsafe { f(self.instance, &mut buf) } != sys::Result::SUCCESS {
                break;
            }
        }
    }

    pub fn f<T: Copy>(&self, name: &str) -> T {
        must(&self.layer, self.instance, name)
    }

    pub fn reference_space(&self, ty: sys::ReferenceSpaceType) -> sys::Space {
        let f: pfn::CreateReferenceSpace = self.f("xrCreateReferenceSpace");
        let info = sys::ReferenceSpaceCreateInfo {
            ty: sys::ReferenceSpaceCreateInfo::TYPE,
            next: std::ptr::null(),
            reference_space_type: ty,
            pose_in_reference_space: xrfusion_layer::convert::IDENTITY,
        };
        let mut s = sys::Space::NULL;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { f(self.session, &info, &mut s) }, sys::Result::SUCCESS);
        s
    }

    pub fn path(&self, s: &str) -> sys::Path {
        let f: pfn::StringToPath = self.f("xrStringToPath");
        let c = CString::new(s).unwrap();
        let mut p = sys::Path::NULL;
        // SAFETY: valid pointers.
        assert_eq!(unsafe { f(self.instance, c.as_ptr(), &mut p) }, sys::Result::SUCCESS);
        p
    }

    pub fn hand_tracker(&self, hand: sys::HandEXT) -> (sys::Result, sys::HandTrackerEXT) {
        let f: pfn::CreateHandTrackerEXT = self.f("xrCreateHandTrackerEXT");
        let info = sys::HandTrackerCreateInfoEXT {
            ty: sys::HandTrackerCreateInfoEXT::TYPE,
            next: std::ptr::null(),
            hand,
            hand_joint_set: sys::HandJointSetEXT::DEFAULT,
        };
        let mut t = sys::HandTrackerEXT::NULL;
        // SAFETY: valid pointers.
        let r = unsafe { f(self.session, &info, &mut t) };
        (r, t)
    }

    pub fn destroy(self) {
        let ds: pfn::DestroySession = self.f("xrDestroySession");
        let di: pfn::DestroyInstance = self.f("xrDestroyInstance");
        // SAFETY: handles created above.
        unsafe {
            assert_eq!(ds(self.session), sys::Result::SUCCESS);
            assert_eq!(di(self.instance), sys::Result::SUCCESS);
        }
    }
}

pub fn hand_locations(joints: &mut [sys::HandJointLocationEXT]) -> sys::HandJointLocationsEXT {
    sys::HandJointLocationsEXT {
        ty: sys::HandJointLocationsEXT::TYPE,
        next: std::ptr::null_mut(),
        is_active: sys::FALSE,
        joint_count: joints.len() as u32,
        joint_locations: joints.as_mut_ptr(),
    }
}

/// 26 joint velocities preset to `flags` (tests check the layer overwrites them).
pub fn hand_velocities(flags: sys::SpaceVelocityFlags) -> Vec<sys::HandJointVelocityEXT> {
    vec![
        sys::HandJointVelocityEXT {
            velocity_flags: flags,
            linear_velocity: Default::default(),
            angular_velocity: Default::default()
        };
        26
    ]
}

/// The `XrHandJointVelocitiesEXT` over `vels`, claiming `joint_count` joints.
pub fn velocities_of(
    vels: &mut [sys::HandJointVelocityEXT],
    joint_count: u32,
) -> sys::HandJointVelocitiesEXT {
    sys::HandJointVelocitiesEXT {
        ty: sys::HandJointVelocitiesEXT::TYPE,
        next: std::ptr::null_mut(),
        joint_count,
        joint_velocities: vels.as_mut_ptr(),
    }
}

pub fn empty_hand_joints() -> Vec<sys::HandJointLocationEXT> {
    vec![
        sys::HandJointLocationEXT {
            location_flags: sys::SpaceLocationFlags::from_raw(0xff),
            pose: xrfusion_layer::convert::IDENTITY,
            radius: -1.0,
        };
        26
    ]
}

/// A stand-in hub's control side in `dir`: accepts consumers, welcomes them, and hands every
/// native hand and body they push to the returned channel (as their messages), until the stop
/// flag is set.
pub fn stand_in_hub(
    dir: &std::path::Path,
) -> (
    std::thread::JoinHandle<()>,
    std::sync::mpsc::Receiver<xrfusion_ipc::Message>,
    std::sync::Arc<std::sync::atomic::AtomicBool>,
) {
    use std::sync::atomic::Ordering;
    use xrfusion_ipc::Message;
    let listener = xrfusion_ipc::transport::Listener::bind(dir).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stopped = stop.clone();
    let t = std::thread::spawn(move || {
        let mut conns = Vec::new();
        while !stopped.load(Ordering::Relaxed) {
            if let Ok(Some(c)) = listener.accept() {
                c.set_read_timeout(Some(std::time::Duration::from_millis(1))).unwrap();
                conns.push(c);
            }
            let mut idle = true;
            conns.retain_mut(|c| loop {
                match c.recv() {
                    Ok(Some(Message::Hello { .. })) => {
                        let welcome = Message::Welcome {
                            protocol: xrfusion_ipc::PROTOCOL_VERSION,
                            consumer_id: 1,
                            snapshot_path: String::new(),
                            clock: "CLOCK_MONOTONIC".into(),
                        };
                        if c.send(&welcome).is_err() {
                            return false;
                        }
                    }
                    Ok(Some(m @ (Message::HandJoints { .. } | Message::BodyJoints { .. }))) => {
                        idle = false;
                        let _ = tx.send(m);
                    }
                    Ok(Some(_)) => idle = false,
                    Ok(None) => return true,
                    Err(_) => return false,
                }
            });
            if idle {
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
        }
    });
    (t, rx, stop)
}
