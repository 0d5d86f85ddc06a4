//! The layer's bookkeeping: per-instance, per-session and per-tracker state in global maps
//! keyed by handle. Locks are held only to look an entry up and clone its `Arc`, never while
//! calling down the chain (other layers may re-enter). The loader allows one instance at a
//! time, but tests (and apps that recreate their instance) have several in turn or at once.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, LazyLock, Mutex, RwLock};

use openxr_sys as sys;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_engine::skeleton::joint_sets::JointSet;
use xrfusion_engine::skeleton::Side;

use crate::abi::next::Next;
use crate::ext::{Ext, ExtPlan};
use crate::hub::HubLink;
use crate::joints::Proportions;

/// The layer's action set and pose action on one instance (created on first need).
#[derive(Clone, Copy, Debug)]
pub struct LayerActions {
    pub set: sys::ActionSet,
    pub grip: sys::Action,
    /// `/user/hand/left`, `/user/hand/right`.
    pub hands: [sys::Path; 2],
    /// Profiles we suggest bindings for, with the two grip-pose binding paths of each.
    pub profiles: [(sys::Path, [sys::Path; 2]); PROFILES.len()],
}

/// Interaction profiles known to have `/user/hand/{left,right}/input/grip/pose`; the layer adds
/// its bindings only to these (a binding a profile lacks would fail the app's whole call). The
/// first [`CORE_PROFILES`] are core OpenXR 1.0; the rest need an extension, so the layer only
/// appends to an app's own suggestion for them, never suggests them alone.
pub const PROFILES: [&str; 9] = [
    "/interaction_profiles/khr/simple_controller",
    "/interaction_profiles/oculus/touch_controller",
    "/interaction_profiles/valve/index_controller",
    "/interaction_profiles/htc/vive_controller",
    "/interaction_profiles/microsoft/motion_controller",
    "/interaction_profiles/meta/touch_controller_plus",
    "/interaction_profiles/htc/vive_cosmos_controller",
    "/interaction_profiles/htc/vive_focus3_controller",
    "/interaction_profiles/bytedance/pico4_controller",
];

/// How many of [`PROFILES`] are core OpenXR 1.0 profiles.
pub const CORE_PROFILES: usize = 5;

/// One instance.
#[derive(Debug)]
pub struct InstanceState {
    pub handle: sys::Instance,
    pub next: Next,
    pub plan: ExtPlan,
    /// Set after a caught panic: every hook forwards untouched, emulated joints are inactive.
    pub bypass: AtomicBool,
    pub hub: HubLink,
    pub runtime_name: String,
    pub actions: Mutex<Option<LayerActions>>,
    /// Profiles the app suggested bindings for (raw paths).
    pub app_profiles: Mutex<Vec<u64>>,
    /// Test hook: the name of a hook that panics on its next call (see [`crate::testing`]).
    pub panic_in: Mutex<Option<String>>,
    pub panic_armed: AtomicBool,
}

impl InstanceState {
    pub fn bypassed(&self) -> bool {
        self.bypass.load(Ordering::Relaxed)
    }

    pub fn ext_enabled(&self, e: Ext) -> bool {
        self.plan.enabled.contains(e)
    }

    /// Panics if a test armed a panic for `hook`.
    pub fn maybe_test_panic(&self, hook: &str) {
        if self.panic_armed.load(Ordering::Relaxed) {
            let mut p = self.panic_in.lock().unwrap_or_else(|e| e.into_inner());
            if p.as_deref() == Some(hook) {
                *p = None;
                self.panic_armed.store(false, Ordering::Relaxed);
                panic!("test panic in {hook}");
            }
        }
    }

    pub fn actions(&self) -> Option<LayerActions> {
        *self.actions.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// How the session's action sets stand.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default)]
pub enum Attach {
    /// Nothing attached yet.
    #[default]
    None,
    /// The app attached its sets with ours appended: ours rides on the app's syncs.
    WithApp,
    /// The app attached without ours (we could not add it).
    AppOnly,
    /// The app never attached by its first frame: we attached ours alone and sync it.
    LayerAlone,
}

/// One session.
#[derive(Debug)]
pub struct SessionState {
    pub handle: sys::Session,
    pub instance: Arc<InstanceState>,
    /// The layer's own STAGE space (LOCAL if the runtime has no stage), for joint base spaces.
    pub stage: sys::Space,
    pub view: sys::Space,
    pub attach: Mutex<Attach>,
    /// The grip action spaces (left, right), created after attach.
    pub grips: Mutex<Option<[sys::Space; 2]>>,
    pub frames: AtomicU64,
    /// The session is FOCUSED (from the app's `xrPollEvent`): joints are only reported to a
    /// focused app, as runtimes do with their own hand tracking.
    pub focused: AtomicBool,
}

impl SessionState {
    pub fn attach(&self) -> Attach {
        *self.attach.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// What a tracker tracks.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum TrackerKind {
    Hand(Side),
    /// FB trackers, with their joint set (FbBody or MetaFullBody).
    Fb(JointSet),
    Htc,
    /// BD trackers, with their joint count (16 or 24).
    Bd(usize),
}

impl TrackerKind {
    fn tag(self) -> u64 {
        match self {
            TrackerKind::Hand(_) => 1,
            TrackerKind::Fb(_) => 2,
            TrackerKind::Htc => 3,
            TrackerKind::Bd(_) => 4,
        }
    }
}

/// One emulated tracker.
#[derive(Debug)]
pub struct TrackerState {
    pub kind: TrackerKind,
    pub session: Arc<SessionState>,
    /// XR_EXT_hand_tracking_data_source's requested sources (raw values), if given.
    pub data_sources: Option<Vec<i32>>,
    /// A body tracker's skeleton scale and generation (unused by hand trackers).
    pub proportions: Mutex<Proportions>,
}

impl TrackerState {
    pub fn new(
        kind: TrackerKind,
        session: Arc<SessionState>,
        data_sources: Option<Vec<i32>>,
    ) -> Self {
        TrackerState { kind, session, data_sources, proportions: Mutex::default() }
    }

    /// Takes in the proportions of `sk` and returns the tracker's current ones.
    pub fn proportions(&self, sk: Option<&xrfusion_engine::pipeline::Skeleton>) -> Proportions {
        self.proportions.lock().unwrap_or_else(|e| e.into_inner()).observe(sk)
    }

    /// Takes in a standing eye height (`joints::standing_eye_height`, if there is a body) and
    /// returns the tracker's current proportions.
    pub fn proportions_of_height(&self, height: Option<f64>) -> Proportions {
        self.proportions.lock().unwrap_or_else(|e| e.into_inner()).observe_height(height)
    }
}

/// One of the runtime's own hand trackers (native XR_EXT_hand_tracking), keyed by its handle.
#[derive(Debug)]
pub struct NativeHandTracker {
    pub side: Side,
    pub session: Arc<SessionState>,
}

/// One of the runtime's own body trackers (FB, META, HTC or BD), keyed by its handle.
#[derive(Debug)]
pub struct NativeBodyTracker {
    /// The hub's joint set its bodies are pushed as.
    pub set: xrfusion_ipc::BodyJointSet,
    /// How many joints the app's tracker has: the set's first ones (all of them but for BD's
    /// 16-joint set, whose bodies are pushed with the arms not valid).
    pub joints: usize,
    pub session: Arc<SessionState>,
}

type Map<T> = LazyLock<RwLock<HashMap<u64, Arc<T>>>>;

static INSTANCES: Map<InstanceState> = LazyLock::new(Default::default);
static SESSIONS: Map<SessionState> = LazyLock::new(Default::default);
static TRACKERS: Map<TrackerState> = LazyLock::new(Default::default);
static NATIVE_HANDS: Map<NativeHandTracker> = LazyLock::new(Default::default);
static NATIVE_BODIES: Map<NativeBodyTracker> = LazyLock::new(Default::default);
static NEXT_HANDLE: AtomicU64 = AtomicU64::new(1);
/// The next gipa of the newest instance: lets `xrEnumerateInstanceExtensionProperties` asked
/// through us with a NULL instance call down.
static LAST_NEXT_GIPA: Mutex<Option<sys::pfn::GetInstanceProcAddr>> = Mutex::new(None);

fn get<T>(m: &Map<T>, k: u64) -> Option<Arc<T>> {
    m.read().unwrap_or_else(|e| e.into_inner()).get(&k).cloned()
}

pub fn instance(h: sys::Instance) -> Option<Arc<InstanceState>> {
    get(&INSTANCES, h.into_raw())
}
pub fn session(h: sys::Session) -> Option<Arc<SessionState>> {
    get(&SESSIONS, h.into_raw())
}

/// Some live instance (the loader allows one at a time): whose dispatch table forwards calls
/// on a session the layer failed to register, so that failure never reaches the app.
pub fn any_instance() -> Option<Arc<InstanceState>> {
    INSTANCES.read().unwrap_or_else(|e| e.into_inner()).values().next().cloned()
}

/// The tracker behind `raw` if it has the kind `tag_of` expects.
pub fn tracker(raw: u64, tag_of: TrackerKind) -> Option<Arc<TrackerState>> {
    get(&TRACKERS, raw).filter(|t| t.kind.tag() == tag_of.tag())
}

pub fn add_instance(s: InstanceState) -> Arc<InstanceState> {
    *LAST_NEXT_GIPA.lock().unwrap_or_else(|e| e.into_inner()) = Some(s.next.get_instance_proc_addr);
    let s = Arc::new(s);
    INSTANCES.write().unwrap_or_else(|e| e.into_inner()).insert(s.handle.into_raw(), s.clone());
    s
}

pub fn last_next_gipa() -> Option<sys::pfn::GetInstanceProcAddr> {
    *LAST_NEXT_GIPA.lock().unwrap_or_else(|e| e.into_inner())
}

/// Removes an instance and everything under it; returns its sessions (to release their spaces).
pub fn remove_instance(h: sys::Instance) -> Vec<Arc<SessionState>> {
    {
        let mut m = INSTANCES.write().unwrap_or_else(|e| e.into_inner());
        m.remove(&h.into_raw());
        if m.is_empty() {
            // The loader may unload the layers below once their last instance is gone.
            *LAST_NEXT_GIPA.lock().unwrap_or_else(|e| e.into_inner()) = None;
        }
    }
    let sessions: Vec<_> = {
        let mut m = SESSIONS.write().unwrap_or_else(|e| e.into_inner());
        let keys: Vec<u64> =
            m.iter().filter(|(_, s)| s.instance.handle == h).map(|(k, _)| *k).collect();
        keys.iter().filter_map(|k| m.remove(k)).collect()
    };
    for s in &sessions {
        remove_trackers_of(s.handle);
    }
    sessions
}

pub fn add_session(s: SessionState) -> Arc<SessionState> {
    let s = Arc::new(s);
    SESSIONS.write().unwrap_or_else(|e| e.into_inner()).insert(s.handle.into_raw(), s.clone());
    s
}

pub fn remove_session(h: sys::Session) -> Option<Arc<SessionState>> {
    let s = SESSIONS.write().unwrap_or_else(|e| e.into_inner()).remove(&h.into_raw());
    remove_trackers_of(h);
    s
}

fn remove_trackers_of(h: sys::Session) {
    TRACKERS.write().unwrap_or_else(|e| e.into_inner()).retain(|_, t| t.session.handle != h);
    NATIVE_HANDS.write().unwrap_or_else(|e| e.into_inner()).retain(|_, t| t.session.handle != h);
    NATIVE_BODIES.write().unwrap_or_else(|e| e.into_inner()).retain(|_, t| t.session.handle != h);
}

pub fn add_native_body(raw: u64, t: NativeBodyTracker) {
    NATIVE_BODIES.write().unwrap_or_else(|e| e.into_inner()).insert(raw, Arc::new(t));
}

pub fn native_body(raw: u64) -> Option<Arc<NativeBodyTracker>> {
    get(&NATIVE_BODIES, raw)
}

pub fn remove_native_body(raw: u64) {
    NATIVE_BODIES.write().unwrap_or_else(|e| e.into_inner()).remove(&raw);
}

pub fn add_native_hand(raw: u64, t: NativeHandTracker) {
    NATIVE_HANDS.write().unwrap_or_else(|e| e.into_inner()).insert(raw, Arc::new(t));
}

pub fn native_hand(raw: u64) -> Option<Arc<NativeHandTracker>> {
    get(&NATIVE_HANDS, raw)
}

pub fn remove_native_hand(raw: u64) {
    NATIVE_HANDS.write().unwrap_or_else(|e| e.into_inner()).remove(&raw);
}

/// Registers a tracker and returns its new handle: unique, non-zero, never reused, with the
/// kind in the top byte.
pub fn add_tracker(t: TrackerState) -> u64 {
    let raw = (0xf5u64 << 56) | (t.kind.tag() << 48) | NEXT_HANDLE.fetch_add(1, Ordering::Relaxed);
    TRACKERS.write().unwrap_or_else(|e| e.into_inner()).insert(raw, Arc::new(t));
    raw
}

/// Removes a tracker of the given kind; `false` if there is none (a bad or destroyed handle).
pub fn remove_tracker(raw: u64, tag_of: TrackerKind) -> bool {
    let mut m = TRACKERS.write().unwrap_or_else(|e| e.into_inner());
    match m.get(&raw) {
        Some(t) if t.kind.tag() == tag_of.tag() => {
            m.remove(&raw);
            true
        }
        _ => false,
    }
}
