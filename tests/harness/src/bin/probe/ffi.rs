//! The probe's raw OpenXR calls: loading the loader, the headless session, the body-tracking
//! extensions through their `xrGetInstanceProcAddr`-loaded function tables
//! (`Instance::exts()`), and a deliberately invalid call for the validation-layer check.
#![allow(unsafe_code)]

use std::path::Path;

use openxr as xr;
use openxr::sys;
use openxr::sys::Handle as _;

/// The Khronos loader built into the binary (`openxr` feature `static`).
pub fn static_entry() -> xr::Entry {
    xr::Entry::linked()
}

/// A loader library opened at run time.
pub fn load_entry(path: &Path) -> Result<xr::Entry, String> {
    // SAFETY: loading an OpenXR loader library runs its initialisers; it is a trusted system
    // library named by the caller.
    unsafe { xr::Entry::load_from(path) }.map_err(|e| format!("{}: {e}", path.display()))
}

/// A headless session (XR_MND_headless must be enabled).
pub fn headless_session(
    instance: &xr::Instance,
    system: xr::SystemId,
) -> xr::Result<(xr::Session<xr::Headless>, xr::FrameWaiter, xr::FrameStream<xr::Headless>)> {
    // SAFETY: a headless session needs no graphics handles.
    unsafe { instance.create_session::<xr::Headless>(system, &xr::headless::SessionCreateInfo {}) }
}

/// Which body joint set a tracker serves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyKind {
    Fb,
    Meta,
    Htc,
    Bd,
}

impl BodyKind {
    pub fn joint_count(self) -> usize {
        match self {
            BodyKind::Fb => 70,
            BodyKind::Meta => 84,
            BodyKind::Htc => 26,
            BodyKind::Bd => 24,
        }
    }
}

/// A body tracker of any of the four extensions.
#[derive(Debug)]
pub struct BodyTracker {
    kind: BodyKind,
    raw: u64,
}

fn cvt(r: sys::Result) -> xr::Result<sys::Result> {
    if r.into_raw() >= 0 {
        Ok(r)
    } else {
        Err(r)
    }
}

impl BodyTracker {
    /// Creates a tracker; the extension must be enabled (its table loaded).
    pub fn create<G: xr::Graphics>(
        session: &xr::Session<G>,
        instance: &xr::Instance,
        kind: BodyKind,
    ) -> xr::Result<BodyTracker> {
        let e = instance.exts();
        let s = session.as_raw();
        let raw;
        // SAFETY: each branch calls the create function of an enabled extension (the table is
        // `Some` only then) with a valid session, a valid create info and a writable handle.
        unsafe {
            match kind {
                BodyKind::Fb | BodyKind::Meta => {
                    let fp = e
                        .fb_body_tracking
                        .as_ref()
                        .ok_or(sys::Result::ERROR_EXTENSION_NOT_PRESENT)?;
                    let set = if kind == BodyKind::Fb {
                        sys::BodyJointSetFB::DEFAULT
                    } else {
                        sys::BodyJointSetFB::from_raw(1_000_274_000)
                    };
                    let info = sys::BodyTrackerCreateInfoFB {
                        ty: sys::BodyTrackerCreateInfoFB::TYPE,
                        next: std::ptr::null(),
                        body_joint_set: set,
                    };
                    let mut h = sys::BodyTrackerFB::NULL;
                    cvt((fp.create_body_tracker)(s, &info, &mut h))?;
                    raw = h.into_raw();
                }
                BodyKind::Htc => {
                    let fp = e
                        .htc_body_tracking
                        .as_ref()
                        .ok_or(sys::Result::ERROR_EXTENSION_NOT_PRESENT)?;
                    let info = sys::BodyTrackerCreateInfoHTC {
                        ty: sys::BodyTrackerCreateInfoHTC::TYPE,
                        next: std::ptr::null(),
                        body_joint_set: sys::BodyJointSetHTC::FULL,
                    };
                    let mut h = sys::BodyTrackerHTC::NULL;
                    cvt((fp.create_body_tracker)(s, &info, &mut h))?;
                    raw = h.into_raw();
                }
                BodyKind::Bd => {
                    let fp = e
                        .bd_body_tracking
                        .as_ref()
                        .ok_or(sys::Result::ERROR_EXTENSION_NOT_PRESENT)?;
                    let info = sys::BodyTrackerCreateInfoBD {
                        ty: sys::BodyTrackerCreateInfoBD::TYPE,
                        next: std::ptr::null(),
                        joint_set: sys::BodyJointSetBD::FULL_BODY_JOINTS,
                    };
                    let mut h = sys::BodyTrackerBD::NULL;
                    cvt((fp.create_body_tracker)(s, &info, &mut h))?;
                    raw = h.into_raw();
                }
            }
        }
        Ok(BodyTracker { kind, raw })
    }

    /// Locates every joint in `base` at `time`: `(isActive, [(flags, pose)])`.
    pub fn locate(
        &self,
        instance: &xr::Instance,
        base: &xr::Space,
        time: xr::Time,
    ) -> xr::Result<(bool, Vec<(u64, sys::Posef)>)> {
        let e = instance.exts();
        let n = self.kind.joint_count();
        let zero = sys::Posef::IDENTITY;
        // SAFETY: the tracker was created by this extension; arrays have exactly `n` elements
        // and the structs name that count.
        unsafe {
            match self.kind {
                BodyKind::Fb | BodyKind::Meta => {
                    let fp = e
                        .fb_body_tracking
                        .as_ref()
                        .ok_or(sys::Result::ERROR_EXTENSION_NOT_PRESENT)?;
                    let info = sys::BodyJointsLocateInfoFB {
                        ty: sys::BodyJointsLocateInfoFB::TYPE,
                        next: std::ptr::null(),
                        base_space: base.as_raw(),
                        time,
                    };
                    let mut joints = vec![
                        sys::BodyJointLocationFB {
                            location_flags: sys::SpaceLocationFlags::EMPTY,
                            pose: zero
                        };
                        n
                    ];
                    let mut out = sys::BodyJointLocationsFB {
                        ty: sys::BodyJointLocationsFB::TYPE,
                        next: std::ptr::null_mut(),
                        is_active: sys::FALSE,
                        confidence: 0.0,
                        joint_count: n as u32,
                        joint_locations: joints.as_mut_ptr(),
                        skeleton_changed_count: 0,
                        time: sys::Time::from_nanos(0),
                    };
                    cvt((fp.locate_body_joints)(
                        sys::BodyTrackerFB::from_raw(self.raw),
                        &info,
                        &mut out,
                    ))?;
                    Ok((
                        out.is_active.into(),
                        joints.iter().map(|j| (j.location_flags.into_raw(), j.pose)).collect(),
                    ))
                }
                BodyKind::Htc => {
                    let fp = e
                        .htc_body_tracking
                        .as_ref()
                        .ok_or(sys::Result::ERROR_EXTENSION_NOT_PRESENT)?;
                    let info = sys::BodyJointsLocateInfoHTC {
                        ty: sys::BodyJointsLocateInfoHTC::TYPE,
                        next: std::ptr::null(),
                        base_space: base.as_raw(),
                        time,
                    };
                    let mut joints = vec![
                        sys::BodyJointLocationHTC {
                            location_flags: sys::SpaceLocationFlags::EMPTY,
                            pose: zero
                        };
                        n
                    ];
                    let mut out = sys::BodyJointLocationsHTC {
                        ty: sys::BodyJointLocationsHTC::TYPE,
                        next: std::ptr::null_mut(),
                        combined_location_flags: sys::SpaceLocationFlags::EMPTY,
                        confidence_level: sys::BodyJointConfidenceHTC::NONE,
                        joint_location_count: n as u32,
                        joint_locations: joints.as_mut_ptr(),
                        skeleton_generation_id: 0,
                    };
                    cvt((fp.locate_body_joints)(
                        sys::BodyTrackerHTC::from_raw(self.raw),
                        &info,
                        &mut out,
                    ))?;
                    let active = out.combined_location_flags.into_raw() & 0b11 == 0b11;
                    Ok((
                        active,
                        joints.iter().map(|j| (j.location_flags.into_raw(), j.pose)).collect(),
                    ))
                }
                BodyKind::Bd => {
                    let fp = e
                        .bd_body_tracking
                        .as_ref()
                        .ok_or(sys::Result::ERROR_EXTENSION_NOT_PRESENT)?;
                    let info = sys::BodyJointsLocateInfoBD {
                        ty: sys::BodyJointsLocateInfoBD::TYPE,
                        next: std::ptr::null(),
                        base_space: base.as_raw(),
                        time,
                    };
                    let mut joints = vec![
                        sys::BodyJointLocationBD {
                            location_flags: sys::SpaceLocationFlags::EMPTY,
                            pose: zero
                        };
                        n
                    ];
                    let mut out = sys::BodyJointLocationsBD {
                        ty: sys::BodyJointLocationsBD::TYPE,
                        next: std::ptr::null_mut(),
                        all_joint_poses_tracked: sys::FALSE,
                        joint_location_count: n as u32,
                        joint_locations: joints.as_mut_ptr(),
                    };
                    cvt((fp.locate_body_joints)(
                        sys::BodyTrackerBD::from_raw(self.raw),
                        &info,
                        &mut out,
                    ))?;
                    let active = joints.iter().any(|j| j.location_flags.into_raw() & 0b11 == 0b11);
                    Ok((
                        active,
                        joints.iter().map(|j| (j.location_flags.into_raw(), j.pose)).collect(),
                    ))
                }
            }
        }
    }

    /// Destroys the tracker.
    pub fn destroy(self, instance: &xr::Instance) -> xr::Result<()> {
        let e = instance.exts();
        // SAFETY: the tracker was created by this extension and is destroyed once.
        unsafe {
            match self.kind {
                BodyKind::Fb | BodyKind::Meta => {
                    if let Some(fp) = &e.fb_body_tracking {
                        cvt((fp.destroy_body_tracker)(sys::BodyTrackerFB::from_raw(self.raw)))?;
                    }
                }
                BodyKind::Htc => {
                    if let Some(fp) = &e.htc_body_tracking {
                        cvt((fp.destroy_body_tracker)(sys::BodyTrackerHTC::from_raw(self.raw)))?;
                    }
                }
                BodyKind::Bd => {
                    if let Some(fp) = &e.bd_body_tracking {
                        cvt((fp.destroy_body_tracker)(sys::BodyTrackerBD::from_raw(self.raw)))?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// Calls `xrLocateSpace` with an output struct of the wrong type (an `XrSpaceVelocity` where an
/// `XrSpaceLocation` belongs): the core validation layer must report it. Returns the result.
pub fn provoke_validation_error(
    instance: &xr::Instance,
    space: &xr::Space,
    time: xr::Time,
) -> sys::Result {
    let mut v = sys::SpaceLocation {
        ty: sys::StructureType::SPACE_VELOCITY,
        next: std::ptr::null_mut(),
        location_flags: sys::SpaceLocationFlags::EMPTY,
        pose: sys::Posef::IDENTITY,
    };
    // SAFETY: valid handles and a writable struct; only its `type` is wrong, on purpose.
    unsafe { (instance.fp().locate_space)(space.as_raw(), space.as_raw(), time, &mut v) }
}
