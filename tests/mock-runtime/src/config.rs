//! The mock runtime's configuration, read once from the environment at `xrCreateInstance`
//! (the variables are listed in the crate documentation).

use std::path::PathBuf;

use xrfusion_engine::sim::native_body::NativeBodyNoise;

/// The RMS 3-D position error (m) of a tracked joint under `n`.
pub fn native_body_rms_m(n: &NativeBodyNoise) -> f64 {
    (3.0 * (n.bias_m.powi(2) + n.white_m.powi(2))).sqrt()
}

/// Which body tracking extensions the runtime offers natively, all answering from one simulated
/// estimator model ([`Config::native_body_noise`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NativeBodies {
    /// XR_FB_body_tracking (70 joints).
    pub fb: bool,
    /// XR_META_body_tracking_full_body (84 joints through FB's entry points; offered with
    /// XR_FB_body_tracking, which it depends on).
    pub meta: bool,
    /// XR_HTC_body_tracking (26 joints).
    pub htc: bool,
    /// XR_BD_body_tracking (both joint sets).
    pub bd: bool,
}

impl NativeBodies {
    /// `1` (or `true`, `yes`, `on`): FB only, as before the list existed; `0`, `off` or empty:
    /// none; otherwise a comma-separated list of `fb`, `meta`, `htc`, `bd` (`meta` brings `fb`).
    pub fn parse(v: &str) -> Result<NativeBodies, String> {
        let mut b = NativeBodies::default();
        match v.trim() {
            "" | "0" | "false" | "no" | "off" => return Ok(b),
            "1" | "true" | "yes" | "on" => {
                b.fb = true;
                return Ok(b);
            }
            list => {
                for name in list.split(',').map(str::trim) {
                    match name {
                        "fb" => b.fb = true,
                        "meta" => (b.fb, b.meta) = (true, true),
                        "htc" => b.htc = true,
                        "bd" => b.bd = true,
                        _ => return Err(format!("{name:?} is none of fb, meta, htc, bd")),
                    }
                }
            }
        }
        Ok(b)
    }
}

/// Default frame rate of `xrWaitFrame`.
pub const DEFAULT_RATE_HZ: f64 = 90.0;

/// Everything the environment can set.
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// `XRFUSION_MOCK_SCENARIO`: a scenario TOML; `None` = the built-in demo scenario.
    pub scenario: Option<PathBuf>,
    /// `XRFUSION_MOCK_SEED` (default 1).
    pub seed: u64,
    /// `XRFUSION_MOCK_EPOCH_NS`: host CLOCK_MONOTONIC ns of scenario time 0 (default: instance creation).
    pub epoch_ns: Option<i64>,
    /// `XRFUSION_MOCK_EXIT_AFTER_FRAMES`: after this many `xrEndFrame`s the session is stopped.
    pub exit_after_frames: Option<u64>,
    /// `XRFUSION_MOCK_NATIVE_HAND_TRACKING=1`: offer XR_EXT_hand_tracking.
    pub native_hand_tracking: bool,
    /// `XRFUSION_MOCK_NATIVE_FINGER_CURL=1`: the truth's fingers (and so the native joints) curl
    /// over time (`Truth::with_finger_curl`).
    pub finger_curl: bool,
    /// `XRFUSION_MOCK_NATIVE_BODY_TRACKING`: the body tracking extensions offered natively.
    pub native_bodies: NativeBodies,
    /// The native body's error model: [`NativeBodyNoise::default`] (about 28 mm RMS per joint,
    /// inferred joints a few times a minute) scaled to `XRFUSION_MOCK_NATIVE_BODY_ERROR_MM` (RMS
    /// position error per joint; rotations scale alike; 0 = the truth), with
    /// `XRFUSION_MOCK_NATIVE_BODY_UNTRACKED_PER_MIN` gaps per joint and minute.
    pub native_body_noise: NativeBodyNoise,
    /// `XRFUSION_MOCK_REPORT`: where to write the JSON counters at `xrDestroyInstance`.
    pub report: Option<PathBuf>,
    /// `XRFUSION_MOCK_RATE_HZ` (default 90): display rate that `xrWaitFrame` paces to.
    pub rate_hz: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            scenario: None,
            seed: 1,
            epoch_ns: None,
            exit_after_frames: None,
            native_hand_tracking: false,
            finger_curl: false,
            native_bodies: NativeBodies::default(),
            native_body_noise: NativeBodyNoise::default(),
            report: None,
            rate_hz: DEFAULT_RATE_HZ,
        }
    }
}

impl Config {
    /// Reads the process environment.
    pub fn from_env() -> Result<Config, String> {
        Config::from_lookup(|k| std::env::var(k).ok())
    }

    /// Reads variables through `get` (testable without touching the process environment).
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Config, String> {
        fn num<T: std::str::FromStr>(k: &str, v: Option<String>) -> Result<Option<T>, String> {
            match v.as_deref().map(str::trim) {
                None | Some("") => Ok(None),
                Some(s) => s.parse().map(Some).map_err(|_| format!("{k}={s:?} is not a number")),
            }
        }
        let mut c = Config {
            scenario: get("XRFUSION_MOCK_SCENARIO").filter(|s| !s.is_empty()).map(PathBuf::from),
            ..Config::default()
        };
        if let Some(s) = num("XRFUSION_MOCK_SEED", get("XRFUSION_MOCK_SEED"))? {
            c.seed = s;
        }
        c.epoch_ns = num("XRFUSION_MOCK_EPOCH_NS", get("XRFUSION_MOCK_EPOCH_NS"))?;
        c.exit_after_frames =
            num("XRFUSION_MOCK_EXIT_AFTER_FRAMES", get("XRFUSION_MOCK_EXIT_AFTER_FRAMES"))?;
        let on =
            |k: &str| matches!(get(k).as_deref().map(str::trim), Some("1" | "true" | "yes" | "on"));
        c.native_hand_tracking = on("XRFUSION_MOCK_NATIVE_HAND_TRACKING");
        c.finger_curl = on("XRFUSION_MOCK_NATIVE_FINGER_CURL");
        let b = "XRFUSION_MOCK_NATIVE_BODY_TRACKING";
        c.native_bodies = NativeBodies::parse(get(b).as_deref().unwrap_or(""))
            .map_err(|e| format!("{b}: {e}"))?;
        let e = "XRFUSION_MOCK_NATIVE_BODY_ERROR_MM";
        if let Some(mm) = num::<f64>(e, get(e))? {
            if !(mm.is_finite() && (0.0..=500.0).contains(&mm)) {
                return Err(format!("{e}={mm} is outside 0..500"));
            }
            let n = &mut c.native_body_noise;
            let k = mm * 1e-3 / native_body_rms_m(n);
            (n.bias_m, n.white_m, n.rotation_rad) =
                (n.bias_m * k, n.white_m * k, n.rotation_rad * k);
        }
        let u = "XRFUSION_MOCK_NATIVE_BODY_UNTRACKED_PER_MIN";
        if let Some(r) = num::<f64>(u, get(u))? {
            if !(r.is_finite() && (0.0..=600.0).contains(&r)) {
                return Err(format!("{u}={r} is outside 0..600"));
            }
            c.native_body_noise.untracked_per_min = r;
        }
        c.report = get("XRFUSION_MOCK_REPORT").filter(|s| !s.is_empty()).map(PathBuf::from);
        if let Some(r) = num::<f64>("XRFUSION_MOCK_RATE_HZ", get("XRFUSION_MOCK_RATE_HZ"))? {
            if !(r.is_finite() && (1.0..=1000.0).contains(&r)) {
                return Err(format!("XRFUSION_MOCK_RATE_HZ={r} is outside 1..1000"));
            }
            c.rate_hz = r;
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn cfg(pairs: &[(&str, &str)]) -> Result<Config, String> {
        let m: HashMap<String, String> =
            pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        Config::from_lookup(|k| m.get(k).cloned())
    }

    #[test]
    fn defaults_and_every_variable() {
        assert_eq!(cfg(&[]).unwrap(), Config::default());
        let c = cfg(&[
            ("XRFUSION_MOCK_SCENARIO", "/x/s.toml"),
            ("XRFUSION_MOCK_SEED", "7"),
            ("XRFUSION_MOCK_EPOCH_NS", "123"),
            ("XRFUSION_MOCK_EXIT_AFTER_FRAMES", "300"),
            ("XRFUSION_MOCK_NATIVE_HAND_TRACKING", "1"),
            ("XRFUSION_MOCK_NATIVE_FINGER_CURL", "on"),
            ("XRFUSION_MOCK_REPORT", "/tmp/r.json"),
            ("XRFUSION_MOCK_RATE_HZ", "120"),
        ])
        .unwrap();
        assert_eq!(c.scenario.as_deref(), Some(std::path::Path::new("/x/s.toml")));
        assert_eq!((c.seed, c.epoch_ns, c.exit_after_frames), (7, Some(123), Some(300)));
        assert!(c.native_hand_tracking && c.finger_curl);
        let b = cfg(&[
            ("XRFUSION_MOCK_NATIVE_BODY_TRACKING", "1"),
            ("XRFUSION_MOCK_NATIVE_BODY_ERROR_MM", "50"),
            ("XRFUSION_MOCK_NATIVE_BODY_UNTRACKED_PER_MIN", "0"),
        ])
        .unwrap();
        assert_eq!(b.native_bodies, NativeBodies { fb: true, ..NativeBodies::default() });
        assert!((native_body_rms_m(&b.native_body_noise) - 0.05).abs() < 1e-12);
        assert_eq!(b.native_body_noise.untracked_per_min, 0.0);
        assert!(cfg(&[("XRFUSION_MOCK_NATIVE_BODY_ERROR_MM", "-1")]).is_err());
        assert_eq!(c.rate_hz, 120.0);
        assert!(!cfg(&[("XRFUSION_MOCK_NATIVE_HAND_TRACKING", "0")]).unwrap().native_hand_tracking);
    }

    #[test]
    fn native_bodies_are_1_for_fb_or_a_list() {
        let get = |v: &str| cfg(&[("XRFUSION_MOCK_NATIVE_BODY_TRACKING", v)]);
        let none = NativeBodies::default();
        assert_eq!(get("0").unwrap().native_bodies, none);
        assert_eq!(cfg(&[]).unwrap().native_bodies, none);
        let all = get(" fb, meta,htc ,bd").unwrap().native_bodies;
        assert_eq!(all, NativeBodies { fb: true, meta: true, htc: true, bd: true });
        let meta = get("meta").unwrap().native_bodies;
        assert!(meta.fb && meta.meta && !meta.htc && !meta.bd, "META depends on FB");
        let htc = get("htc").unwrap().native_bodies;
        assert!(htc.htc && !htc.fb && !htc.meta && !htc.bd);
        let e = get("fb,kinect").unwrap_err();
        assert!(e.contains("XRFUSION_MOCK_NATIVE_BODY_TRACKING") && e.contains("kinect"), "{e}");
        assert!(get("fb,").is_err());
    }

    #[test]
    fn bad_numbers_are_errors() {
        assert!(cfg(&[("XRFUSION_MOCK_SEED", "x")]).unwrap_err().contains("XRFUSION_MOCK_SEED"));
        assert!(cfg(&[("XRFUSION_MOCK_RATE_HZ", "0")]).is_err());
    }
}
