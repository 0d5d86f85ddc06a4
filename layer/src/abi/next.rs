//! The per-instance dispatch table: the next layer's (or the runtime's) entry points, resolved
//! once at instance creation through its `xrGetInstanceProcAddr`, never lazily on a hot path.

use openxr_sys as sys;
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;

/// The functions below us that the layer calls. `None` = the next layer did not resolve it.
#[derive(Clone, Copy, Debug)]
pub struct Next {
    pub get_instance_proc_addr: pfn::GetInstanceProcAddr,
    pub destroy_instance: Option<pfn::DestroyInstance>,
    pub get_instance_properties: Option<pfn::GetInstanceProperties>,
    pub get_system_properties: Option<pfn::GetSystemProperties>,
    pub create_session: Option<pfn::CreateSession>,
    pub destroy_session: Option<pfn::DestroySession>,
    pub create_reference_space: Option<pfn::CreateReferenceSpace>,
    pub destroy_space: Option<pfn::DestroySpace>,
    pub locate_space: Option<pfn::LocateSpace>,
    pub string_to_path: Option<pfn::StringToPath>,
    pub create_action_set: Option<pfn::CreateActionSet>,
    pub create_action: Option<pfn::CreateAction>,
    pub create_action_space: Option<pfn::CreateActionSpace>,
    pub suggest_interaction_profile_bindings: Option<pfn::SuggestInteractionProfileBindings>,
    pub attach_session_action_sets: Option<pfn::AttachSessionActionSets>,
    pub sync_actions: Option<pfn::SyncActions>,
    pub wait_frame: Option<pfn::WaitFrame>,
    pub begin_frame: Option<pfn::BeginFrame>,
    pub poll_event: Option<pfn::PollEvent>,
    pub convert_time_to_timespec: Option<pfn::ConvertTimeToTimespecTimeKHR>,
    pub convert_timespec_to_time: Option<pfn::ConvertTimespecTimeToTimeKHR>,
    /// The runtime's own XR_EXT_hand_tracking (resolved only when it was enabled).
    pub create_hand_tracker: Option<pfn::CreateHandTrackerEXT>,
    pub destroy_hand_tracker: Option<pfn::DestroyHandTrackerEXT>,
    pub locate_hand_joints: Option<pfn::LocateHandJointsEXT>,
    /// The runtime's own XR_FB_body_tracking (resolved only when it was enabled).
    pub create_body_tracker_fb: Option<pfn::CreateBodyTrackerFB>,
    pub destroy_body_tracker_fb: Option<pfn::DestroyBodyTrackerFB>,
    pub locate_body_joints_fb: Option<pfn::LocateBodyJointsFB>,
    pub get_body_skeleton_fb: Option<pfn::GetBodySkeletonFB>,
    /// The runtime's own XR_HTC_body_tracking and XR_BD_body_tracking (likewise).
    pub create_body_tracker_htc: Option<pfn::CreateBodyTrackerHTC>,
    pub destroy_body_tracker_htc: Option<pfn::DestroyBodyTrackerHTC>,
    pub locate_body_joints_htc: Option<pfn::LocateBodyJointsHTC>,
    pub create_body_tracker_bd: Option<pfn::CreateBodyTrackerBD>,
    pub destroy_body_tracker_bd: Option<pfn::DestroyBodyTrackerBD>,
    pub locate_body_joints_bd: Option<pfn::LocateBodyJointsBD>,
}

/// Resolves `name` (NUL-terminated) through `gipa` as the function type `T`.
///
/// # Safety
/// `gipa` must be a valid `xrGetInstanceProcAddr`, `instance` a handle it accepts, and `T` the
/// function-pointer type of `name`.
pub unsafe fn resolve<T: Copy>(
    gipa: pfn::GetInstanceProcAddr,
    instance: sys::Instance,
    name: &[u8],
) -> Option<T> {
    debug_assert_eq!(name.last(), Some(&0));
    debug_assert_eq!(std::mem::size_of::<T>(), std::mem::size_of::<pfn::VoidFunction>());
    let mut f: Option<pfn::VoidFunction> = None;
    // SAFETY: the caller guarantees gipa and instance; name is NUL-terminated and `f` is a
    // valid out-pointer for the call's duration.
    let r = unsafe { gipa(instance, name.as_ptr().cast(), &mut f) };
    match f {
        // SAFETY: `T` is the function-pointer type of `name` (caller), the same size as the
        // generic function pointer the next layer returned for it.
        Some(f) if r == sys::Result::SUCCESS => Some(unsafe { std::mem::transmute_copy(&f) }),
        _ => None,
    }
}

impl Next {
    /// Fills the table for `instance`.
    ///
    /// # Safety
    /// `gipa` must be the next layer's `xrGetInstanceProcAddr` and `instance` the instance it
    /// just created.
    pub unsafe fn load(gipa: pfn::GetInstanceProcAddr, instance: sys::Instance) -> Next {
        macro_rules! get {
            ($name:literal) => {
                // SAFETY: forwarded from this function's contract; each field's type is the
                // pfn type of the name it is loaded with.
                unsafe { resolve(gipa, instance, concat!($name, "\0").as_bytes()) }
            };
        }
        Next {
            get_instance_proc_addr: gipa,
            destroy_instance: get!("xrDestroyInstance"),
            get_instance_properties: get!("xrGetInstanceProperties"),
            get_system_properties: get!("xrGetSystemProperties"),
            create_session: get!("xrCreateSession"),
            destroy_session: get!("xrDestroySession"),
            create_reference_space: get!("xrCreateReferenceSpace"),
            destroy_space: get!("xrDestroySpace"),
            locate_space: get!("xrLocateSpace"),
            string_to_path: get!("xrStringToPath"),
            create_action_set: get!("xrCreateActionSet"),
            create_action: get!("xrCreateAction"),
            create_action_space: get!("xrCreateActionSpace"),
            suggest_interaction_profile_bindings: get!("xrSuggestInteractionProfileBindings"),
            attach_session_action_sets: get!("xrAttachSessionActionSets"),
            sync_actions: get!("xrSyncActions"),
            wait_frame: get!("xrWaitFrame"),
            begin_frame: get!("xrBeginFrame"),
            poll_event: get!("xrPollEvent"),
            convert_time_to_timespec: get!("xrConvertTimeToTimespecTimeKHR"),
            convert_timespec_to_time: get!("xrConvertTimespecTimeToTimeKHR"),
            create_hand_tracker: get!("xrCreateHandTrackerEXT"),
            destroy_hand_tracker: get!("xrDestroyHandTrackerEXT"),
            locate_hand_joints: get!("xrLocateHandJointsEXT"),
            create_body_tracker_fb: get!("xrCreateBodyTrackerFB"),
            destroy_body_tracker_fb: get!("xrDestroyBodyTrackerFB"),
            locate_body_joints_fb: get!("xrLocateBodyJointsFB"),
            get_body_skeleton_fb: get!("xrGetBodySkeletonFB"),
            create_body_tracker_htc: get!("xrCreateBodyTrackerHTC"),
            destroy_body_tracker_htc: get!("xrDestroyBodyTrackerHTC"),
            locate_body_joints_htc: get!("xrLocateBodyJointsHTC"),
            create_body_tracker_bd: get!("xrCreateBodyTrackerBD"),
            destroy_body_tracker_bd: get!("xrDestroyBodyTrackerBD"),
            locate_body_joints_bd: get!("xrLocateBodyJointsBD"),
        }
    }
}
