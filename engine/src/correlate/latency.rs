//! Latency of each external system from the data: normalised cross-correlation (NCC) of angular
//! speeds against the runtime devices.
//!
//! Every `latency_period`, per system: for each contributing (stream, device) pair, the NCC of
//! the device's `‖ω‖` (host time) with the stream's `‖ω‖` (arrival time) over the last
//! `latency_window`, at every lag of the 10 ms grid in `±max_latency`; for a system with both
//! rotation and position also the NCC of `‖v‖`, the two curves combined by the information each
//! carries (`ρ²/(1 − ρ²)` at its peak). Lag τ pairs device time t with stream time t + τ, so the
//! peak is `latency = arrival − true time`. Pairs: once the identification has links in the
//! system, the linked ones (weight 1) and the candidates (weight ½) whose own curve peaks within
//! a grid step of the linked ones'; before that, the system's lag is the peak of
//! `Σ_s max_d I(ρ_sd)` (I the information of a correlation), and each stream contributes with
//! its best device there if its correlation is at least `min_unlinked_correlation` and its own
//! curve peaks within a grid step of that lag (weight ρ²). Either weight is multiplied by the
//! pair's data quality (device variation, stream signal fraction), so windows from before and
//! after the first link sit on one scale. Only windows whose device motion varies
//! (`min_omega_std`) count.
//!
//! The weighted curves are accumulated whole (every lag from the same windows) with exponential
//! forgetting in a short and a long accumulator; the estimate is the long one's peak, refined
//! between grid steps by a parabola, unless the short one has disagreed for three periods
//! running (the latency changed), when both restart. Sigma: the spread of single-period peaks
//! over the long accumulator's span, divided by the root of the number of independent windows
//! in it.

use crate::pipeline::{EstimateState, LatencyEstimate, LatencyStage, LinkState, StepContext};
use crate::stream::{StreamId, StreamKind, SystemId};
use crate::time::{Duration, Timestamp};

use super::kinematics::{KinSeries, GRID_NS};
use super::{CorrelationConfig, Gate, SharedLinks};

const FINE_NS: i64 = 1_000_000;

/// A contributing pair: stream, device, weight, coarse curve, device grid window.
type PairCurve = (StreamId, StreamId, f64, Vec<f64>, (i64, i64));
/// One device's coarse curve against a stream, with its window.
type DeviceCurve = (StreamId, Vec<f64>, (i64, i64));

/// Pearson correlation of device `x[g]` with stream `y(g·GRID + lag)` over device grid `g0..=g1`.
pub fn ncc(
    dev: &KinSeries,
    ext: &KinSeries,
    g0: i64,
    g1: i64,
    lag_ns: i64,
    rotation: bool,
) -> Option<(f64, usize)> {
    let q = lag_ns.div_euclid(GRID_NS);
    let frac = lag_ns.rem_euclid(GRID_NS) as f64 / GRID_NS as f64;
    let (mut sx, mut sy, mut sxx, mut syy, mut sxy, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
    for g in g0..=g1 {
        let Some(x) = dev.get(g).map(|k| k.field(rotation)) else { continue };
        let Some(a) = ext.get(g + q).map(|k| k.field(rotation)) else { continue };
        let y = if frac > 0.0 {
            let Some(b) = ext.get(g + q + 1).map(|k| k.field(rotation)) else { continue };
            a + (b - a) * frac
        } else {
            a
        };
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        sx += x;
        sy += y;
        sxx += x * x;
        syy += y * y;
        sxy += x * y;
        n += 1;
    }
    if n < 50 {
        return None;
    }
    let nf = n as f64;
    let cxx = sxx - sx * sx / nf;
    let cyy = syy - sy * sy / nf;
    let cxy = sxy - sx * sy / nf;
    if cxx <= 1e-12 || cyy <= 1e-12 {
        return None;
    }
    Some((cxy / (cxx * cyy).sqrt(), n))
}

/// Standard deviation of a series' field over `g0..=g1`.
fn field_std(s: &KinSeries, g0: i64, g1: i64, rotation: bool) -> f64 {
    let (mut a, mut b, mut n) = (0.0, 0.0, 0.0);
    for g in g0..=g1 {
        if let Some(v) = s.get(g).map(|k| k.field(rotation)).filter(|v| v.is_finite()) {
            a += v;
            b += v * v;
            n += 1.0;
        }
    }
    if n < 2.0 {
        return 0.0;
    }
    ((b - a * a / n) / (n - 1.0)).max(0.0).sqrt()
}

/// Parabolic vertex offset in `[-0.5, 0.5]` of three equally spaced values around a maximum.
pub fn parabolic_offset(ym: f64, y0: f64, yp: f64) -> f64 {
    let den = ym - 2.0 * y0 + yp;
    if den >= -1e-15 {
        return 0.0;
    }
    (0.5 * (ym - yp) / den).clamp(-0.5, 0.5)
}

/// An accumulated lag curve on the 10 ms grid over `±max_lag`: every update adds the whole
/// curve, so every lag carries the same windows and the peak compares like with like.
#[derive(Clone, Debug)]
struct Accumulator {
    coarse: Vec<f64>,
    coarse_w: f64,
    /// Seconds of data (forgotten like the curves).
    span_s: f64,
}

impl Accumulator {
    fn new(n_coarse: usize) -> Self {
        Accumulator { coarse: vec![0.0; n_coarse], coarse_w: 0.0, span_s: 0.0 }
    }
    fn decay(&mut self, f: f64) {
        self.coarse.iter_mut().for_each(|v| *v *= f);
        self.coarse_w *= f;
        self.span_s *= f;
    }
    /// The refined peak lag (ns).
    fn peak(&self, max_lag_ms: i64) -> Option<f64> {
        (self.coarse_w > 0.0).then(|| curve_peak(&self.coarse, max_lag_ms)).flatten()
    }
}

/// The peak lag (ns) of a curve on the 10 ms grid from `-max_lag_ms`: its highest point refined
/// by the parabola through it and its neighbours. The curve of `‖ω‖` signals smoothed over the
/// ±`speed_half_span` difference is tens of ms wide at the top, so three grid points pin its
/// vertex to a fraction of a ms. Only causal lags count (see [`causal_start`]): the highest
/// point at or after zero, its refinement clamped at zero.
fn curve_peak(curve: &[f64], max_lag_ms: i64) -> Option<f64> {
    peak_from(curve, max_lag_ms, causal_start(max_lag_ms)).map(|p| p.max(0.0))
}

/// The refined peak lag (ns) of `curve` (on the grid from `-max_lag_ms`) over indices from
/// `start` on.
fn peak_from(curve: &[f64], max_lag_ms: i64, start: usize) -> Option<f64> {
    let (i, &v) = curve.iter().enumerate().skip(start).max_by(|a, b| a.1.total_cmp(b.1))?;
    let off = match (i.checked_sub(1).and_then(|j| curve.get(j)), curve.get(i + 1)) {
        (Some(&a), Some(&b)) => parabolic_offset(a, v, b),
        _ => 0.0,
    };
    Some(((i as f64 + off) * 10.0 - max_lag_ms as f64) * 1e6)
}

/// The index of lag zero on the grid from `-max_lag_ms`. An external sample is stamped when it
/// reaches the host, after it was true, so its latency is never negative; the curves are
/// computed over `±max_lag` all the same (the step below zero is a peak's neighbour for the
/// parabola), but a peak is looked for from zero on: an early IMU-suit estimate, from loosely
/// correlated body neighbours, had put the suit 207 ms *ahead* of the truth for 10 s on seed 2.
fn causal_start(max_lag_ms: i64) -> usize {
    (max_lag_ms / 10).max(0) as usize
}

#[derive(Clone, Debug)]
struct SystemLatency {
    id: SystemId,
    kind: StreamKind,
    short: Accumulator,
    long: Accumulator,
    disagree: u32,
    /// Whether an update has ever used linked pairs (the first one restarts the curves).
    linked_mode: bool,
    /// Single-period peaks since the long accumulator (re)started: (time s, lag ns).
    peaks: Vec<(f64, f64)>,
    estimate: Option<LatencyEstimate>,
}

/// The latency stage.
#[derive(Debug)]
pub struct LatencyTracker {
    cfg: CorrelationConfig,
    links: SharedLinks,
    series: Vec<KinSeries>,
    systems: Vec<SystemLatency>,
    next_update: Option<Timestamp>,
}

impl LatencyTracker {
    pub fn new(cfg: CorrelationConfig, links: SharedLinks) -> Self {
        LatencyTracker { cfg, links, series: Vec::new(), systems: Vec::new(), next_update: None }
    }

    fn max_lag_ms(&self) -> i64 {
        self.cfg.max_latency.0 / FINE_NS
    }

    fn sync_registry(&mut self, ctx: &StepContext<'_>) {
        let cap =
            ((self.cfg.latency_window.0 + 2 * self.cfg.max_latency.0) / GRID_NS + 50) as usize;
        while self.series.len() < ctx.streams.len() {
            let id = StreamId(self.series.len() as u32);
            let kind = ctx.streams.get(id).map_or(StreamKind::Pose, |s| s.info.kind);
            self.series.push(KinSeries::new(cap, kind.has_rotation(), kind.has_position()));
        }
        let n_coarse = (2 * self.max_lag_ms() / 10 + 1) as usize;
        for (id, info) in ctx.streams.systems() {
            if !self.systems.iter().any(|s| s.id == id) {
                self.systems.push(SystemLatency {
                    id,
                    kind: info.kind,
                    short: Accumulator::new(n_coarse),
                    long: Accumulator::new(n_coarse),
                    disagree: 0,
                    linked_mode: false,
                    peaks: Vec::new(),
                    estimate: None,
                });
            }
        }
    }

    fn update_system(&mut self, ctx: &StepContext<'_>, si: usize, links: &[crate::pipeline::Link]) {
        let cfg = &self.cfg;
        let max_lag = self.max_lag_ms();
        let sys_id = self.systems[si].id;
        let rotation = self.systems[si].kind.has_rotation();
        let lag_cells = max_lag / 10;
        let win = cfg.latency_window.0 / GRID_NS;
        let devices: Vec<StreamId> =
            ctx.streams
                .runtime()
                .filter(|(_, s)| {
                    if rotation {
                        s.info.kind.has_rotation()
                    } else {
                        s.info.kind.has_position()
                    }
                })
                .map(|(id, _)| id)
                .collect();
        let streams: Vec<StreamId> = ctx.streams.of_system(sys_id).map(|(id, _)| id).collect();
        let window = |dev: &KinSeries, ext: &KinSeries| -> Option<(i64, i64)> {
            let (d0, d1) = dev.span()?;
            let (e0, e1) = ext.span()?;
            let g1 = d1.min(e1 - lag_cells - 1);
            let g0 = (g1 - win).max(d0).max(e0 + lag_cells + 1);
            (g1 - g0 >= 60).then_some((g0, g1))
        };
        let min_std = if rotation { cfg.min_omega_std } else { cfg.min_speed_std };
        // A system with both rotation and position has two lag curves per pair, `‖ω‖` and
        // `‖v‖`; they are combined weighted by the information each carries about the lag: a
        // peak's variance goes as (1 − ρ²)/ρ², so each curve is weighted by ρ²/(1 − ρ²) at its
        // own peak. A clean tracker's `‖ω‖` (ρ ≈ 1) dominates its `‖v‖` (lowered by the lever
        // arm, which is not invariant); a 30 Hz skeleton's noisy `‖ω‖` gives way to its hands'
        // `‖v‖`, whose noise is small against reaching motion.
        let both = rotation && self.systems[si].kind.has_position();
        let coarse_curve = |dev: &KinSeries, ext: &KinSeries, g0: i64, g1: i64| -> Vec<f64> {
            let curve = |field: bool| -> Vec<f64> {
                (-lag_cells..=lag_cells)
                    .map(|c| ncc(dev, ext, g0, g1, c * GRID_NS, field).map_or(-1.0, |r| r.0))
                    .collect()
            };
            let primary = curve(rotation);
            if !both {
                return primary;
            }
            let speed = curve(false);
            let weight = |c: &[f64]| {
                let r = c.iter().cloned().fold(0.0, f64::max).min(0.9995);
                r * r / (1.0 - r * r)
            };
            let (a, b) = (weight(&primary), weight(&speed));
            if a + b <= 0.0 {
                return primary;
            }
            primary.iter().zip(&speed).map(|(x, y)| (a * x + b * y) / (a + b)).collect()
        };
        // A pair whose motion varies more has a sharper, less noisy peak: its data quality is
        // its device's variation (relative to the informativeness threshold, capped) times the
        // stream's signal fraction, the share of its speed series' variance that is not its own
        // measurement noise (a 30 Hz skeleton head's `‖ω‖` is mostly noise). Both the linked
        // and the not-yet-linked weights carry it, so that windows from before and after the
        // first link are accumulated on one scale (a ρ²-weighted window of noisy early pairs
        // would otherwise outweigh several later linked ones for many seconds).
        let series = &self.series;
        let quality = |s: StreamId, d: StreamId, g0: i64, g1: i64| -> f64 {
            let (dev, ext) = (&series[d.0 as usize], &series[s.0 as usize]);
            let sd = field_std(dev, g0, g1, rotation);
            let se = field_std(ext, g0, g1, rotation);
            let noise = ctx.streams.get(s).and_then(|x| x.latest).map_or(0.0, |x| {
                let (r, p) = super::identify::variances(&x.value);
                let v = if rotation { r } else { p };
                2.0 * v / (3.0 * (2.0 * cfg.speed_half_span.as_secs_f64()).powi(2))
            });
            (sd / (4.0 * min_std)).min(1.0) * signal_fraction(noise, se * se)
        };
        // Contributing pairs.
        let linked: Vec<(StreamId, StreamId, f64)> = links
            .iter()
            .filter(|l| streams.contains(&l.stream))
            .filter_map(|l| {
                let d = l.device?;
                let w = match l.state {
                    LinkState::Linked => 1.0,
                    LinkState::Candidate if l.score > 0.0 => 0.5,
                    LinkState::Candidate => return None,
                };
                Some((l.stream, d, w))
            })
            .collect();
        let mut pairs: Vec<PairCurve> = Vec::new();
        let mut committed: Vec<bool> = Vec::new();
        if !linked.is_empty() {
            for &(s, d, w) in &linked {
                let (dev, ext) = (&self.series[d.0 as usize], &self.series[s.0 as usize]);
                let Some((g0, g1)) = window(dev, ext) else { continue };
                if field_std(dev, g0, g1, rotation) < min_std {
                    continue;
                }
                let w = w * quality(s, d, g0, g1);
                pairs.push((s, d, w, coarse_curve(dev, ext, g0, g1), (g0, g1)));
                committed.push(links.iter().any(|l| l.stream == s && l.state == LinkState::Linked));
            }
            // A candidate counts only where it agrees with the committed links (or, without
            // any, with the candidates together): it is not yet known to be rigid, and a decoy
            // holding a device for now would pull the system's peak toward its own lag.
            let anchor = |i: usize| committed[i] || !committed.contains(&true);
            let mut combined = vec![0.0; pairs.first().map_or(0, |p| p.3.len())];
            for (_, p) in pairs.iter().enumerate().filter(|(i, _)| anchor(*i)) {
                combined.iter_mut().zip(&p.3).for_each(|(a, b)| *a += p.2 * b);
            }
            if let Some(at) = curve_peak(&combined, max_lag) {
                let mut i = 0;
                pairs.retain(|p| {
                    i += 1;
                    committed[i - 1] || peaks_at(&p.3, at, max_lag)
                });
            }
        } else {
            // No link yet: the system has *one* latency, so the lag is the one at which the
            // streams, each with its best device at that lag, agree best:
            // C(τ) = Σ_s max_d I(ρ_sd(τ)), I the information of a correlation (see
            // `information`). A stream attached to nothing correlates with no device
            // consistently and adds little; every attached one adds at the true lag.
            let mut per_stream: Vec<(StreamId, Vec<DeviceCurve>)> = Vec::new();
            for &s in &streams {
                let ext = &self.series[s.0 as usize];
                let mut curves = Vec::new();
                for &d in &devices {
                    let dev = &self.series[d.0 as usize];
                    let Some((g0, g1)) = window(dev, ext) else { continue };
                    if field_std(dev, g0, g1, rotation) < min_std {
                        continue;
                    }
                    curves.push((d, coarse_curve(dev, ext, g0, g1), (g0, g1)));
                }
                if !curves.is_empty() {
                    per_stream.push((s, curves));
                }
            }
            let n_lags = (2 * lag_cells + 1) as usize;
            let mut total = vec![0.0; n_lags];
            for (_, curves) in &per_stream {
                for (l, t) in total.iter_mut().enumerate() {
                    let best = curves.iter().map(|c| c.1[l]).fold(0.0, f64::max);
                    *t += information(best);
                }
            }
            let Some((peak, _)) = total
                .iter()
                .enumerate()
                .skip(causal_start(max_lag))
                .max_by(|a, b| a.1.total_cmp(b.1))
            else {
                return;
            };
            // A peak at the edge of the search is no peak: the true lag is outside, or the
            // window has no structure.
            if peak == 0 || peak + 1 == n_lags {
                return;
            }
            for (s, curves) in per_stream {
                let Some(best) = curves.into_iter().max_by(|a, b| a.1[peak].total_cmp(&b.1[peak]))
                else {
                    continue;
                };
                let m = best.1[peak];
                // Only a stream whose own curve peaks at the system's lag: one that merely
                // still correlates there (a body neighbour, whose peak sits elsewhere) would
                // pull the refined peak toward its own.
                let at = ((peak as i64 - lag_cells) * GRID_NS) as f64;
                if m >= cfg.min_unlinked_correlation && peaks_at(&best.1, at, max_lag) {
                    let w = m * m * quality(s, best.0, best.2 .0, best.2 .1);
                    pairs.push((s, best.0, w, best.1, best.2));
                }
            }
        }
        // A pair without signal (all its variance noise) says nothing, not even a peak for the
        // spread.
        pairs.retain(|p| p.2 > 0.0);
        if pairs.is_empty() {
            return;
        }
        let period_s = cfg.latency_period.as_secs_f64();
        let sys = &mut self.systems[si];
        // The first update ever over linked streams: the curves so far came from pairs chosen by
        // correlation alone (neighbours, whose ‖ω‖ peaks need not sit at the latency); start
        // afresh from the linked ones.
        let linked_mode = !linked.is_empty();
        if linked_mode && !sys.linked_mode {
            sys.linked_mode = true;
            let nc = sys.short.coarse.len();
            sys.short = Accumulator::new(nc);
            sys.long = Accumulator::new(nc);
            sys.peaks.clear();
        }
        let mut coarse = vec![0.0; sys.short.coarse.len()];
        let mut wsum = 0.0;
        for (_, _, w, c, _) in &pairs {
            for (a, b) in coarse.iter_mut().zip(c) {
                *a += w * b;
            }
            wsum += w;
        }
        sys.short.decay((-period_s / cfg.latency_short_memory_s).exp());
        sys.long.decay((-period_s / cfg.latency_long_memory_s).exp());
        for acc in [&mut sys.short, &mut sys.long] {
            for (a, b) in acc.coarse.iter_mut().zip(&coarse) {
                *a += b;
            }
            acc.coarse_w += wsum;
            acc.span_s += period_s;
        }
        // This period's own peak, for the spread.
        if let Some(p) = curve_peak(&coarse, max_lag) {
            sys.peaks.push((ctx.now.as_secs_f64(), p));
        }
        let (Some(short), Some(long)) = (sys.short.peak(max_lag), sys.long.peak(max_lag)) else {
            return;
        };
        // Change test: the short accumulator disagrees with the long one for three periods.
        let recent: Vec<f64> = sys.peaks.iter().rev().take(8).map(|p| p.1).collect();
        let spread = std_of(&recent).max(1e6);
        if (short - long).abs() > (3.0 * spread).max(3e6) {
            sys.disagree += 1;
        } else {
            sys.disagree = 0;
        }
        let mut estimate = long;
        if sys.disagree >= 3 {
            // The latency changed. Both accumulators hold windows from before the change (the
            // short one partly): restart both, so the estimate comes from new windows only.
            let nc = sys.short.coarse.len();
            sys.short = Accumulator::new(nc);
            sys.long = Accumulator::new(nc);
            sys.disagree = 0;
            let keep_from = ctx.now.as_secs_f64() - cfg.latency_short_memory_s;
            sys.peaks.retain(|p| p.0 >= keep_from);
            estimate = short;
        }
        let horizon = ctx.now.as_secs_f64() - cfg.latency_long_memory_s;
        sys.peaks.retain(|p| p.0 >= horizon);
        // The spread of single-period peaks about the estimate, robustly (MAD), over the number
        // of independent windows in the accumulator's span.
        let mut dev: Vec<f64> = sys.peaks.iter().map(|p| (p.1 - estimate).abs()).collect();
        dev.sort_by(f64::total_cmp);
        let independent = (sys.long.span_s / cfg.latency_window.as_secs_f64()).max(1.0);
        // Until a few periods agree, the spread says little: a frame-scale sigma.
        let sigma =
            if dev.len() >= 3 { 1.4826 * dev[dev.len() / 2] / independent.sqrt() } else { 5e6 };
        let sigma = sigma.max(0.05e6);
        let state = if sys.long.span_s < 3.0 || sigma > 2e6 {
            EstimateState::Tentative
        } else {
            EstimateState::Confident
        };
        sys.estimate = Some(LatencyEstimate {
            system: sys.id,
            latency: Duration(estimate.round() as i64),
            sigma: Duration(sigma.round() as i64),
            state,
        });
    }
}

impl LatencyTracker {
    /// Stage A for the identification: every pair's `‖ω‖` correlation at the current estimate.
    fn gates(&self, ctx: &StepContext<'_>, si: usize, out: &mut Vec<Gate>) {
        let sys = &self.systems[si];
        let Some(est) = sys.estimate else { return };
        let rotation = sys.kind.has_rotation();
        let win = self.cfg.latency_window.0 / GRID_NS;
        let lag = est.latency.0;
        let lag_cells = lag.div_euclid(GRID_NS);
        for (s, _) in ctx.streams.of_system(sys.id) {
            let ext = &self.series[s.0 as usize];
            for (d, _) in ctx.streams.runtime() {
                let dev = &self.series[d.0 as usize];
                let (Some((d0, d1)), Some((e0, e1))) = (dev.span(), ext.span()) else { continue };
                let g1 = d1.min(e1 - lag_cells - 2);
                let g0 = (g1 - win).max(d0).max(e0 - lag_cells);
                if g1 - g0 < 60 {
                    continue;
                }
                if let Some((r, _)) = ncc(dev, ext, g0, g1, lag, rotation) {
                    let sd = field_std(dev, g0, g1, rotation);
                    let q = lag.div_euclid(GRID_NS);
                    let se = field_std(ext, g0 + q, g1 + q, rotation);
                    out.push(Gate {
                        stream: s,
                        device: d,
                        correlation: r,
                        stream_var: se * se,
                        device_var: sd * sd,
                    });
                }
            }
        }
    }
}

/// The fraction of a series' variance `total` that is signal when `noise` of it is white
/// measurement noise.
fn signal_fraction(noise: f64, total: f64) -> f64 {
    if total > 0.0 {
        (1.0 - noise / total).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// Whether a lag curve's own peak lies within one grid step of `lag_ns`, the resolution of the
/// peak it is compared with.
fn peaks_at(curve: &[f64], lag_ns: f64, max_lag_ms: i64) -> bool {
    // The pair's own highest point anywhere: a curve whose top is non-causal says nothing of
    // the system's lag, and clamped to zero it would vote for zero.
    peak_from(curve, max_lag_ms, 0).is_some_and(|p| (p - lag_ns).abs() <= GRID_NS as f64)
}

/// The information a correlation `ρ` carries that two Gaussian series are coupled,
/// `−½ ln(1 − ρ²)` per independent sample (0 for ρ ≤ 0). Unlike ρ², it grows without bound as a
/// rigid pair's correlation nears 1, so one clean rigid pair outweighs several loosely
/// correlated neighbours whose peaks sit elsewhere (ρ is capped at 0.9995: noise-free
/// simulations reach 1).
fn information(rho: f64) -> f64 {
    let r = rho.clamp(0.0, 0.9995);
    -0.5 * (1.0 - r * r).ln()
}

fn std_of(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

impl LatencyStage for LatencyTracker {
    fn step(&mut self, ctx: &StepContext<'_>) -> Vec<LatencyEstimate> {
        self.sync_registry(ctx);
        for (id, s) in ctx.streams.all() {
            self.series[id.0 as usize].update(&s.history, &self.cfg);
        }
        let due = self.next_update.is_none_or(|t| ctx.now >= t);
        if due {
            self.next_update = Some(ctx.now + self.cfg.latency_period);
            let links = self.links.lock().map(|l| l.links.clone()).unwrap_or_default();
            let mut gates = Vec::new();
            for si in 0..self.systems.len() {
                self.update_system(ctx, si, &links);
                self.gates(ctx, si, &mut gates);
            }
            if let Ok(mut s) = self.links.lock() {
                s.gates = gates;
            }
        }
        self.systems
            .iter()
            .map(|s| {
                s.estimate.unwrap_or(LatencyEstimate {
                    system: s.id,
                    latency: Duration::ZERO,
                    sigma: self.cfg.max_latency,
                    state: EstimateState::Unknown,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parabola_finds_the_vertex() {
        // y = -(x - 0.3)^2 sampled at -1, 0, 1.
        let f = |x: f64| -(x - 0.3) * (x - 0.3);
        assert!((parabolic_offset(f(-1.0), f(0.0), f(1.0)) - 0.3).abs() < 1e-12);
        assert_eq!(parabolic_offset(1.0, 1.0, 1.0), 0.0);
    }

    #[test]
    fn a_curve_peak_between_grid_steps_is_found_off_the_grid() {
        // A correlation curve peaking at 63.7 ms on the 10 ms grid from -300 ms: its peak is
        // found between the grid steps (the shape is parabolic near the top, as a smooth
        // cross-correlation is), not snapped to 60 or 70 ms.
        let curve: Vec<f64> = (0..61)
            .map(|i| {
                let lag = (i * 10 - 300) as f64;
                0.9 - 1e-4 * (lag - 63.7).powi(2)
            })
            .collect();
        let p = curve_peak(&curve, 300).unwrap() / 1e6;
        assert!((p - 63.7).abs() < 0.01, "{p}");
        assert!(peaks_at(&curve, 70e6, 300) && !peaks_at(&curve, 80e6, 300));
    }

    /// A sample cannot arrive before it was true: a curve whose highest point is 207 ms ahead
    /// (loosely correlated body neighbours early in an IMU-suit run) gives its best causal lag,
    /// and a curve peaking at -2 ms (a system with no latency, under noise) gives zero, not a
    /// negative latency.
    #[test]
    fn a_latency_is_never_negative() {
        let curve = |f: &dyn Fn(f64) -> f64| -> Vec<f64> {
            (0..61).map(|i| f((i * 10 - 300) as f64)).collect()
        };
        let two_peaks = curve(&|lag: f64| {
            0.9 * (-((lag + 207.0) / 30.0).powi(2)).exp()
                + 0.6 * (-((lag - 12.0) / 30.0).powi(2)).exp()
        });
        let p = curve_peak(&two_peaks, 300).unwrap() / 1e6;
        assert!((p - 12.0).abs() < 3.0, "{p}");
        let at_zero = curve(&|lag: f64| 0.9 - 1e-4 * (lag + 2.0).powi(2));
        assert_eq!(curve_peak(&at_zero, 300), Some(0.0));
    }

    #[test]
    fn one_rigid_pair_outweighs_loose_neighbours() {
        // One pair at ρ 0.99 carries more information than three at ρ 0.8 together, and none
        // is negative or infinite.
        assert!(information(0.99) > 3.0 * information(0.8));
        assert_eq!(information(-0.5), 0.0);
        assert!(information(1.0).is_finite());
    }
}
