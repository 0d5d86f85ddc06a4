//! The extensions the layer adds when the runtime lacks them, and what an instance ended up
//! with: which the app enabled, which the layer emulates, which the runtime serves natively.

use openxr_sys as sys;

/// An extension the layer can emulate.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum Ext {
    HandTracking,
    HandTrackingDataSource,
    FbBody,
    MetaFullBody,
    HtcBody,
    BdBody,
}

impl Ext {
    pub const ALL: [Ext; 6] = [
        Ext::HandTracking,
        Ext::HandTrackingDataSource,
        Ext::FbBody,
        Ext::MetaFullBody,
        Ext::HtcBody,
        Ext::BdBody,
    ];

    /// The registry name, without the NUL.
    pub fn name(self) -> &'static str {
        let b = match self {
            Ext::HandTracking => sys::EXT_HAND_TRACKING_EXTENSION_NAME,
            Ext::HandTrackingDataSource => sys::EXT_HAND_TRACKING_DATA_SOURCE_EXTENSION_NAME,
            Ext::FbBody => sys::FB_BODY_TRACKING_EXTENSION_NAME,
            Ext::MetaFullBody => sys::META_BODY_TRACKING_FULL_BODY_EXTENSION_NAME,
            Ext::HtcBody => sys::HTC_BODY_TRACKING_EXTENSION_NAME,
            Ext::BdBody => sys::BD_BODY_TRACKING_EXTENSION_NAME,
        };
        // The constants are NUL-terminated ASCII.
        std::str::from_utf8(&b[..b.len() - 1]).unwrap_or("")
    }

    /// The spec version the layer implements.
    pub fn version(self) -> u32 {
        match self {
            Ext::HandTracking => 4,
            _ => 1,
        }
    }

    pub fn from_name(name: &str) -> Option<Ext> {
        Ext::ALL.into_iter().find(|e| e.name() == name)
    }

    fn bit(self) -> u8 {
        1 << self as u8
    }
}

/// A small set of [`Ext`].
#[derive(Clone, Copy, PartialEq, Eq, Default, Debug)]
pub struct ExtSet(u8);

impl ExtSet {
    pub fn all() -> ExtSet {
        ExtSet(Ext::ALL.iter().fold(0, |a, e| a | e.bit()))
    }
    pub fn contains(self, e: Ext) -> bool {
        self.0 & e.bit() != 0
    }
    pub fn insert(&mut self, e: Ext) {
        self.0 |= e.bit();
    }
    pub fn remove(&mut self, e: Ext) {
        self.0 &= !e.bit();
    }
    pub fn iter(self) -> impl Iterator<Item = Ext> {
        Ext::ALL.into_iter().filter(move |e| self.contains(*e))
    }
}

/// What the layer decided for one instance at creation.
#[derive(Clone, Debug, Default)]
pub struct ExtPlan {
    /// Emulated by the layer (the runtime lacks them): stripped from the create info.
    pub emulated: ExtSet,
    /// Emulated and enabled by the app: their functions are handed out.
    pub enabled: ExtSet,
    /// The runtime has XR_EXT_hand_tracking and the app enabled it: calls go down to it, and
    /// the layer feeds and answers from the hub on top (`abi::native`).
    pub native_hand_tracking: bool,
    /// The same for XR_FB_body_tracking (its trackers of either FB joint set).
    pub native_fb_body: bool,
    /// XR_HTC_body_tracking / XR_BD_body_tracking natively: forwarded, located bodies pushed to
    /// the hub and answered with the fused body like FB's.
    pub native_htc_body: bool,
    pub native_bd_body: bool,
    /// XR_KHR_convert_timespec_time is enabled on the runtime (by the app or added by us).
    pub timespec: bool,
    /// The extension names sent down, in order.
    pub down: Vec<String>,
}

/// Decides the plan from the app's requested names and the runtime's extension list (`None`
/// when the runtime's list could not be read: then everything is emulated and nothing added).
pub fn plan(requested: &[String], runtime: Option<&[String]>) -> ExtPlan {
    let has = |n: &str| runtime.is_some_and(|r| r.iter().any(|x| x == n));
    let mut p = ExtPlan::default();
    for e in Ext::ALL {
        if !has(e.name()) {
            p.emulated.insert(e);
        }
    }
    // The data-source extension decorates the hand tracking it comes with: an app asking for it
    // from a runtime with native hands but without data sources gets both emulated (never the
    // layer's structs on the runtime's trackers); otherwise native hands keep it native.
    let wants_source = requested.iter().any(|n| n == Ext::HandTrackingDataSource.name());
    if p.emulated.contains(Ext::HandTrackingDataSource) && wants_source {
        p.emulated.insert(Ext::HandTracking);
    }
    if !p.emulated.contains(Ext::HandTracking) {
        p.emulated.remove(Ext::HandTrackingDataSource);
    }
    for name in requested {
        match Ext::from_name(name) {
            Some(e) if p.emulated.contains(e) => p.enabled.insert(e),
            _ => {
                if !p.down.contains(name) {
                    p.down.push(name.clone());
                }
            }
        }
    }
    p.native_hand_tracking = !p.emulated.contains(Ext::HandTracking)
        && requested.iter().any(|n| n == Ext::HandTracking.name());
    let native = |e: Ext| !p.emulated.contains(e) && requested.iter().any(|n| n == e.name());
    (p.native_fb_body, p.native_htc_body, p.native_bd_body) =
        (native(Ext::FbBody), native(Ext::HtcBody), native(Ext::BdBody));
    let timespec = "XR_KHR_convert_timespec_time";
    if !p.down.iter().any(|n| n == timespec) && has(timespec) {
        p.down.push(timespec.into());
    }
    p.timespec = p.down.iter().any(|n| n == timespec);
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn names_round_trip() {
        for e in Ext::ALL {
            assert_eq!(Ext::from_name(e.name()), Some(e));
            assert!(e.name().starts_with("XR_"));
        }
        assert_eq!(Ext::HandTracking.name(), "XR_EXT_hand_tracking");
    }

    #[test]
    fn strips_emulated_and_adds_timespec() {
        let p = plan(
            &s(&["XR_KHR_vulkan_enable2", "XR_EXT_hand_tracking", "XR_FB_body_tracking"]),
            Some(&s(&["XR_KHR_vulkan_enable2", "XR_KHR_convert_timespec_time"])),
        );
        assert_eq!(p.down, s(&["XR_KHR_vulkan_enable2", "XR_KHR_convert_timespec_time"]));
        assert!(p.enabled.contains(Ext::HandTracking) && p.enabled.contains(Ext::FbBody));
        assert!(!p.enabled.contains(Ext::HtcBody));
        assert!(p.timespec && !p.native_hand_tracking);
    }

    #[test]
    fn native_fb_body_tracking_passes_through() {
        let p = plan(&s(&["XR_FB_body_tracking"]), Some(&s(&["XR_FB_body_tracking"])));
        assert!(p.native_fb_body && !p.emulated.contains(Ext::FbBody));
        assert_eq!(p.down, s(&["XR_FB_body_tracking"]));
        // Emulated when the runtime lacks it; not native when the app did not ask.
        assert!(!plan(&s(&["XR_FB_body_tracking"]), Some(&[])).native_fb_body);
        assert!(!plan(&[], Some(&s(&["XR_FB_body_tracking"]))).native_fb_body);
        let both = s(&["XR_HTC_body_tracking", "XR_BD_body_tracking"]);
        let p = plan(&both, Some(&both));
        assert!(p.native_htc_body && p.native_bd_body && !p.native_fb_body);
    }

    #[test]
    fn native_hand_tracking_passes_through() {
        let p = plan(&s(&["XR_EXT_hand_tracking"]), Some(&s(&["XR_EXT_hand_tracking"])));
        assert!(p.native_hand_tracking);
        assert!(!p.emulated.contains(Ext::HandTracking));
        assert!(!p.emulated.contains(Ext::HandTrackingDataSource));
        assert_eq!(p.down, s(&["XR_EXT_hand_tracking"]));
        assert!(!p.timespec);
        // Native hands and native data sources: both pass through.
        let both = s(&["XR_EXT_hand_tracking", "XR_EXT_hand_tracking_data_source"]);
        let p = plan(&both, Some(&both));
        assert!(p.native_hand_tracking && p.down == both && p.enabled == ExtSet::default());
    }

    #[test]
    fn data_source_on_native_hands_without_it_emulates_both() {
        let p = plan(
            &s(&["XR_EXT_hand_tracking", "XR_EXT_hand_tracking_data_source"]),
            Some(&s(&["XR_EXT_hand_tracking"])),
        );
        assert!(!p.native_hand_tracking);
        assert!(p.enabled.contains(Ext::HandTracking));
        assert!(p.enabled.contains(Ext::HandTrackingDataSource));
        assert!(p.down.is_empty());
    }

    #[test]
    fn unknown_runtime_list_emulates_all() {
        let p = plan(&s(&["XR_BD_body_tracking", "XR_BD_body_tracking"]), None);
        assert_eq!(p.emulated, ExtSet::all());
        assert!(p.enabled.contains(Ext::BdBody));
        assert!(p.down.is_empty());
    }
}
