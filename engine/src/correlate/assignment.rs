//! Joint assignment of one system's streams to runtime devices, with a "not attached" option and
//! exclusivity (a device takes at most one stream of a system), maximising the summed
//! log-likelihood ratios; and the margin of each assigned pair over the best assignment without
//! it (how many nats the runner-up explanation is behind).
//!
//! Solved exactly with the Hungarian algorithm (O(n³), n = streams + devices; a few tens here):
//! rows are streams, columns the devices plus one null column per stream (cost 0); a pair costs
//! `−llr`, so a pair with negative evidence never beats "not attached".

/// `scores[s][d]`: evidence (nats) that stream `s` is attached to device `d`, against "not
/// attached". Returns, per stream, the assigned device (or `None`) and the assignment's total.
pub fn best_assignment(scores: &[Vec<f64>]) -> (Vec<Option<usize>>, f64) {
    let n = scores.len();
    if n == 0 {
        return (Vec::new(), 0.0);
    }
    let m = scores.iter().map(|r| r.len()).max().unwrap_or(0);
    let cols = m + n;
    let cost = |i: usize, j: usize| -> f64 {
        if j < m {
            match scores[i].get(j) {
                Some(v) if v.is_finite() => -v,
                _ => 1e12,
            }
        } else {
            0.0
        }
    };
    let cols_of = hungarian(n, cols, cost);
    let mut out = vec![None; n];
    let mut total = 0.0;
    for (i, &j) in cols_of.iter().enumerate() {
        if j < m && scores[i].get(j).is_some_and(|v| v.is_finite() && *v > 0.0) {
            out[i] = Some(j);
            total += scores[i][j];
        }
    }
    (out, total)
}

/// The margin of each assigned pair: total of the best assignment minus the total of the best
/// assignment that forbids that pair. `None` for unassigned streams.
pub fn margins(scores: &[Vec<f64>], assigned: &[Option<usize>], total: f64) -> Vec<Option<f64>> {
    assigned
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let j = (*a)?;
            let mut s = scores.to_vec();
            s[i][j] = f64::NEG_INFINITY;
            let (_, t) = best_assignment(&s);
            Some(total - t)
        })
        .collect()
}

/// Minimum-cost assignment of `n` rows to distinct columns among `m ≥ n` (Jonker-Volgenant style
/// shortest augmenting paths with potentials). Returns the column of each row.
fn hungarian(n: usize, m: usize, cost: impl Fn(usize, usize) -> f64) -> Vec<usize> {
    // 1-based arrays as in the classic formulation; p[j] = row matched to column j.
    let inf = f64::INFINITY;
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=m {
                if !used[j] {
                    let cur = cost(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![0; n];
    for j in 1..=m {
        if p[j] > 0 {
            out[p[j] - 1] = j - 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exclusive_assignment_with_null_and_margins() {
        // Stream 0 fits device 0 best, stream 1 fits device 0 a little less and device 1 not at
        // all; stream 2 fits nothing.
        let s = vec![vec![20.0, -5.0], vec![15.0, -3.0], vec![-1.0, -2.0]];
        let (a, total) = best_assignment(&s);
        assert_eq!(a, vec![Some(0), None, None]);
        assert_eq!(total, 20.0);
        let m = margins(&s, &a, total);
        assert_eq!(m[0], Some(5.0), "runner-up: stream 1 takes device 0");
        assert_eq!(m[1], None);
        let s = vec![vec![10.0, 9.0], vec![9.5, 1.0]];
        let (a, total) = best_assignment(&s);
        assert_eq!(a, vec![Some(1), Some(0)]);
        assert!((total - 18.5).abs() < 1e-12);
        assert_eq!(best_assignment(&[]).0, Vec::<Option<usize>>::new());
    }

    #[test]
    fn matches_brute_force_on_random_matrices() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let n = rng.gen_range(1..5);
            let m = rng.gen_range(1..4);
            let s: Vec<Vec<f64>> =
                (0..n).map(|_| (0..m).map(|_| rng.gen_range(-10.0..10.0)).collect()).collect();
            let (_, total) = best_assignment(&s);
            // Brute force: each stream picks a device or none, devices distinct.
            fn rec(i: usize, s: &[Vec<f64>], used: &mut Vec<bool>) -> f64 {
                if i == s.len() {
                    return 0.0;
                }
                let mut best = rec(i + 1, s, used);
                for j in 0..s[i].len() {
                    if !used[j] && s[i][j] > 0.0 {
                        used[j] = true;
                        best = best.max(s[i][j] + rec(i + 1, s, used));
                        used[j] = false;
                    }
                }
                best
            }
            let bf = rec(0, &s, &mut vec![false; m]);
            assert!((bf - total).abs() < 1e-9, "{s:?}: {bf} vs {total}");
        }
    }
}
