//! Normalization statistics of observations and actions, fitted on the demonstrations and
//! stored in every checkpoint so all processes see the same inputs.

use serde::{Deserialize, Serialize};

/// Smallest standard deviation used when dividing (constant and masked dimensions).
const MIN_STD: f32 = 1e-3;
/// Normalized observations are clipped to this range (robust to out-of-distribution states).
const OBS_CLIP: f32 = 10.0;

/// Per-dimension mean and standard deviation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Stats {
    /// Half the 1st-to-99th percentile range per value, `(q99 - q01) / 2`, over `rows` (each
    /// of length `dim`; at least the smallest std). pi0.5 normalizes actions with these
    /// quantiles ([q01, q99] -> [-1, 1]); the edit scale is a fraction of this range.
    pub fn quantile_half_range<'a>(
        dim: usize,
        rows: impl IntoIterator<Item = &'a [f32]>,
    ) -> Vec<f32> {
        let mut cols: Vec<Vec<f32>> = vec![Vec::new(); dim];
        for row in rows {
            assert_eq!(
                row.len(),
                dim,
                "quantile_half_range: row of length {}",
                row.len()
            );
            for (c, &x) in cols.iter_mut().zip(row) {
                c.push(x);
            }
        }
        cols.into_iter()
            .map(|mut c| {
                if c.is_empty() {
                    return MIN_STD;
                }
                c.sort_by(f32::total_cmp);
                let at = |q: f64| c[((c.len() - 1) as f64 * q).round() as usize];
                (0.5 * (at(0.99) - at(0.01))).max(MIN_STD)
            })
            .collect()
    }

    /// Fits mean and std over `rows` (each of length `dim`).
    pub fn fit<'a>(dim: usize, rows: impl IntoIterator<Item = &'a [f32]>) -> Self {
        let mut sum = vec![0f64; dim];
        let mut sq = vec![0f64; dim];
        let mut n = 0usize;
        for row in rows {
            assert_eq!(
                row.len(),
                dim,
                "Stats::fit: row of length {} for dim {dim}",
                row.len()
            );
            for (i, &x) in row.iter().enumerate() {
                sum[i] += x as f64;
                sq[i] += (x as f64) * (x as f64);
            }
            n += 1;
        }
        let n = n.max(1) as f64;
        let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        let std = sq
            .iter()
            .zip(&sum)
            .map(|(q, s)| ((q / n - (s / n).powi(2)).max(0.0).sqrt() as f32).max(MIN_STD))
            .collect();
        Self { mean, std }
    }

    /// Identity statistics (mean 0, std 1).
    pub fn identity(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Normalizes `x` in place; `x.len()` is a multiple of `dim` (several rows).
    pub fn normalize(&self, x: &mut [f32]) {
        let d = self.dim();
        for (i, v) in x.iter_mut().enumerate() {
            *v = (*v - self.mean[i % d]) / self.std[i % d].max(MIN_STD);
        }
    }

    /// Inverse of [`Self::normalize`].
    pub fn denormalize(&self, x: &mut [f32]) {
        let d = self.dim();
        for (i, v) in x.iter_mut().enumerate() {
            *v = *v * self.std[i % d].max(MIN_STD) + self.mean[i % d];
        }
    }

    fn check(&self, what: &str) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.mean.len() == self.std.len(),
            "normalization: {what} mean has {} values but std has {}",
            self.mean.len(),
            self.std.len()
        );
        anyhow::ensure!(
            self.mean.iter().chain(&self.std).all(|v| v.is_finite()),
            "normalization: {what} statistics contain a non-finite value"
        );
        Ok(())
    }
}

/// Observation and action statistics of a policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    pub obs: Stats,
    pub action: Stats,
}

impl Normalizer {
    /// Normalizes observations and clips them to +-10 (NaN becomes 0).
    pub fn obs(&self, x: &mut [f32]) {
        self.obs.normalize(x);
        for v in x.iter_mut() {
            *v = if v.is_nan() {
                0.0
            } else {
                v.clamp(-OBS_CLIP, OBS_CLIP)
            };
        }
    }

    pub fn validate(&self, obs_dim: usize, action_dim: usize) -> anyhow::Result<()> {
        self.obs.check("observation")?;
        self.action.check("action")?;
        anyhow::ensure!(
            self.obs.dim() == obs_dim,
            "normalization: observation statistics have {} dims, the model expects {obs_dim}",
            self.obs.dim()
        );
        anyhow::ensure!(
            self.action.dim() == action_dim,
            "normalization: action statistics have {} dims, the model expects {action_dim}",
            self.action.dim()
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::Stats;

    #[test]
    fn quantile_half_range_spans_the_1st_to_99th_percentile() {
        // 0, 1, ..., 100: q01 = 1, q99 = 99; a constant column gets the smallest std.
        let rows: Vec<[f32; 2]> = (0..=100).map(|i| [i as f32, 3.0]).collect();
        let r = Stats::quantile_half_range(2, rows.iter().map(|r| r.as_slice()));
        assert_eq!(r[0], 49.0);
        assert_eq!(r[1], super::MIN_STD);
    }
}
