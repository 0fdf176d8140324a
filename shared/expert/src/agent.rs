//! The expert's networks: a Gaussian actor and a value critic, two tanh MLPs on the policy
//! observation. An action dimension with finite bounds is the squashed Gaussian sample
//! `low + (high - low) sigmoid(u)` (a motor in [-1, 1]: `tanh(u / 2)`); an unbounded one is
//! `u`. PPO's ratio needs only the Gaussian density of `u`, which the rollout keeps: the
//! squash's Jacobian does not depend on the parameters and cancels.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// `log sigma` is clamped to this range, the mean to `[-MEAN_LIMIT, MEAN_LIMIT]`.
const LOG_STD_RANGE: (f32, f32) = (-5.0, 1.0);
const MEAN_LIMIT: f32 = 5.0;
/// Bounds wider than this are taken as no bounds (`TaskSpec::scalar`'s are +-1e9): the
/// action is the Gaussian sample itself.
const UNBOUNDED_RANGE: f32 = 1e6;
/// Scale of the mean head's initial weights: the first actions are near the centre of the range.
const MEAN_HEAD_GAIN: f32 = 1e-2;

/// The sizes and bounds an agent is built from (saved with its weights).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentConfig {
    pub task: String,
    /// The policy observation's dimensions the networks read: those that vary within the task
    /// ([`varying_inputs`]); a constant input is what a bias already is.
    pub inputs: Vec<usize>,
    /// `inputs.len()`.
    pub obs_dim: usize,
    pub action_dim: usize,
    pub hidden: Vec<usize>,
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    /// 1 for the dimensions the task uses; the others are 0 and carry no log-probability.
    pub action_mask: Vec<f32>,
    /// The Gaussian's standard deviation at initialization.
    #[serde(default = "one")]
    pub initial_std: f32,
}

fn one() -> f32 {
    1.0
}

impl AgentConfig {
    pub fn init(&self, device: &Device) -> Agent {
        let mlp = |device: &Device| {
            let mut layers = Vec::new();
            let mut width = self.obs_dim;
            for &h in &self.hidden {
                layers.push(LinearConfig::new(width, h).init(device));
                width = h;
            }
            (layers, width)
        };
        let (actor, width) = mlp(device);
        let (critic, _) = mlp(device);
        let head = LinearConfig::new(width, self.action_dim).init(device);
        let mean = Linear {
            weight: Param::from_tensor(head.weight.val().mul_scalar(MEAN_HEAD_GAIN).detach()),
            bias: head
                .bias
                .map(|b| Param::from_tensor(b.val().mul_scalar(0.0).detach())),
        };
        Agent {
            actor,
            mean,
            log_std: Param::from_tensor(Tensor::full(
                [self.action_dim],
                self.initial_std.ln(),
                device,
            )),
            critic,
            value: LinearConfig::new(width, 1).init(device),
        }
    }

    /// The networks' input rows of policy-observation rows `obs`.
    pub fn select(&self, obs: &[f32], policy_obs_dim: usize) -> Vec<f32> {
        obs.chunks(policy_obs_dim)
            .flat_map(|row| self.inputs.iter().map(move |&i| row[i]))
            .collect()
    }

    /// The executed action of a pre-squash sample `u` (one row).
    pub fn squash(&self, u: &[f32]) -> Vec<f32> {
        u.iter()
            .enumerate()
            .map(|(i, &x)| {
                let (lo, hi) = (self.action_low[i], self.action_high[i]);
                let a = if lo.is_finite() && hi.is_finite() && hi - lo < UNBOUNDED_RANGE {
                    lo + (hi - lo) / (1.0 + (-x).exp())
                } else {
                    x
                };
                a * self.action_mask[i]
            })
            .collect()
    }
}

#[derive(Module, Debug)]
pub struct Agent {
    actor: Vec<Linear>,
    mean: Linear,
    log_std: Param<Tensor<1>>,
    critic: Vec<Linear>,
    value: Linear,
}

fn trunk(layers: &[Linear], x: Tensor<2>) -> Tensor<2> {
    layers.iter().fold(x, |h, l| l.forward(h).tanh())
}

impl Agent {
    /// The Gaussian's mean `[B, A]` and log standard deviation `[A]` at observations `[B, O]`.
    pub fn distribution(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<1>) {
        let mean = self
            .mean
            .forward(trunk(&self.actor, obs))
            .clamp(-MEAN_LIMIT, MEAN_LIMIT);
        (mean, self.log_std())
    }

    /// The Gaussian's (clamped) log standard deviation `[A]`; it does not depend on the state.
    pub fn log_std(&self) -> Tensor<1> {
        self.log_std.val().clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1)
    }

    /// The value of observations `[B, O]`: `[B]`.
    pub fn value(&self, obs: Tensor<2>) -> Tensor<1> {
        self.value.forward(trunk(&self.critic, obs)).squeeze_dim(1)
    }
}

/// `log N(u; mean, exp(log_std))` summed over the dimensions where `mask` is 1, per row.
pub fn gaussian_log_prob(
    u: Tensor<2>,
    mean: Tensor<2>,
    log_std: Tensor<1>,
    mask: Tensor<1>,
) -> Tensor<1> {
    let log_std = log_std.unsqueeze_dim::<2>(0);
    let z = (u - mean) * log_std.clone().neg().exp();
    let per_dim =
        (z.clone() * z).mul_scalar(-0.5) - log_std - 0.5 * (2.0 * std::f32::consts::PI).ln();
    (per_dim * mask.unsqueeze_dim::<2>(0))
        .sum_dim(1)
        .squeeze_dim(1)
}

/// The same density on plain numbers (one row), as the rollout computes it.
pub fn gaussian_log_prob_row(u: &[f32], mean: &[f32], log_std: &[f32], mask: &[f32]) -> f32 {
    let c = 0.5 * (2.0 * std::f32::consts::PI).ln();
    (0..u.len())
        .map(|i| {
            let z = (u[i] - mean[i]) / log_std[i].exp();
            mask[i] * (-0.5 * z * z - log_std[i] - c)
        })
        .sum()
}

/// The policy-observation dimensions that take more than one value over `episodes` episodes of
/// uniformly random actions on `task` (seeds from `seed`). On a Kinetix level most of the 679
/// values (masses, shapes, roles, joint layout, inactive slots) never change.
pub fn varying_inputs(task: &str, episodes: usize, seed: u64) -> anyhow::Result<Vec<usize>> {
    use rand::{Rng, SeedableRng};
    let mut t = rtexpo_tasks::make_task(task)?;
    let spec = t.spec().clone();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let first = t.reset(seed).policy;
    let mut varies = vec![false; first.len()];
    for e in 0..episodes {
        let mut obs = t.reset(seed + e as u64).policy;
        loop {
            for (v, (a, b)) in varies.iter_mut().zip(obs.iter().zip(&first)) {
                *v |= (a - b).abs() > 1e-6;
            }
            let action: Vec<f32> = (0..spec.action_dim)
                .map(|i| {
                    let (lo, hi) = (spec.action_low[i].max(-1.0), spec.action_high[i].min(1.0));
                    rng.random_range(lo..=hi)
                })
                .collect();
            let step = t.step(&action);
            if step.done() {
                break;
            }
            obs = step.obs.policy;
        }
    }
    Ok((0..varies.len()).filter(|&i| varies[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtexpo_nets::device;

    #[test]
    fn the_tensor_and_the_row_log_densities_agree_and_skip_masked_dimensions() {
        let dev = device::inference();
        let (u, mean, log_std, mask) = (
            vec![0.3, -1.0, 2.0, 0.5, 0.1, 0.0],
            vec![0.0, -0.5, 1.0, 0.4, 0.2, 0.1],
            vec![0.0, -1.0, 0.5, -0.2],
            vec![1.0, 1.0, 0.0, 1.0],
        );
        let row0 = gaussian_log_prob_row(&u[..4], &mean[..4], &log_std, &mask);
        let t = |v: Vec<f32>, r: usize| Tensor::<2>::from_data(TensorData::new(v, [r, 4]), &dev);
        let one = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [4]), &dev);
        let u2 = [u[..4].to_vec(), u[2..6].to_vec()].concat();
        let m2 = [mean[..4].to_vec(), mean[2..6].to_vec()].concat();
        let lp: Vec<f32> =
            gaussian_log_prob(t(u2, 2), t(m2, 2), one(log_std.clone()), one(mask.clone()))
                .try_into_vec_as::<f32>()
                .unwrap();
        let row1 = gaussian_log_prob_row(&u[2..6], &mean[2..6], &log_std, &mask);
        assert!(
            (lp[0] - row0).abs() < 1e-5 && (lp[1] - row1).abs() < 1e-5,
            "{lp:?} {row0} {row1}"
        );
        // The masked dimension changes nothing.
        let mut far = u[..4].to_vec();
        far[2] = 100.0;
        assert_eq!(
            gaussian_log_prob_row(&far, &mean[..4], &log_std, &mask),
            row0
        );
    }

    #[test]
    fn actions_are_squashed_into_their_bounds_and_masked() {
        let cfg = AgentConfig {
            task: "t".into(),
            inputs: vec![0],
            obs_dim: 1,
            action_dim: 3,
            hidden: vec![4],
            action_low: vec![-1.0, 0.0, -1e9],
            action_high: vec![1.0, 1.0, 1e9],
            action_mask: vec![1.0, 1.0, 1.0],
            initial_std: 1.0,
        };
        let a = cfg.squash(&[0.0, 0.0, 7.0]);
        assert_eq!(a, vec![0.0, 0.5, 7.0]);
        let a = cfg.squash(&[50.0, -50.0, -3.0]);
        assert!(a[0] <= 1.0 && a[0] > 0.99 && a[1] >= 0.0 && a[1] < 0.01 && a[2] == -3.0);
        let masked = AgentConfig {
            action_mask: vec![1.0, 0.0, 1.0],
            ..cfg
        };
        assert_eq!(masked.squash(&[0.0, 3.0, 1.0])[1], 0.0);
    }
}
