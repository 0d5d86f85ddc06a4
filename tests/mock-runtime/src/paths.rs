//! Semantic paths: the well-formedness rules of `xrStringToPath` and the interaction profiles the
//! mock accepts in `xrSuggestInteractionProfileBindings`, with their input and output paths.

/// The top-level user paths the mock knows (valid subaction paths).
pub const TOP_LEVEL: [&str; 4] =
    ["/user/hand/left", "/user/hand/right", "/user/head", "/user/gamepad"];

pub const SIMPLE: &str = "/interaction_profiles/khr/simple_controller";
pub const TOUCH: &str = "/interaction_profiles/oculus/touch_controller";
pub const VIVE: &str = "/interaction_profiles/htc/vive_controller";
pub const INDEX: &str = "/interaction_profiles/valve/index_controller";
pub const MICROSOFT: &str = "/interaction_profiles/microsoft/motion_controller";

/// Profiles in the order the mock prefers them when the app suggested bindings for several.
pub const PROFILES: [&str; 5] = [TOUCH, SIMPLE, INDEX, VIVE, MICROSOFT];

/// Whether `s` is a well-formed path string: starts with `/`, no empty, `.` or `..` component,
/// no trailing `/`, only `a-z 0-9 - _ .` inside components.
pub fn well_formed(s: &str) -> bool {
    if !s.starts_with('/') || s.len() < 2 || s.ends_with('/') {
        return false;
    }
    s[1..].split('/').all(|c| {
        !c.is_empty()
            && c != "."
            && c != ".."
            && c.bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b"-_.".contains(&b))
    })
}

/// Whether `s` is a valid action or action set name (a single well-formed path component).
pub fn valid_name(s: &str) -> bool {
    !s.is_empty() && !s.contains('/') && well_formed(&format!("/{s}"))
}

/// The component paths of one hand of a profile, relative to `/user/hand/<side>`.
fn hand_paths(profile: &str, left: bool) -> Vec<&'static str> {
    const POSES: [&str; 3] = ["input/grip/pose", "input/aim/pose", "output/haptic"];
    let mut v: Vec<&'static str> = POSES.to_vec();
    let extra: &[&'static str] = match profile {
        SIMPLE => &["input/select/click", "input/menu/click"],
        TOUCH => &[
            "input/squeeze/value",
            "input/trigger/value",
            "input/trigger/touch",
            "input/thumbstick",
            "input/thumbstick/x",
            "input/thumbstick/y",
            "input/thumbstick/click",
            "input/thumbstick/touch",
            "input/thumbrest/touch",
        ],
        VIVE => &[
            "input/system/click",
            "input/squeeze/click",
            "input/menu/click",
            "input/trigger/click",
            "input/trigger/value",
            "input/trackpad",
            "input/trackpad/x",
            "input/trackpad/y",
            "input/trackpad/click",
            "input/trackpad/touch",
        ],
        INDEX => &[
            "input/system/click",
            "input/system/touch",
            "input/a/click",
            "input/a/touch",
            "input/b/click",
            "input/b/touch",
            "input/squeeze/value",
            "input/squeeze/force",
            "input/trigger/click",
            "input/trigger/value",
            "input/trigger/touch",
            "input/thumbstick",
            "input/thumbstick/x",
            "input/thumbstick/y",
            "input/thumbstick/click",
            "input/thumbstick/touch",
            "input/trackpad",
            "input/trackpad/x",
            "input/trackpad/y",
            "input/trackpad/force",
            "input/trackpad/touch",
        ],
        MICROSOFT => &[
            "input/menu/click",
            "input/squeeze/click",
            "input/trigger/value",
            "input/thumbstick",
            "input/thumbstick/x",
            "input/thumbstick/y",
            "input/thumbstick/click",
            "input/trackpad",
            "input/trackpad/x",
            "input/trackpad/y",
            "input/trackpad/click",
            "input/trackpad/touch",
        ],
        _ => &[],
    };
    v.extend_from_slice(extra);
    if profile == TOUCH {
        if left {
            v.extend_from_slice(&[
                "input/x/click",
                "input/x/touch",
                "input/y/click",
                "input/y/touch",
                "input/menu/click",
            ]);
        } else {
            v.extend_from_slice(&[
                "input/a/click",
                "input/a/touch",
                "input/b/click",
                "input/b/touch",
                "input/system/click",
            ]);
        }
    }
    v
}

/// Whether the mock knows this interaction profile.
pub fn known_profile(profile: &str) -> bool {
    PROFILES.contains(&profile)
}

/// Every full binding path of a profile.
pub fn profile_paths(profile: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (side, left) in [("left", true), ("right", false)] {
        for p in hand_paths(profile, left) {
            out.push(format!("/user/hand/{side}/{p}"));
        }
    }
    out
}

/// Whether `binding` is a valid binding of `profile`: one of its paths, or the parent of one of
/// them (the spec's shorthand, e.g. `.../input/trigger` for `.../input/trigger/value`).
pub fn valid_binding(profile: &str, binding: &str) -> bool {
    profile_paths(profile)
        .iter()
        .any(|p| p == binding || (p.starts_with(binding) && p[binding.len()..].starts_with('/')))
}

/// The top-level user path of a binding (`/user/hand/left/input/x` -> `/user/hand/left`).
pub fn top_level_of(binding: &str) -> Option<&'static str> {
    TOP_LEVEL
        .iter()
        .copied()
        .find(|t| binding.starts_with(t) && binding[t.len()..].starts_with('/'))
}

/// What a binding measures, for the mock's input values.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Source {
    Grip,
    Aim,
    Haptic,
    /// A button, trigger, axis or touch sensor (the mock reports them all at rest: 0 / false).
    Value,
}

pub fn source_of(binding: &str) -> Source {
    if binding.ends_with("/input/grip/pose") || binding.ends_with("/input/grip") {
        Source::Grip
    } else if binding.ends_with("/input/aim/pose") || binding.ends_with("/input/aim") {
        Source::Aim
    } else if binding.ends_with("/output/haptic") {
        Source::Haptic
    } else {
        Source::Value
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_syntax() {
        for ok in
            ["/user/hand/left", "/a", "/interaction_profiles/khr/simple_controller", "/a.b-c_d/9"]
        {
            assert!(well_formed(ok), "{ok}");
        }
        for bad in ["", "/", "user", "/user/", "//a", "/User", "/a b", "/a/./b", "/a/../b", "/a//b"]
        {
            assert!(!well_formed(bad), "{bad}");
        }
        assert!(valid_name("gameplay"));
        assert!(!valid_name("Game"));
        assert!(!valid_name("a/b"));
    }

    #[test]
    fn bindings_of_the_two_required_profiles() {
        for p in [SIMPLE, TOUCH] {
            for side in ["left", "right"] {
                for c in ["input/grip/pose", "input/aim/pose", "output/haptic"] {
                    assert!(valid_binding(p, &format!("/user/hand/{side}/{c}")), "{p} {c}");
                }
            }
        }
        assert!(valid_binding(SIMPLE, "/user/hand/left/input/select/click"));
        assert!(valid_binding(SIMPLE, "/user/hand/right/input/menu/click"));
        assert!(valid_binding(TOUCH, "/user/hand/left/input/squeeze/value"));
        assert!(valid_binding(TOUCH, "/user/hand/right/input/trigger"));
        assert!(valid_binding(TOUCH, "/user/hand/left/input/menu/click"));
        assert!(!valid_binding(TOUCH, "/user/hand/right/input/menu/click"));
        assert!(!valid_binding(SIMPLE, "/user/hand/left/input/trigger/value"));
        assert!(!valid_binding(SIMPLE, "/user/hand/left/input/sel"));
        assert_eq!(top_level_of("/user/hand/left/input/aim/pose"), Some("/user/hand/left"));
        assert_eq!(source_of("/user/hand/left/input/aim/pose"), Source::Aim);
        assert!(!known_profile("/interaction_profiles/acme/stick"));
    }
}
