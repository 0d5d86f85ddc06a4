//! Sample selection for observability, and naming degenerate motion.
//!
//! A [`Pool`] keeps one link's paired samples so that they add information: the device's
//! orientation (stage frame, 0.3 rad cells of its rotation vector) and position (0.15 m cells)
//! are binned and each cell holds only a few samples, the newest replacing the oldest once it
//! is a few seconds old. So a user who keeps turning the same way does not crowd out the rare
//! sample about another axis, the pool spreads over the working volume, and old samples age
//! out (forgetting) while refinement continues. Times are host-clock [`Timestamp`]s of when the
//! pair was true.

use std::collections::{HashMap, VecDeque};

use nalgebra::{Matrix3, Vector3};

use super::solve::Pair;
use crate::math::so3;
use crate::time::Timestamp;

/// Pool tunables.
#[derive(Clone, Copy, Debug)]
pub struct PoolConfig {
    pub cell_rotation_rad: f64,
    pub cell_position_m: f64,
    pub per_cell: usize,
    /// A cell's oldest sample is replaced only once it is at least this old (s).
    pub refresh_s: f64,
    /// Minimum time between two accepted samples (s): consecutive samples share their noise
    /// (interpolation, jitter), so denser sampling adds little.
    pub min_spacing_s: f64,
    pub max_samples: usize,
    /// Samples older than this are dropped (s).
    pub max_age_s: f64,
}

impl Default for PoolConfig {
    fn default() -> Self {
        PoolConfig {
            cell_rotation_rad: 0.3,
            cell_position_m: 0.15,
            per_cell: 3,
            refresh_s: 5.0,
            min_spacing_s: 0.03,
            max_samples: 240,
            max_age_s: 300.0,
        }
    }
}

type Cell = [i32; 6];

#[derive(Clone, Debug)]
struct Item {
    t: Timestamp,
    cell: Cell,
    pair: Pair,
}

/// One link's selected samples.
#[derive(Clone, Debug, Default)]
pub struct Pool {
    items: VecDeque<Item>,
    counts: HashMap<Cell, usize>,
    last: Option<Timestamp>,
}

impl Pool {
    pub fn len(&self) -> usize {
        self.items.len()
    }
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
    pub fn clear(&mut self) {
        self.items.clear();
        self.counts.clear();
        self.last = None;
    }

    /// Offers a pair true at `t`; returns whether it was kept.
    pub fn offer(&mut self, t: Timestamp, pair: Pair, cfg: &PoolConfig) -> bool {
        if let Some(l) = self.last {
            if (t - l).as_secs_f64() < cfg.min_spacing_s {
                return false;
            }
        }
        let rv = so3::log(&pair.a.rotation) / cfg.cell_rotation_rad;
        let p = pair.a.translation.vector / cfg.cell_position_m;
        let cell = [
            rv.x.floor() as i32,
            rv.y.floor() as i32,
            rv.z.floor() as i32,
            p.x.floor() as i32,
            p.y.floor() as i32,
            p.z.floor() as i32,
        ];
        let count = self.counts.get(&cell).copied().unwrap_or(0);
        if count >= cfg.per_cell {
            // Replace the cell's oldest sample if it is old enough (forgetting), else skip.
            let Some(i) = self.items.iter().position(|it| it.cell == cell) else {
                return false;
            };
            if (t - self.items[i].t).as_secs_f64() < cfg.refresh_s {
                return false;
            }
            self.items.remove(i);
        } else {
            *self.counts.entry(cell).or_insert(0) += 1;
        }
        self.items.push_back(Item { t, cell, pair });
        self.last = Some(t);
        self.expire(t, cfg);
        true
    }

    fn expire(&mut self, now: Timestamp, cfg: &PoolConfig) {
        while let Some(front) = self.items.front() {
            let old = (now - front.t).as_secs_f64() > cfg.max_age_s;
            if !(old || self.items.len() > cfg.max_samples) {
                break;
            }
            let cell = front.cell;
            self.items.pop_front();
            if let Some(c) = self.counts.get_mut(&cell) {
                *c -= 1;
                if *c == 0 {
                    self.counts.remove(&cell);
                }
            }
        }
    }

    /// The pairs, each weighted by exponential forgetting with time constant `tau_s` at `now`.
    pub fn pairs(
        &self,
        link: usize,
        now: Timestamp,
        tau_s: f64,
    ) -> impl Iterator<Item = Pair> + '_ {
        self.items.iter().map(move |it| {
            let age = (now - it.t).as_secs_f64().max(0.0);
            Pair { link, weight: (-age / tau_s).exp().max(1e-3), ..it.pair }
        })
    }
}

/// Names the degeneracy of the device motion behind `pairs`, if any: too little rotation
/// (with or without translation), or rotation about a single axis. The analysis is the scatter
/// of world-frame relative rotations `Log(R_Ai · R_ref⁻¹)` per link (ref: the link's first
/// sample), pooled over links; its principal spreads say how many axes were excited.
pub fn degeneracy(pairs: &[Pair], links: usize) -> Option<String> {
    if pairs.len() < 8 {
        return Some("too few informative samples yet".into());
    }
    let mut scatter = Matrix3::zeros();
    let mut n = 0.0;
    let mut pos_lo = Vector3::repeat(f64::MAX);
    let mut pos_hi = Vector3::repeat(f64::MIN);
    for l in 0..links {
        let mut refr = None;
        for p in pairs.iter().filter(|p| p.link == l) {
            let r0 = *refr.get_or_insert(p.a.rotation);
            let w = so3::log(&(p.a.rotation * r0.inverse()));
            scatter += w * w.transpose();
            n += 1.0;
            pos_lo = pos_lo.inf(&p.a.translation.vector);
            pos_hi = pos_hi.sup(&p.a.translation.vector);
        }
    }
    if n < 1.0 {
        return Some("too few informative samples yet".into());
    }
    let eig = (scatter / n).symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let s1 = eig.eigenvalues[idx[0]].max(0.0).sqrt();
    let s2 = eig.eigenvalues[idx[1]].max(0.0).sqrt();
    let extent = (pos_hi - pos_lo).norm();
    // 0.15 rad (≈ 9°) RMS: below it, rotation axes are dominated by noise (algorithms.md §1.3).
    if s1 < 0.15 {
        return Some(if extent > 0.2 {
            "pure translation: the devices moved but hardly rotated".into()
        } else {
            "too little rotation: move the tracked devices more".into()
        });
    }
    // A second axis with under 0.05 rad (≈ 3°) RMS: one direction of Y and of each X's
    // translation along the axis is unobservable.
    if s2 < 0.05 {
        let axis = eig.eigenvectors.column(idx[0]).into_owned();
        return Some(format!(
            "single-axis rotation about ({:.2}, {:.2}, {:.2}) in stage space: rotate about other axes too",
            axis.x, axis.y, axis.z
        ));
    }
    None
}
