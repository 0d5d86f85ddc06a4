//! `xrfusion evaluate-spooky-hands DIR`: the real paired recordings of the thesis's user study
//! (`shared/data/spooky-hands`): Leap Motion (optical, on the headset, intermittent), Perception
//! Neuron (IMU glove, always on, drifting) and OptiTrack (reference), wrist positions in cm in the
//! head frame, one line per frame at ~90 Hz, no timestamps.
//!
//! Reading rules (each established from the files themselves, see [`load`]):
//! - `0 0 0` is "not tracking" for every system.
//! - The Leap reports a constant placeholder pose when it sees no hand (≈ 8.7, ±56.6, -85.1);
//!   it is the pose that recurs to within a tenth of a millimetre, which a tracked hand never does.
//! - OptiTrack is not in the head frame of the other files but in an axis permutation of it; the
//!   signed permutation (rotation or mirror) is the one that puts it on the Leap where both track.
//!
//! With those rules the first table reproduces the data README (errors without any alignment).
//!
//! xrfusion then works from the Leap and PN streams alone (OptiTrack is only scored against): it
//! estimates PN's delay against the Leap and calibrates PN into the Leap frame (a rigid fit robust
//! to PN's glitches, both hands pooled, position only; both share the game engine's head frame,
//! which the data confirms), estimates the statistics of PN's residual drift from the frames the
//! Leap sees (its spread, and whether it decorrelates with time, with the path the hand travels,
//! or both: [`drift_model`]; on these recordings it follows the path, 20-40 cm, not the clock),
//! and fuses both per hand
//! ([`PointFusion`], a complementary filter: PN's motion, PN's offset from the Leap learned where
//! the Leap sees the hand with a view-angle confidence, carried through the Leap's gaps and fading
//! out as the drift decorrelates; the correction at a hand-over is blended in at 2 cm per
//! frame). Every frame gets a position (PN's dropouts are held). For evaluation every
//! output (ours, the thesis's fused result, PN alone) gets the same treatment: one rigid
//! alignment per output and recording, both hands pooled, fitted on the evaluated frames. Errors
//! over frames 100-500, mean ± sd, in cm.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Isometry3, Matrix3, Vector3};
use xrfusion_engine::calibrate::solve::kabsch;
use xrfusion_engine::fusion::points::{optical_confidence, PointFusion, PointFusionConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The folder with `test1/`, `test2/`, `balltest/`.
    pub dir: PathBuf,
}

type Track = Vec<Option<Vector3<f64>>>;

const RATE_HZ: f64 = 90.0;
const EVAL: Range<usize> = 100..500;
/// The largest PN delay against the Leap searched for (frames, either sign): ±110 ms.
const MAX_LAG_FRAMES: i64 = 10;
/// The longest separation over which PN's drift statistics are measured (frames): 2 s.
const MAX_DRIFT_SEPARATION: usize = 180;

fn read_points(path: &Path) -> Result<Vec<Vector3<f64>>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| format!("{}:{}: {e}", path.display(), i + 1))?;
            match v[..] {
                [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok(Vector3::new(x, y, z)),
                _ => Err(format!("{}:{}: expected 3 finite numbers", path.display(), i + 1)),
            }
        })
        .collect()
}

/// `0 0 0` means the system did not track the hand in that frame.
fn tracked(samples: &[Vector3<f64>]) -> Track {
    samples.iter().map(|p| (*p != Vector3::zeros()).then_some(*p)).collect()
}

/// The Leap's "no hand" pose: the position that recurs (to 0.1 mm) in at least a tenth of the
/// frames. A tracked hand jitters by millimetres, so it never repeats that exactly that often.
fn placeholder(track: &Track) -> Option<Vector3<f64>> {
    let seen: Vec<Vector3<f64>> = track.iter().flatten().copied().collect();
    let (count, pose) = seen
        .iter()
        .map(|p| (seen.iter().filter(|q| (*q - p).norm() < 0.01).count(), *p))
        .max_by_key(|(n, _)| *n)?;
    (count * 10 >= track.len()).then_some(pose)
}

/// The Leap track with its placeholder frames marked as not tracking.
fn leap_track(samples: &[Vector3<f64>]) -> Track {
    let mut t = tracked(samples);
    if let Some(idle) = placeholder(&t) {
        for p in &mut t {
            if p.is_some_and(|p| (p - idle).norm() < 0.01) {
                *p = None;
            }
        }
    }
    t
}

/// An always-on stream with its rare dropouts held at the nearest earlier (or, at the start,
/// later) sample; `None` if it never tracked.
fn held(track: &Track) -> Option<Vec<Vector3<f64>>> {
    let mut last = *track.iter().flatten().next()?;
    Some(
        track
            .iter()
            .map(|p| {
                if let Some(p) = p {
                    last = *p;
                }
                last
            })
            .collect(),
    )
}

/// The 48 signed axis permutations (24 rotations, 24 mirrors).
fn axis_swaps() -> Vec<Matrix3<f64>> {
    let perms = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let mut out = Vec::new();
    for p in perms {
        for signs in 0..8 {
            let mut m = Matrix3::zeros();
            for (row, &col) in p.iter().enumerate() {
                m[(row, col)] = if signs >> row & 1 == 1 { -1.0 } else { 1.0 };
            }
            out.push(m);
        }
    }
    out
}

struct Hand {
    left: bool,
    /// OptiTrack in the head frame (after the axis swap).
    opti: Track,
    leap: Track,
    pn: Vec<Vector3<f64>>,
    thesis: Vec<Vector3<f64>>,
}

struct Recording {
    hands: Vec<Hand>,
    /// The axis swap that maps the OptiTrack files into the head frame.
    opti_axes: Matrix3<f64>,
}

/// The recording in `dir`: both hands, every file cut to the shortest, the OptiTrack axis swap
/// chosen as the one with the smallest mean distance to the Leap over the frames both track.
fn load(dir: &Path) -> Result<Recording, String> {
    let mut raw = Vec::new();
    for (s, pn, left) in [("l", "PN_LeftHand", true), ("r", "PN_RightHand", false)] {
        let file = |name: String| read_points(&dir.join(name));
        raw.push((
            left,
            tracked(&file(format!("Optitrack_hand_{s}.csv"))?),
            leap_track(&file(format!("LeapPosition_hand_{s}.csv"))?),
            tracked(&file(format!("{pn}.csv"))?),
            tracked(&file(format!("Fused_hand_{s}.csv"))?),
        ));
    }
    let n = raw.iter().map(|h| h.1.len().min(h.2.len()).min(h.3.len()).min(h.4.len())).min();
    let n = n.unwrap_or(0);
    let both: Vec<(Vector3<f64>, Vector3<f64>)> =
        raw.iter().flat_map(|h| (0..n).filter_map(|i| Some((h.1[i]?, h.2[i]?)))).collect();
    let mean_distance = |m: &Matrix3<f64>| {
        both.iter().map(|(o, l)| (m * o - l).norm()).sum::<f64>() / both.len() as f64
    };
    let opti_axes = axis_swaps()
        .into_iter()
        .min_by(|a, b| mean_distance(a).total_cmp(&mean_distance(b)))
        .filter(|_| !both.is_empty())
        .ok_or_else(|| format!("{}: OptiTrack and the Leap never track together", dir.display()))?;
    let always = |t: &Track, what: &str| {
        held(&t[..n].to_vec()).ok_or_else(|| format!("{}: {what} never tracks", dir.display()))
    };
    let mut hands = Vec::new();
    for (left, opti, leap, pn, thesis) in raw {
        hands.push(Hand {
            left,
            opti: opti[..n].iter().map(|o| o.map(|o| opti_axes * o)).collect(),
            leap: leap[..n].to_vec(),
            pn: always(&pn, "Perception Neuron")?,
            thesis: always(&thesis, "the thesis's fused output")?,
        });
    }
    Ok(Recording { hands, opti_axes })
}

fn stats(e: &[f64]) -> (f64, f64) {
    let n = e.len().max(1) as f64;
    let m = e.iter().sum::<f64>() / n;
    let v = e.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, v.sqrt())
}

/// The evaluated frames of a hand: frames 100-500 where OptiTrack tracks.
fn evaluated(h: &Hand) -> impl Iterator<Item = (usize, Vector3<f64>)> + '_ {
    EVAL.filter_map(|i| Some((i, (*h.opti.get(i)?)?)))
}

/// Errors (cm) of each hand's output without any alignment (the data README's numbers), on the
/// evaluated frames where the output has a position.
fn raw_errors(h: &Hand, out: impl Fn(usize) -> Option<Vector3<f64>>) -> Vec<f64> {
    evaluated(h).filter_map(|(i, o)| Some((out(i)? - o).norm())).collect()
}

/// Errors (cm) of each hand's output after one rigid alignment of both hands to OptiTrack,
/// fitted on the evaluated frames.
fn aligned_errors(hands: &[Hand], out: &[Vec<Vector3<f64>>]) -> Vec<Vec<f64>> {
    let pairs: Vec<(Vector3<f64>, Vector3<f64>)> =
        hands.iter().zip(out).flat_map(|(h, o)| evaluated(h).map(|(i, r)| (o[i], r))).collect();
    let (a, b): (Vec<_>, Vec<_>) = pairs.into_iter().unzip();
    let t = kabsch(&b, &a).unwrap_or_else(Isometry3::identity);
    hands
        .iter()
        .zip(out)
        .map(|(h, o)| {
            evaluated(h).map(|(i, r)| (t.transform_point(&o[i].into()).coords - r).norm()).collect()
        })
        .collect()
}

/// PN sample `i` delayed by `lag` frames (`pn[i + lag]` is what PN reported about frame `i`),
/// clamped to the recording.
fn pn_at(pn: &[Vector3<f64>], i: usize, lag: i64) -> Vector3<f64> {
    pn[(i as i64 + lag).clamp(0, pn.len() as i64 - 1) as usize]
}

/// PN in the Leap frame, from the Leap and PN data alone.
struct Calibration {
    /// PN's delay behind the Leap (frames).
    lag: i64,
    leap_from_pn: Isometry3<f64>,
    /// Median PN → Leap residual (cm).
    residual: f64,
}

impl Calibration {
    fn pn(&self, pn: &[Vector3<f64>], i: usize) -> Vector3<f64> {
        self.leap_from_pn.transform_point(&pn_at(pn, i, self.lag).into()).coords
    }
}

/// The rigid fit of `a` onto `b` that ignores gross outliers (PN glitches, a Leap that confused
/// the hands): refitted three times on the pairs within three times the median residual. Returns
/// the transform and the median residual.
fn robust_fit(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<(Isometry3<f64>, f64)> {
    let residuals = |t: &Isometry3<f64>| -> Vec<f64> {
        a.iter().zip(b).map(|(p, q)| (t.transform_point(&(*p).into()).coords - q).norm()).collect()
    };
    let median = |r: &[f64]| {
        let mut r = r.to_vec();
        r.sort_by(f64::total_cmp);
        r[r.len() / 2]
    };
    // `kabsch(b, a)` maps `a` onto `b`.
    let mut t = kabsch(b, a)?;
    for _ in 0..3 {
        let r = residuals(&t);
        let cut = 3.0 * median(&r);
        let (ka, kb): (Vec<_>, Vec<_>) =
            a.iter().zip(b).zip(&r).filter(|(_, e)| **e <= cut).map(|((p, q), _)| (*p, *q)).unzip();
        t = kabsch(&kb, &ka)?;
    }
    Some((t, median(&residuals(&t))))
}

/// The delay and rigid transform that best map PN onto the Leap over the frames the Leap sees a
/// hand (both hands pooled; smallest median residual of [`robust_fit`]). Both are in the game
/// engine's head frame, so no mirror is fitted: [`same_handedness`] checks that from the data.
fn calibrate(hands: &[Hand]) -> Option<Calibration> {
    let mut best: Option<Calibration> = None;
    for lag in -MAX_LAG_FRAMES..=MAX_LAG_FRAMES {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for h in hands {
            for (i, l) in h.leap.iter().enumerate() {
                if let Some(l) = l {
                    a.push(pn_at(&h.pn, i, lag));
                    b.push(*l);
                }
            }
        }
        let Some((t, residual)) = robust_fit(&a, &b) else { continue };
        if best.as_ref().is_none_or(|c| residual < c.residual) {
            best = Some(Calibration { lag, leap_from_pn: t, residual });
        }
    }
    best
}

/// Whether the Leap and PN agree on which side each hand is (the left hand at smaller y than the
/// right one in both, on average over the frames the Leap sees them).
fn same_handedness(hands: &[Hand]) -> bool {
    let side = |h: &Hand| {
        let seen: Vec<usize> = (0..h.leap.len()).filter(|&i| h.leap[i].is_some()).collect();
        let mean = |f: &dyn Fn(usize) -> f64| {
            seen.iter().map(|&i| f(i)).sum::<f64>() / seen.len().max(1) as f64
        };
        (mean(&|i| h.leap[i].map_or(0.0, |l| l.y)), mean(&|i| h.pn[i].y))
    };
    let [l, r] = [&hands[0], &hands[1]].map(side);
    (l.0 < r.0) == (l.1 < r.1)
}

/// PN's residual drift in the Leap frame: a mean-reverting process whose correlation between
/// two frames is `exp(-Δt/τ - Δs/L)`, `Δs` the path PN travelled between them (see
/// [`PointFusionConfig`]).
struct DriftModel {
    /// Stationary variance per axis (cm²).
    var: f64,
    /// Correlation time (s; infinite: time alone does not decorrelate it).
    tau_s: f64,
    /// Correlation length along PN's path (cm; infinite: motion alone does not).
    length: f64,
}

/// [`DriftModel`] from the frames the Leap sees: for every pair of them at most 2 s apart (same
/// hand) the offset `d = leap - pn` gives `E|d(j) - d(i)|² / 3 = 2σ_n² + 2σ_b²(1 - e^{-Δt/τ - Δs/L})`;
/// least squares in `σ_n², σ_b²` for each (τ, L) on log grids (τ 20 ms-20 s, L 1 cm-10 m, each
/// also infinite), the best fit kept. Time-only drift is the `L = ∞` column of the grid, so the
/// data decide whether PN's error follows the clock or the motion.
fn drift_model(hands: &[Hand], cal: &Calibration) -> Option<DriftModel> {
    // (frames apart, path length between, squared offset change per axis)
    let mut pairs: Vec<(usize, f64, f64)> = Vec::new();
    for h in hands {
        let pn: Vec<Vector3<f64>> = (0..h.pn.len()).map(|i| cal.pn(&h.pn, i)).collect();
        let mut path = vec![0.0; pn.len()];
        for i in 1..pn.len() {
            path[i] = path[i - 1] + (pn[i] - pn[i - 1]).norm();
        }
        let off: Vec<(usize, Vector3<f64>)> =
            h.leap.iter().enumerate().filter_map(|(i, l)| Some((i, (*l)? - pn[i]))).collect();
        for (a, &(i, di)) in off.iter().enumerate() {
            for &(j, dj) in off[a + 1..].iter().take_while(|(j, _)| j - i <= MAX_DRIFT_SEPARATION) {
                pairs.push((j - i, path[j] - path[i], (dj - di).norm_squared() / 3.0));
            }
        }
    }
    let grid =
        |lo: f64| (0..=30).map(move |j| lo * 10f64.powf(j as f64 / 10.0)).chain([f64::INFINITY]);
    let (sd, sdd) = pairs.iter().fold((0.0, 0.0), |(a, b), p| (a + p.2, b + p.2 * p.2));
    let n = pairs.len() as f64;
    let mut best: Option<(f64, DriftModel)> = None;
    for length in grid(1.0) {
        let along: Vec<f64> = pairs.iter().map(|p| (-p.1 / length).exp()).collect();
        for tau_s in grid(0.02) {
            let over: Vec<f64> =
                (0..=MAX_DRIFT_SEPARATION).map(|k| (-(k as f64) / RATE_HZ / tau_s).exp()).collect();
            // Least squares for D = a + b·g, g = 1 - e^{-Δt/τ - Δs/L}, from the sums.
            let (mut sg, mut sgg, mut sgd) = (0.0, 0.0, 0.0);
            for (p, e) in pairs.iter().zip(&along) {
                let g = 1.0 - over[p.0] * e;
                sg += g;
                sgg += g * g;
                sgd += g * p.2;
            }
            let det = n * sgg - sg * sg;
            // Both scales infinite (g ≡ 0) or too few pairs: nothing to fit.
            if det <= 1e-9 * n * n {
                continue;
            }
            let b = ((n * sgd - sg * sd) / det).max(0.0);
            let a = ((sd - b * sg) / n).max(0.0);
            let sse =
                sdd + n * a * a + b * b * sgg + 2.0 * a * b * sg - 2.0 * a * sd - 2.0 * b * sgd;
            if best.as_ref().is_none_or(|(e, _)| sse < *e) {
                best = Some((sse, DriftModel { var: b / 2.0, tau_s, length }));
            }
        }
    }
    best.map(|(_, m)| m)
}

/// The white noise (1σ, cm) of a tracked stream from its second differences over consecutive
/// frames: `var(x[i-1] - 2x[i] + x[i+1]) = 6σ²` for white noise (motion adds to it, so this is an
/// upper bound at 90 Hz hand speeds).
fn white_sigma<'a>(tracks: impl Iterator<Item = &'a Track>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for t in tracks {
        for w in t.windows(3) {
            if let [Some(a), Some(b), Some(c)] = w {
                s += (a - 2.0 * b + c).norm_squared() / 3.0;
                n += 1;
            }
        }
    }
    (n > 0).then(|| (s / n as f64 / 6.0).sqrt())
}

/// The fused wrist per hand (Leap frame), one position per frame.
fn fuse(hands: &[Hand], cal: &Calibration, cfg: PointFusionConfig) -> Vec<Vec<Vector3<f64>>> {
    hands
        .iter()
        .map(|h| {
            let mut f = PointFusion::new(cfg);
            (0..h.pn.len())
                .map(|i| {
                    // The Leap looks forward (+x) from the headset: ~70° half field of view,
                    // reliable to ~60 cm.
                    let precise = h.leap[i].map(|z| {
                        (z, optical_confidence(&z, &Vector3::x(), 70f64.to_radians(), 60.0))
                    });
                    f.step(i as f64 / RATE_HZ, cal.pn(&h.pn, i), precise)
                })
                .collect()
        })
        .collect()
}

/// The largest frame-to-frame step of a trajectory (cm).
fn largest_step(track: &[Vector3<f64>]) -> f64 {
    track.windows(2).map(|w| (w[1] - w[0]).norm()).fold(0.0, f64::max)
}

fn fmt(s: (f64, f64)) -> String {
    format!("{:.1} ± {:.1}", s.0, s.1)
}

pub fn run(args: Args) -> Result<(), String> {
    const RECORDINGS: [&str; 3] = ["test1", "test2", "balltest"];
    let mut recs = Vec::new();
    for name in RECORDINGS {
        recs.push(load(&args.dir.join(name))?);
    }

    println!(
        "Reading check: errors against OptiTrack without any alignment (the data README's table)"
    );
    println!();
    println!("| recording | hand | Leap (when tracking) | Perception Neuron | thesis fused | Leap tracks (frames 100-500) | OptiTrack axes (head = M · file) |");
    println!("|---|---|---|---|---|---|---|");
    for (name, rec) in RECORDINGS.iter().zip(&recs) {
        let m = rec.opti_axes;
        for h in &rec.hands {
            let seen = EVAL.filter(|&i| h.leap.get(i).is_some_and(Option::is_some)).count();
            println!(
                "| {name} | {} | {} | {} | {} | {:.0}% | [{:+.0} {:+.0} {:+.0}; {:+.0} {:+.0} {:+.0}; {:+.0} {:+.0} {:+.0}] |",
                if h.left { "L" } else { "R" },
                fmt(stats(&raw_errors(h, |i| h.leap[i]))),
                fmt(stats(&raw_errors(h, |i| Some(h.pn[i])))),
                fmt(stats(&raw_errors(h, |i| Some(h.thesis[i])))),
                100.0 * seen as f64 / EVAL.len() as f64,
                m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(1, 0)], m[(1, 1)], m[(1, 2)],
                m[(2, 0)], m[(2, 1)], m[(2, 2)],
            );
        }
    }
    println!();
    println!("| recording | hand | Perception Neuron | thesis fused | xrfusion | frames with a position | largest step (cm/frame): xrfusion / PN / thesis | PN delay | PN → Leap median residual | drift σ, τ, L |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut all_ok = true;
    let (mut frames, mut fuse_time) = (0usize, 0.0);
    let started = Instant::now();
    for (name, rec) in RECORDINGS.iter().zip(&recs) {
        let hands = &rec.hands;
        if !same_handedness(hands) {
            return Err(format!("{name}: the Leap and PN disagree on which hand is left"));
        }
        let cal = calibrate(hands)
            .ok_or_else(|| format!("{name}: too few frames where the Leap sees a hand"))?;
        let drift =
            drift_model(hands, &cal).ok_or_else(|| format!("{name}: no drift statistics"))?;
        let leap_sigma = white_sigma(hands.iter().map(|h| &h.leap)).unwrap_or(1.0);
        let cfg = PointFusionConfig {
            drift_variance: drift.var,
            drift_tau_s: drift.tau_s,
            drift_length: drift.length,
            precise_sigma: leap_sigma,
            // χ²₃ 99.9 %
            gate: 16.27,
            // A hand-over moves the hand by at most 2 cm per frame (the fusion's bound on jumps
            // at dropouts, issue 5), 180 cm/s at 90 Hz.
            max_offset_speed: 2.0 * RATE_HZ,
        };
        let t0 = Instant::now();
        let outs = fuse(hands, &cal, cfg);
        fuse_time += t0.elapsed().as_secs_f64();
        frames += outs.iter().map(Vec::len).sum::<usize>();
        let ours = aligned_errors(hands, &outs);
        let thesis =
            aligned_errors(hands, &hands.iter().map(|h| h.thesis.clone()).collect::<Vec<_>>());
        let pn = aligned_errors(hands, &hands.iter().map(|h| h.pn.clone()).collect::<Vec<_>>());
        for (k, h) in hands.iter().enumerate() {
            let (o, t, p) = (stats(&ours[k]), stats(&thesis[k]), stats(&pn[k]));
            let ok = o.0 < t.0 && o.0 < p.0;
            all_ok &= ok;
            println!(
                "| {name} | {} | {} | {} | **{}**{} | {}/{} | {:.0} / {:.0} / {:.0} | {:.0} ms | {:.1} | {:.1}, {:.2} s, {:.0} cm |",
                if h.left { "L" } else { "R" },
                fmt(p),
                fmt(t),
                fmt(o),
                if ok { "" } else { " (not better)" },
                outs[k].len(),
                h.pn.len(),
                largest_step(&outs[k]),
                largest_step(&h.pn),
                largest_step(&h.thesis),
                cal.lag as f64 * 1000.0 / RATE_HZ,
                cal.residual,
                drift.var.sqrt(),
                drift.tau_s,
                drift.length,
            );
        }
    }
    println!(
        "\nerrors against OptiTrack over frames 100-500 in cm, mean ± sd; every column after one \
         rigid alignment (both hands pooled) per output and recording, fitted on those frames"
    );
    println!(
        "timing: {frames} hand-frames fused in {:.1} ms ({:.2} µs per hand-frame); calibration, \
         drift estimation, fusion and scoring of all recordings {:.0} ms",
        fuse_time * 1e3,
        fuse_time * 1e6 / frames.max(1) as f64,
        started.elapsed().as_secs_f64() * 1e3
    );
    if all_ok {
        Ok(())
    } else {
        Err("xrfusion did not beat both the thesis's fused result and PN alone on every row".into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, rows: &[[f64; 3]]) {
        let text: String = rows.iter().map(|r| format!("{} {} {}\n", r[0], r[1], r[2])).collect();
        std::fs::write(dir.join(name), text).unwrap();
    }

    /// A tiny recording: OptiTrack stored as (head y, -head x, head z); the Leap reports a
    /// placeholder pose in 8 of 12 frames and `0 0 0` in one.
    #[test]
    fn reading_rules_placeholder_zero_frames_and_opti_axes() {
        let dir = std::env::temp_dir().join(format!("xrfusion-spooky-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let n = 12;
        for (s, pn, side) in [("l", "PN_LeftHand", -1.0), ("r", "PN_RightHand", 1.0)] {
            // The hand in the head frame (x forward, y toward the right hand, z up).
            let hand: Vec<[f64; 3]> =
                (0..n).map(|i| [40.0 + i as f64, side * (20.0 + i as f64 * 0.5), -20.0]).collect();
            let opti: Vec<[f64; 3]> = hand.iter().map(|h| [-h[1], h[0], h[2]]).collect();
            let idle = [8.72, side * 56.65, -85.07];
            let leap: Vec<[f64; 3]> = (0..n)
                .map(|i| match i {
                    3 => [0.0; 3],
                    4..=6 => [hand[i][0] + 1.0, hand[i][1], hand[i][2]],
                    _ => idle,
                })
                .collect();
            write(&dir, &format!("Optitrack_hand_{s}.csv"), &opti);
            write(&dir, &format!("LeapPosition_hand_{s}.csv"), &leap);
            write(&dir, &format!("{pn}.csv"), &hand);
            write(&dir, &format!("Fused_hand_{s}.csv"), &hand);
        }
        let rec = load(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        for h in &rec.hands {
            let seen: Vec<usize> = (0..n).filter(|&i| h.leap[i].is_some()).collect();
            assert_eq!(seen, vec![4, 5, 6], "left {}", h.left);
            // OptiTrack lands on the PN (true) hand exactly, with the left hand at y < 0.
            for i in 0..n {
                assert!((h.opti[i].unwrap() - h.pn[i]).norm() < 1e-9);
            }
            assert_eq!(h.opti[0].unwrap().y < 0.0, h.left);
        }
        assert!((rec.opti_axes.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_lines_are_a_clear_error() {
        let dir = std::env::temp_dir().join(format!("xrfusion-spooky-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("a.csv"), "1 2 3\n1 2\n").unwrap();
        std::fs::write(dir.join("b.csv"), "1 2 NaN\n").unwrap();
        let a = read_points(&dir.join("a.csv")).unwrap_err();
        let b = read_points(&dir.join("b.csv")).unwrap_err();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(a.contains("a.csv:2"), "{a}");
        assert!(b.contains("b.csv:1"), "{b}");
    }

    /// Deterministic standard normal samples (xorshift64* and Box-Muller), so the test needs no
    /// random-number crate.
    fn normals(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed.max(1);
        let mut uniform = move || {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            ((s.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        move || (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos()
    }

    /// A synthetic recording (cm): the hand moves for 2 s out of every 4 s (±30 cm, up to
    /// 90 cm/s); PN = hand + a mean-reverting drift (σ 2 cm per axis) that decorrelates either
    /// with time (0.5 s) or with the hand's path (30 cm), smoothed over 0.1 s as an IMU suit's is
    /// (so that PN's path is mostly the hand's: the fit measures the path on PN); the Leap = hand,
    /// seen 1.5 s out of every 2.5 s.
    fn drifting_hands(by_motion: bool, seed: u64) -> Vec<Hand> {
        let mut normal = normals(seed);
        let n: usize = 3000;
        [true, false]
            .into_iter()
            .map(|left| {
                let (mut phase, mut b) = (0.0, Vector3::zeros());
                let mut hand: Vec<Vector3<f64>> = Vec::new();
                let mut drift: Vec<Vector3<f64>> = Vec::new();
                for i in 0..n {
                    if (i as f64 / RATE_HZ) % 4.0 < 2.0 {
                        phase += 1.0 / RATE_HZ;
                    }
                    let y = if left { -20.0 } else { 20.0 };
                    let p = Vector3::new(40.0 + 30.0 * (3.0 * phase).sin(), y, -30.0);
                    let ds = hand.last().map_or(0.0, |q| (p - q).norm());
                    let decay =
                        if by_motion { (-ds / 30.0).exp() } else { (-1.0 / (RATE_HZ * 0.5)).exp() };
                    let w = Vector3::new(normal(), normal(), normal());
                    b = decay * b + (1.0 - decay * decay).sqrt() * 2.0 * w;
                    hand.push(p);
                    drift.push(b);
                }
                let pn = (0..n)
                    .map(|i| {
                        let w = &drift[i.saturating_sub(4)..(i + 5).min(n)];
                        hand[i] + w.iter().sum::<Vector3<f64>>() / w.len() as f64
                    })
                    .collect::<Vec<_>>();
                let leap: Track = (0..n).map(|i| (i % 225 < 135).then_some(hand[i])).collect();
                Hand { left, opti: leap.clone(), leap, thesis: pn.clone(), pn }
            })
            .collect()
    }

    #[test]
    fn drift_model_tells_a_clock_driven_drift_from_a_motion_driven_one() {
        let identity = Calibration { lag: 0, leap_from_pn: Isometry3::identity(), residual: 0.0 };
        let clock = drift_model(&drifting_hands(false, 7), &identity).unwrap();
        let motion = drift_model(&drifting_hands(true, 7), &identity).unwrap();
        for m in [&clock, &motion] {
            assert!((1.5..2.5).contains(&m.var.sqrt()), "σ {}", m.var.sqrt());
        }
        assert!(clock.tau_s > 0.25 && clock.tau_s < 1.0, "τ {}", clock.tau_s);
        assert!(clock.length > 150.0, "L {}", clock.length);
        assert!(motion.length > 15.0 && motion.length < 60.0, "L {}", motion.length);
        assert!(motion.tau_s > 5.0, "τ {}", motion.tau_s);
    }

    #[test]
    fn held_fills_dropouts_of_an_always_on_stream() {
        let p = |x: f64| Some(Vector3::new(x, 0.0, 0.0));
        let h = held(&vec![None, p(1.0), None, p(3.0)]).unwrap();
        assert_eq!(h.iter().map(|v| v.x).collect::<Vec<_>>(), vec![1.0, 1.0, 1.0, 3.0]);
        assert!(held(&vec![None, None]).is_none());
    }
}
