//! `xrfusion evaluate-spooky-hands DIR`: the real paired recordings of the thesis's user study
//! (`shared/data/spooky-hands`): Leap Motion (optical, on the headset, intermittent), Perception
//! Neuron (IMU glove, always on, drifting) and OptiTrack (reference), wrist positions in cm in the
//! head frame, one line per frame at ~90 Hz, no timestamps.
//!
//! xrfusion calibrates the Perception Neuron stream into the Leap Motion frame from the data alone
//! (position only: a rigid fit over the frames where the Leap saw the hand, both hands pooled),
//! fuses both per hand ([`PointFusion`]: Leap with a view-angle confidence, PN with a learned
//! drift offset), and only for evaluation rigidly aligns each output (ours, the thesis's fused
//! result, PN alone; one transform per output and recording, both hands pooled, fitted on the
//! evaluated frames) to OptiTrack. Errors over frames 100-500, mean ± sd, in cm.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use xrfusion_engine::fusion::points::{kabsch, optical_confidence, PointFusion, PointFusionConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The folder with `test1/`, `test2/`, `balltest/`.
    pub dir: PathBuf,
}

/// The Leap's "no hand" placeholder (cm): it reports this pose when it does not see the hand.
const LEAP_IDLE: [f64; 3] = [8.7207, 56.646, -85.0709];
const RATE_HZ: f64 = 90.0;
const EVAL: std::ops::Range<usize> = 100..500;

fn read(path: &Path) -> Result<Vec<Vector3<f64>>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|e| format!("{}:{}: {e}", path.display(), i + 1))?;
            if v.len() != 3 {
                return Err(format!("{}:{}: expected 3 numbers", path.display(), i + 1));
            }
            Ok(Vector3::new(v[0], v[1], v[2]))
        })
        .collect()
}

fn leap_sees(p: &Vector3<f64>, left: bool) -> bool {
    let idle =
        Vector3::new(LEAP_IDLE[0], if left { -LEAP_IDLE[1] } else { LEAP_IDLE[1] }, LEAP_IDLE[2]);
    (p - idle).norm() > 1.0
}

struct Hand {
    opti: Vec<Vector3<f64>>,
    leap: Vec<Vector3<f64>>,
    pn: Vec<Vector3<f64>>,
    thesis: Vec<Vector3<f64>>,
    left: bool,
}

fn stats(e: &[f64]) -> (f64, f64) {
    let n = e.len().max(1) as f64;
    let m = e.iter().sum::<f64>() / n;
    let v = e.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, v.sqrt())
}

/// Errors (cm) of each hand's output after one rigid alignment of both hands to OptiTrack.
fn aligned_errors(hands: &[Hand], out: &[Vec<Vector3<f64>>]) -> Vec<Vec<f64>> {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for (h, o) in hands.iter().zip(out) {
        for i in EVAL {
            if i < h.opti.len() && h.opti[i] != Vector3::zeros() {
                a.push(o[i]);
                b.push(h.opti[i]);
            }
        }
    }
    let t = kabsch(&a, &b).unwrap_or_else(nalgebra::Isometry3::identity);
    hands
        .iter()
        .zip(out)
        .map(|(h, o)| {
            EVAL.filter(|&i| i < h.opti.len() && h.opti[i] != Vector3::zeros())
                .map(|i| (t.transform_point(&o[i].into()).coords - h.opti[i]).norm())
                .collect()
        })
        .collect()
}

pub fn run(args: Args) -> Result<(), String> {
    println!("| recording | hand | Leap (when tracking) | Perception Neuron | thesis fused | xrfusion | frames with a position |");
    println!("|---|---|---|---|---|---|---|");
    let mut all_ok = true;
    for rec in ["test1", "test2", "balltest"] {
        let d = args.dir.join(rec);
        let mut hands = Vec::new();
        for (s, pn, left) in [("l", "PN_LeftHand", true), ("r", "PN_RightHand", false)] {
            hands.push(Hand {
                opti: read(&d.join(format!("Optitrack_hand_{s}.csv")))?,
                leap: read(&d.join(format!("LeapPosition_hand_{s}.csv")))?,
                pn: read(&d.join(format!("{pn}.csv")))?,
                thesis: read(&d.join(format!("Fused_hand_{s}.csv")))?,
                left,
            });
        }
        // Calibration PN -> Leap from the data alone: frames where the Leap saw a hand.
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for h in &hands {
            for i in 0..h.leap.len().min(h.pn.len()) {
                if leap_sees(&h.leap[i], h.left) {
                    a.push(h.pn[i]);
                    b.push(h.leap[i]);
                }
            }
        }
        // Handedness from the data: the Leap's frame may be mirrored against the glove's (the
        // README warns of it); fit both and keep the one the rigid fit explains better.
        let mirror = |v: &Vector3<f64>| Vector3::new(v.x, -v.y, v.z);
        let rms = |t: &nalgebra::Isometry3<f64>, b: &[Vector3<f64>]| {
            (a.iter()
                .zip(b)
                .map(|(p, q)| (t.transform_point(&(*p).into()).coords - q).norm_squared())
                .sum::<f64>()
                / a.len().max(1) as f64)
                .sqrt()
        };
        let bm: Vec<Vector3<f64>> = b.iter().map(mirror).collect();
        let direct = kabsch(&a, &b).ok_or("too few frames where the Leap sees a hand")?;
        let mirrored = kabsch(&a, &bm).ok_or("too few frames where the Leap sees a hand")?;
        let flip = rms(&mirrored, &bm) < rms(&direct, &b);
        let leap_from_pn = if flip { mirrored } else { direct };
        let leap_at = |v: &Vector3<f64>| if flip { mirror(v) } else { *v };
        let cfg = PointFusionConfig {
            accel_density: 2.0e5,
            drift_density: 30.0,
            drift_tau_s: f64::INFINITY,
            precise_sigma: 2.0,
            drifting_sigma: 0.5,
            gate: 16.27,
        };
        let mut outs = Vec::new();
        for h in &hands {
            let mut f = PointFusion::new(cfg);
            let n = h.pn.len().min(h.leap.len());
            let mut o = Vec::with_capacity(n);
            for i in 0..n {
                let pn = leap_from_pn.transform_point(&h.pn[i].into()).coords;
                // The Leap looks forward (+x) from the headset, ~70° half field of view, ~60 cm.
                let precise = leap_sees(&h.leap[i], h.left).then(|| {
                    let z = leap_at(&h.leap[i]);
                    (z, optical_confidence(&z, &Vector3::x(), 70f64.to_radians(), 60.0))
                });
                o.push(f.step(i as f64 / RATE_HZ, pn, precise));
            }
            outs.push(o);
        }
        eprintln!(
            "{rec}: Leap frame {} relative to the glove",
            if flip { "mirrored (y)" } else { "same handedness" }
        );
        let ours = aligned_errors(&hands, &outs);
        let thesis =
            aligned_errors(&hands, &hands.iter().map(|h| h.thesis.clone()).collect::<Vec<_>>());
        let pn = aligned_errors(&hands, &hands.iter().map(|h| h.pn.clone()).collect::<Vec<_>>());
        for (k, h) in hands.iter().enumerate() {
            // The Leap alone, where it tracks (as in the data README, no alignment).
            let leap: Vec<f64> = EVAL
                .filter(|&i| h.opti[i] != Vector3::zeros() && leap_sees(&h.leap[i], h.left))
                .map(|i| (h.leap[i] - h.opti[i]).norm())
                .collect();
            let (o, t, p, l) = (stats(&ours[k]), stats(&thesis[k]), stats(&pn[k]), stats(&leap));
            let ok = o.0 < t.0 && o.0 < p.0;
            all_ok &= ok;
            println!(
                "| {rec} | {} | {:.1} ± {:.1} | {:.1} ± {:.1} | {:.1} ± {:.1} | **{:.1} ± {:.1}**{} | {}/{} |",
                if h.left { "L" } else { "R" },
                l.0, l.1, p.0, p.1, t.0, t.1, o.0, o.1,
                if ok { "" } else { " (not better)" },
                outs[k].len(),
                outs[k].len()
            );
        }
    }
    println!(
        "\nerrors against OptiTrack over frames 100-500 in cm, mean ± sd; PN, thesis and xrfusion \
         each after one rigid alignment (both hands) to OptiTrack; Leap as recorded"
    );
    if all_ok {
        Ok(())
    } else {
        Err("xrfusion did not beat both the thesis's fused result and PN alone on every row".into())
    }
}
