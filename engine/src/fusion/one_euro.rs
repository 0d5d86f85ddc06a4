//! The One Euro filter (Casiez, Roussel, Vogel, CHI 2012): the jitter/lag baseline fusion must
//! beat. A first-order low-pass whose cutoff rises with speed, `f_c = min_cutoff + beta·|ẋ|`,
//! the speed itself low-passed at `d_cutoff`; `α = 1 / (1 + τ/T_e)`, `τ = 1/(2π f_c)`.
//! Units: positions in metres, times in seconds, cutoffs in Hz.

use nalgebra::Vector3;

/// One Euro filter over a 3-D position.
#[derive(Clone, Debug)]
pub struct OneEuro {
    pub min_cutoff: f64,
    pub beta: f64,
    pub d_cutoff: f64,
    state: Option<(f64, Vector3<f64>, Vector3<f64>)>,
}

fn alpha(cutoff: f64, dt: f64) -> f64 {
    let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff);
    1.0 / (1.0 + tau / dt)
}

impl OneEuro {
    pub fn new(min_cutoff: f64, beta: f64, d_cutoff: f64) -> Self {
        OneEuro { min_cutoff, beta, d_cutoff, state: None }
    }

    /// Filters the sample `x` taken at `t` seconds; returns the filtered value.
    pub fn filter(&mut self, t: f64, x: Vector3<f64>) -> Vector3<f64> {
        match self.state {
            None => {
                self.state = Some((t, x, Vector3::zeros()));
                x
            }
            Some((t0, x0, dx0)) => {
                let dt = (t - t0).max(1e-6);
                let dx = (x - x0) / dt;
                let dx_hat = dx0.lerp(&dx, alpha(self.d_cutoff, dt));
                let cutoff = self.min_cutoff + self.beta * dx_hat.norm();
                let x_hat = x0.lerp(&x, alpha(cutoff, dt));
                self.state = Some((t, x_hat, dx_hat));
                x_hat
            }
        }
    }
}

/// Jitter: RMS (m) of the part of a signal above ~5 Hz, by subtracting a centred moving
/// average of `1/5 s`, over samples at `rate_hz`.
pub fn high_pass_rms(xs: &[Vector3<f64>], rate_hz: f64) -> f64 {
    let half = ((rate_hz / 5.0) / 2.0).round().max(1.0) as usize;
    if xs.len() <= 2 * half {
        return 0.0;
    }
    let mut sum = 0.0;
    let mut n = 0.0;
    for i in half..xs.len() - half {
        let avg: Vector3<f64> =
            xs[i - half..=i + half].iter().sum::<Vector3<f64>>() / (2 * half + 1) as f64;
        sum += (xs[i] - avg).norm_squared();
        n += 1.0;
    }
    (sum / n).sqrt()
}

/// Lag (s): the delay `d` in `[0, max_lag_s]` that best aligns `ys` with `truth` (the estimate
/// at `t` matches the truth at `t - d`), by least squares over samples at `rate_hz`.
pub fn lag_s(truth: &[Vector3<f64>], ys: &[Vector3<f64>], rate_hz: f64, max_lag_s: f64) -> f64 {
    let max_k = (max_lag_s * rate_hz).round() as usize;
    let n = truth.len().min(ys.len());
    let mut best = (f64::INFINITY, 0usize);
    for k in 0..=max_k.min(n.saturating_sub(2)) {
        let e: f64 =
            (k..n).map(|i| (ys[i] - truth[i - k]).norm_squared()).sum::<f64>() / (n - k) as f64;
        if e < best.0 {
            best = (e, k);
        }
    }
    best.1 as f64 / rate_hz
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_euro_smooths_at_rest_and_lag_is_measured() {
        let mut f = OneEuro::new(1.0, 0.0, 1.0);
        let mut out = Vec::new();
        let mut raw = Vec::new();
        for k in 0..900 {
            let t = k as f64 / 90.0;
            let x = Vector3::new(if k % 2 == 0 { 0.01 } else { -0.01 }, 0.0, 0.0);
            raw.push(x);
            out.push(f.filter(t, x));
        }
        assert!(high_pass_rms(&out, 90.0) < 0.3 * high_pass_rms(&raw, 90.0));
        let truth: Vec<_> =
            (0..900).map(|k| Vector3::new((k as f64 / 90.0).sin(), 0.0, 0.0)).collect();
        let delayed: Vec<_> = (0..900).map(|k| truth[k.max(9) - 9]).collect();
        assert!((lag_s(&truth, &delayed, 90.0, 0.3) - 0.1).abs() < 1e-9);
    }
}
