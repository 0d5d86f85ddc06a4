//! Correlation: which external stream is rigidly attached to which runtime device, and how late
//! each external system is, from motion alone (no user input, no calibration first).
//!
//! Two pipeline stages share this module:
//! - [`LatencyTracker`] ([`crate::pipeline::LatencyStage`]): per external system, the latency
//!   `host = source + latency` from the normalised cross-correlation of angular speeds `‖ω‖`
//!   (speeds `‖v‖` for position-only systems) against the runtime devices, on a 10 ms grid with
//!   sub-millisecond peak refinement, accumulated over time with forgetting and a change test so
//!   that a new latency is followed within seconds ([`latency`]).
//! - [`Identifier`] ([`crate::pipeline::IdentificationStage`]): every external stream against
//!   every runtime device, continuously: a sequential rotation-only AX = YB fit per pair
//!   (Kronecker accumulation with forgetting, Shah's 9×9 SVD), scored by *predictive* residuals
//!   against the pair's noise model as log-likelihood ratios against "not attached", only on
//!   informative motion; a joint assignment per system with a null option and exclusivity;
//!   commitment with a margin; reversible ([`identify`], [`assignment`]).
//!
//! Frames and time: runtime samples are `stage_from_device` on the host clock; external samples
//! `ext_from_sensor`, keyed by arrival, i.e. `latency` late. Every comparison of an external
//! sample with a device looks the device up at `arrival − latency`, so identification works on
//! the runtime's time base. Units: seconds, radians, metres; log-likelihoods in nats.
//!
//! The identification stage publishes its links to the latency stage of the next step (through
//! [`correlation_stages`]' shared cell), so latency is fused over the streams that are actually
//! linked once there are any.

pub mod assignment;
pub mod identify;
pub mod kinematics;
pub mod latency;

use std::sync::{Arc, Mutex};

pub use identify::Identifier;
pub use latency::LatencyTracker;

use crate::pipeline::Link;
use crate::stream::StreamId;
use crate::time::Duration;

/// Tunables of both stages. The defaults are physical choices (documented per field), not fits
/// to particular scenarios.
#[derive(Clone, Debug)]
pub struct CorrelationConfig {
    /// Half-span of the symmetric difference for `‖ω‖`, `‖v‖` (longer = less noise, less band).
    pub speed_half_span: Duration,
    /// A history gap longer than this is a dropout, not motion.
    pub max_sample_gap: Duration,
    /// A step between consecutive samples faster than this (rad/s, m/s) is a discontinuity (a
    /// recentred space, a looped clip), not motion: well above what a hand or head does (a fast
    /// wrist flick reaches ~20 rad/s, a punch ~10 m/s) and far above any sensor's noise per
    /// sample interval.
    pub max_jump_omega: f64,
    pub max_jump_speed: f64,
    /// Latencies searched: `[-max_latency, +max_latency]`.
    pub max_latency: Duration,
    /// Cross-correlation window length.
    pub latency_window: Duration,
    /// How often the latency is re-estimated.
    pub latency_period: Duration,
    /// Memory of the short (change-following) and long (precise) latency accumulators.
    pub latency_short_memory_s: f64,
    pub latency_long_memory_s: f64,
    /// A device window is informative for latency when the std of its `‖ω‖` is at least this
    /// (rad/s); of `‖v‖` (m/s) for position-only systems.
    pub min_omega_std: f64,
    pub min_speed_std: f64,
    /// Before any link exists, a stream contributes to its system's latency only with a peak
    /// correlation at least this high.
    pub min_unlinked_correlation: f64,
    /// A pair gets a new sample only when the device has turned by this much since the pair's
    /// previous sample (rad); still periods add nothing.
    pub min_rotation_step: f64,
    /// ... and by at least this many times the pair's combined rotation noise.
    pub step_noise_ratio: f64,
    /// The same floor for a pair whose system's base is known, and for the samples a pair of a
    /// system with positions keeps for its base before (rad): each is then an absolute test of
    /// one constant X (residual against `R_Y`, not a step of an AX = YB fit), so a smaller turn
    /// already adds an independent test; the noise rule below still holds.
    pub known_base_rotation_step: f64,
    /// The fit's spread threshold is also at least this many times the pair's noise.
    pub spread_noise_ratio: f64,
    /// A pair is committed only if the mean of its normalised residuals is within this many
    /// standard deviations of 1 (its noise model).
    pub consistency_sigmas: f64,
    /// The same for position-only pairs (m).
    pub min_translation_step: f64,
    /// The "not attached" hypothesis: residuals `null_scale` times the linked spread, at least
    /// `null_floor_rot` (rad) / `null_floor_pos` (m).
    pub null_scale: f64,
    pub null_floor_rot: f64,
    pub null_floor_pos: f64,
    /// Modelling slack added (in quadrature) to every predicted residual (rad / m).
    pub model_floor_rot: f64,
    pub model_floor_pos: f64,
    /// Forgetting of evidence and of the fit per informative sample.
    pub forgetting: f64,
    /// The most negative evidence one sample can add (robustness to a glitch).
    pub min_sample_llr: f64,
    /// Below this accumulated evidence a pair's fit is restarted from scratch.
    pub reset_llr: f64,
    /// A fit is trusted (scores samples) when the device's rotations spread by at least this
    /// (rad, RMS, about the second axis: rotation about several axes) over at least
    /// `min_fit_samples` samples.
    pub min_fit_spread: f64,
    pub min_fit_samples: u32,
    /// Commit a link when its assignment margin (nats) reaches this; keep it while its evidence
    /// stays above `keep_llr` and the assignment still gives it.
    pub commit_margin: f64,
    pub keep_llr: f64,
    /// A position fit scores samples once its predictive variance is at most this fraction of
    /// the measurement noise variance (the fit has settled).
    pub settled_fit_ratio: f64,
    /// A committed link's fit is stale when the short-memory mean of its normalised residuals
    /// on the informative steps, or the normalised squared short-memory mean of its residual
    /// vectors at every sample (a bias), exceeds this (a rigid link's are about 1).
    pub stale_chi: f64,
    /// A base move: at least this many committed links of one system whose fits went stale with
    /// onsets within `base_move_window` of each other (a moved sensor goes stale alone); every
    /// pair of the system then restarts and the links are held until fresh evidence decides.
    /// A link stale at every sample for `base_move_window` while another link of the system kept
    /// fitting is a moved sensor and is dropped then.
    pub base_move_links: usize,
    pub base_move_window: Duration,
    /// A pair is committed only once it has scored this many samples (6: at 8 a 30 Hz
    /// skeleton's head, which turns little early on, waited 0.5-0.6 s for its last two samples
    /// with its margin already past `commit_margin`; 6 links every Kinect head of seeds 1-20
    /// within 4.8 s and no scenario, clip or variant links a wrong stream).
    pub min_scored: u32,
    /// ... of which, for a pose stream, at least this many tested its rotation (and the same
    /// count of rotation samples is what the neighbour checks compare pairs on): a position
    /// alone does not tell co-moving body points apart.
    pub min_rotation_scored: f64,
    /// ... spread over at least this much time: one fast swing yields many informative samples
    /// in a few frames, but they all see one relative pose of the body, so a neighbour that
    /// follows the device through that swing (an upper arm beside the hand) looks rigid on
    /// them. The joint angles that tell it apart change over a movement's duration, not a frame.
    pub min_scored_span: Duration,
    /// ... and at least this much for an orientation-only stream: rotation is all it offers,
    /// and an upper arm turning with its hand through one swing fits the controller's rotation
    /// as well as a rigid sensor for a few hundred milliseconds (unnamed suit sensors were
    /// linked to a controller at 16 samples over 0.2 s, their χ̄ at 1.45 and climbing).
    pub min_orientation_span: Duration,
    /// Identification waits until the system's latency is known at least this well.
    pub max_latency_sigma: Duration,
    /// Stage A: a pair whose `‖ω‖` correlation at the system's latency is below this times the
    /// highest correlation a rigid pair could reach given both streams' noise skips the fits
    /// (it cannot be rigid; the fit would only cost), unless it is linked. A stream whose `‖ω‖`
    /// is mostly noise (a 30 Hz skeleton head) is therefore never vetoed by it.
    pub gate_min_correlation: f64,
    /// How often the assignment is solved.
    pub decision_period: Duration,
    /// External samples wait at most this long for the system's latency (and the devices) to be
    /// known; older ones are dropped. Must stay well inside the device histories.
    pub max_pending: Duration,
    /// Before a system has a committed link, the samples fed to its pairs in the last
    /// `max_pending` are fed again (every pair of the stream restarting) when the latency
    /// estimate moves from the values they were fed at by more than this many sigmas of the
    /// difference (the smallest claimed then and the current one in quadrature): they were
    /// compared with the wrong device poses.
    pub refeed_sigmas: f64,
    /// Between two streams' pairs on one device, the likelihood ratio on equal data
    /// (`1.5 n Δχ̄` per invariant) replaces the comparison of their raw evidence when its lower
    /// bound, this many standard deviations below it, reaches `commit_margin`: a neighbour joint
    /// gains raw evidence on samples that do not tell it from the rigid stream.
    pub paired_sigmas: f64,
    /// Prior log-odds (nats) against an orientation-only stream that its own system names as a
    /// body part (a suit's `right_upper_arm`) being attached to a device on another body part
    /// (the right controller): bodies bend between segments, so the two turn together only for
    /// stretches of motion, and rotation is all such a stream offers to tell. Finite, so a
    /// sensor strapped where its name does not say is still linked, on more data.
    pub name_prior_nats: f64,
}

impl Default for CorrelationConfig {
    fn default() -> Self {
        CorrelationConfig {
            speed_half_span: Duration::from_millis(50),
            max_sample_gap: Duration::from_millis(120),
            max_jump_omega: 40.0,
            max_jump_speed: 20.0,
            max_latency: Duration::from_millis(300),
            latency_window: Duration::from_millis(4000),
            latency_period: Duration::from_millis(500),
            latency_short_memory_s: 2.5,
            latency_long_memory_s: 20.0,
            min_omega_std: 0.25,
            min_speed_std: 0.05,
            min_unlinked_correlation: 0.6,
            min_rotation_step: 5f64.to_radians(),
            known_base_rotation_step: 1f64.to_radians(),
            step_noise_ratio: 2.0,
            spread_noise_ratio: 2.0,
            consistency_sigmas: 3.0,
            min_translation_step: 0.05,
            null_scale: 3.0,
            null_floor_rot: 20f64.to_radians(),
            null_floor_pos: 0.2,
            model_floor_rot: 0.3f64.to_radians(),
            model_floor_pos: 0.005,
            forgetting: 0.97,
            min_sample_llr: -15.0,
            reset_llr: -20.0,
            min_fit_spread: 5f64.to_radians(),
            min_fit_samples: 4,
            commit_margin: 10.0,
            keep_llr: 3.0,
            settled_fit_ratio: 0.5,
            stale_chi: 6.0,
            base_move_links: 2,
            base_move_window: Duration::from_millis(500),
            min_scored: 6,
            min_rotation_scored: 4.0,
            min_scored_span: Duration::from_millis(250),
            min_orientation_span: Duration::from_millis(1000),
            max_latency_sigma: Duration::from_millis(15),
            gate_min_correlation: 0.2,
            decision_period: Duration::from_millis(100),
            max_pending: Duration::from_millis(5000),
            refeed_sigmas: 3.0,
            paired_sigmas: 2.0,
            name_prior_nats: 10.0,
        }
    }
}

/// One stage-A gate value: the `‖ω‖` (or `‖v‖`) correlation of a (stream, device) pair at the
/// system's current latency over the last window, with the variances of both series over that
/// window (rad²/s² or m²/s²), so the identification can tell how high a rigid pair's correlation
/// could be given the stream's noise.
#[derive(Clone, Copy, Debug)]
pub struct Gate {
    pub stream: StreamId,
    pub device: StreamId,
    pub correlation: f64,
    pub stream_var: f64,
    pub device_var: f64,
}

/// What the two stages tell each other: the identification's links (for the next latency step)
/// and the latency stage's stage-A gates.
#[derive(Clone, Debug, Default)]
pub struct Shared {
    pub links: Vec<Link>,
    pub gates: Vec<Gate>,
}

/// The cell shared by both stages.
pub type SharedLinks = Arc<Mutex<Shared>>;

/// Both correlation stages, sharing their links.
pub fn correlation_stages(config: CorrelationConfig) -> (LatencyTracker, Identifier) {
    let shared: SharedLinks = Arc::new(Mutex::new(Shared::default()));
    (LatencyTracker::new(config.clone(), shared.clone()), Identifier::new(config, shared))
}

#[cfg(test)]
mod tests;
