//! Latency of each external system from the data: normalised cross-correlation (NCC) of angular
//! speeds against the runtime devices.
//!
//! Every `latency_period`, per system: for each contributing (stream, device) pair, the NCC of
//! the device's `‖ω‖` (host time) with the stream's `‖ω‖` (arrival time) over the last
//! `latency_window`, at lags in `±max_latency`: a coarse curve on the 10 ms grid, then a fine
//! curve at 1 ms steps (the stream's series linearly interpolated) around the coarse peak. Lag τ
//! pairs device time t with stream time t + τ, so the peak is `latency = arrival − true time`.
//! Pairs: once the identification has links in the system, only linked (weight 1) and candidate
//! (weight ½) pairs; before that, each stream with its best-correlating device if that peak is
//! at least `min_unlinked_correlation` (weight ρ²). Only windows whose device motion varies
//! (`min_omega_std`) count.
//!
//! The weighted curves are accumulated with exponential forgetting in a short and a long
//! accumulator; the estimate is the long one's peak (parabolic sub-sample refinement), unless the
//! short one has disagreed for three periods running (the latency changed), when the long one is
//! restarted from the short one. Sigma: the spread of single-period peaks over the long
//! accumulator's span, divided by the root of the number of independent windows in it.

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
const FINE_HALF: i64 = 15; // ±15 ms fine search around the coarse peak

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

/// An accumulated lag curve (coarse 10 ms bins and fine 1 ms bins over `±max_lag`).
#[derive(Clone, Debug)]
struct Accumulator {
    coarse: Vec<f64>,
    coarse_w: f64,
    fine: Vec<f64>,
    fine_w: Vec<f64>,
    /// Seconds of data (forgotten like the curves).
    span_s: f64,
}

impl Accumulator {
    fn new(n_coarse: usize, n_fine: usize) -> Self {
        Accumulator {
            coarse: vec![0.0; n_coarse],
            coarse_w: 0.0,
            fine: vec![0.0; n_fine],
            fine_w: vec![0.0; n_fine],
            span_s: 0.0,
        }
    }
    fn decay(&mut self, f: f64) {
        self.coarse.iter_mut().for_each(|v| *v *= f);
        self.coarse_w *= f;
        self.fine.iter_mut().for_each(|v| *v *= f);
        self.fine_w.iter_mut().for_each(|v| *v *= f);
        self.span_s *= f;
    }
    fn coarse_peak(&self) -> Option<usize> {
        if self.coarse_w <= 0.0 {
            return None;
        }
        let (i, _) = self.coarse.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
        Some(i)
    }
    /// The refined peak (ns offset from -max_lag), from the fine bins near the coarse peak.
    fn peak(&self, max_lag_ms: i64) -> Option<f64> {
        let c = self.coarse_peak()? as i64 * 10;
        let n = self.fine.len() as i64;
        let wmax = self.fine_w.iter().cloned().fold(0.0, f64::max);
        if wmax <= 0.0 {
            return Some(c as f64 * 1e6 - max_lag_ms as f64 * 1e6);
        }
        let val = |i: i64| -> Option<f64> {
            if i < 0 || i >= n {
                return None;
            }
            let w = self.fine_w[i as usize];
            (w >= 0.3 * wmax).then(|| self.fine[i as usize] / w)
        };
        let mut best: Option<(i64, f64)> = None;
        for i in (c - FINE_HALF)..=(c + FINE_HALF) {
            if let Some(v) = val(i) {
                if best.is_none_or(|b| v > b.1) {
                    best = Some((i, v));
                }
            }
        }
        let Some((i, v)) = best else { return Some(c as f64 * 1e6 - max_lag_ms as f64 * 1e6) };
        let off = match (val(i - 1), val(i + 1)) {
            (Some(a), Some(b)) => parabolic_offset(a, v, b),
            _ => 0.0,
        };
        Some(((i as f64 + off) - max_lag_ms as f64) * 1e6)
    }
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
        let n_fine = (2 * self.max_lag_ms() + 1) as usize;
        for (id, info) in ctx.streams.systems() {
            if !self.systems.iter().any(|s| s.id == id) {
                self.systems.push(SystemLatency {
                    id,
                    kind: info.kind,
                    short: Accumulator::new(n_coarse, n_fine),
                    long: Accumulator::new(n_coarse, n_fine),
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
        let coarse_curve = |dev: &KinSeries, ext: &KinSeries, g0: i64, g1: i64| -> Vec<f64> {
            (-lag_cells..=lag_cells)
                .map(|c| ncc(dev, ext, g0, g1, c * GRID_NS, rotation).map_or(-1.0, |r| r.0))
                .collect()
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
        if !linked.is_empty() {
            for &(s, d, w) in &linked {
                let (dev, ext) = (&self.series[d.0 as usize], &self.series[s.0 as usize]);
                let Some((g0, g1)) = window(dev, ext) else { continue };
                let sd = field_std(dev, g0, g1, rotation);
                if sd < min_std {
                    continue;
                }
                // A pair whose motion varies more has a sharper, less noisy peak: weight it by
                // its variation (relative to the informativeness threshold, capped), and by the
                // stream's signal fraction: the share of its speed series' variance that is not
                // its own measurement noise (a 30 Hz skeleton head's `‖ω‖` is mostly noise).
                let w = w * (sd / (4.0 * min_std)).min(1.0);
                let se = field_std(ext, g0, g1, rotation);
                let noise = ctx.streams.get(s).and_then(|x| x.latest).map_or(0.0, |x| {
                    let (r, p) = super::identify::variances(&x.value);
                    let v = if rotation { r } else { p };
                    2.0 * v / (3.0 * (2.0 * cfg.speed_half_span.as_secs_f64()).powi(2))
                });
                let w = w * signal_fraction(noise, se * se);
                pairs.push((s, d, w, coarse_curve(dev, ext, g0, g1), (g0, g1)));
            }
        } else {
            // No link yet: the system has *one* latency, so the lag is the one at which the
            // streams, each with its best device at that lag, agree best:
            // C(τ) = Σ_s max_d max(0, ρ_sd(τ))². A stream attached to nothing correlates with
            // no device consistently and adds little; every attached one adds at the true lag.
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
                    *t += best * best;
                }
            }
            let Some((peak, _)) = total.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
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
                if m >= cfg.min_unlinked_correlation {
                    pairs.push((s, best.0, m * m, best.1, best.2));
                }
            }
        }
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
            let (nc, nf) = (sys.short.coarse.len(), sys.short.fine.len());
            sys.short = Accumulator::new(nc, nf);
            sys.long = Accumulator::new(nc, nf);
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
        // Fine curves around the short accumulator's coarse peak (it follows changes first),
        // and around the long one's if they differ.
        let mut centres = vec![sys.short.coarse_peak().unwrap_or(0) as i64 * 10];
        if let Some(c) = sys.long.coarse_peak() {
            let c = c as i64 * 10;
            if (c - centres[0]).abs() > FINE_HALF {
                centres.push(c);
            }
        }
        let n_fine = sys.short.fine.len() as i64;
        let mut this_fine: Vec<(i64, f64)> = Vec::new();
        for &centre in &centres {
            for i in (centre - FINE_HALF - 1).max(0)..=(centre + FINE_HALF + 1).min(n_fine - 1) {
                let lag = (i - max_lag) * FINE_NS;
                let mut v = 0.0;
                let mut w = 0.0;
                for (s, d, pw, _, (g0, g1)) in &pairs {
                    let (dev, ext) = (&self.series[d.0 as usize], &self.series[s.0 as usize]);
                    if let Some((r, _)) = ncc(dev, ext, *g0, *g1, lag, rotation) {
                        v += pw * r;
                        w += pw;
                    }
                }
                if w > 0.0 && !this_fine.iter().any(|x| x.0 == i) {
                    this_fine.push((i, v / w));
                    for acc in [&mut sys.short, &mut sys.long] {
                        acc.fine[i as usize] += v;
                        acc.fine_w[i as usize] += w;
                    }
                }
            }
        }
        // This period's own peak, for the spread.
        if let Some(&(i, v)) = this_fine.iter().max_by(|a, b| a.1.total_cmp(&b.1)) {
            let get = |j: i64| this_fine.iter().find(|x| x.0 == j).map(|x| x.1);
            let off = match (get(i - 1), get(i + 1)) {
                (Some(a), Some(b)) => parabolic_offset(a, v, b),
                _ => 0.0,
            };
            sys.peaks.push((ctx.now.as_secs_f64(), ((i - max_lag) as f64 + off) * 1e6));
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
            let (nc, nf) = (sys.short.coarse.len(), sys.short.fine.len());
            sys.short = Accumulator::new(nc, nf);
            sys.long = Accumulator::new(nc, nf);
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
}
