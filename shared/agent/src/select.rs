//! The one edit-and-select step (paper section 4.2, eq. OTF):
//!
//! ```text
//! e_j  ~ pi_edit(. | s, a_j)                       one edit per base window a_j
//! a*   = argmax_{a' in {a_1..a_N, a_1+e_1..a_N+e_N}} min(Q_i, Q_k)(s, a'),   i, k ~ U{ensemble}
//! ```
//!
//! Batched over groups: `B` observations, each with its own `N` base windows, scored in one
//! forward pass per network. The actor uses `B = 1, N = 32` on the latest observation; the
//! learner's backup uses `B = 64, N = 1` (the survivor of the noise filter and its edit).

use burn::prelude::*;
use rand::Rng;
use rand_distr::StandardNormal;
use rtexpo_nets::critic::CriticEnsemble;
use rtexpo_nets::edit::EditPolicy;
use rtexpo_nets::select::best_in_groups;

/// Two distinct ensemble members, uniformly.
pub fn sample_pair(ensemble: usize, rng: &mut impl Rng) -> (usize, usize) {
    let i = rng.random_range(0..ensemble);
    let mut k = rng.random_range(0..ensemble - 1);
    if k >= i {
        k += 1;
    }
    (i, k)
}

/// What [`edit_and_select`] chose for every group.
#[derive(Debug, Clone)]
pub struct Selection {
    /// Per group: the index among its 2N candidates (`< N`: base window, `>= N`: edited).
    pub best: Vec<usize>,
    /// Per group: the chosen window, standardized (`[B, D]`).
    pub window: Tensor<2>,
    /// Per group: its score, min of the two critics (`[B]`).
    pub q: Tensor<1>,
    /// Every candidate's score, `B x 2N` values, group-major (for logging).
    pub scores: Vec<f32>,
    /// The edits in edit units (`[-beta, beta]`, see [`crate::InputNorm::action_half_range`]),
    /// `[B * N, D]`.
    pub edits: Tensor<2>,
}

impl Selection {
    /// Whether group `b` chose an edited window.
    pub fn edited(&self, b: usize, n: usize) -> bool {
        self.best[b] >= n
    }
}

/// Edits the `N` standardized base windows of each of the `B` observations and selects the
/// best of the `2N` by `min(Q_pair)`. `obs: [B, O]` standardized critic observations,
/// `windows: [B * N, D]` group-major. The edit policy's output (in `[-beta, beta]`, edit
/// units) enters the standardized window multiplied by `edit_gain` (`D` values, see
/// [`crate::nets::ActorNetsHeader::edit_gain`]). Runs on whatever device the inputs live on;
/// the caller passes inference-device networks (no gradient).
#[allow(clippy::too_many_arguments)]
pub fn edit_and_select(
    critic: &CriticEnsemble,
    pair: (usize, usize),
    edit: &EditPolicy,
    edit_scale: f32,
    edit_gain: &[f32],
    obs: Tensor<2>,
    windows: Tensor<2>,
    n: usize,
    rng: &mut impl Rng,
) -> anyhow::Result<Selection> {
    let [b, o] = obs.dims();
    let [rows, d] = windows.dims();
    anyhow::ensure!(
        rows == b * n,
        "edit_and_select: {rows} windows for {b} observations x {n} candidates"
    );
    let device = obs.device();
    let repeat = |x: Tensor<2>, k: usize| -> Tensor<2> {
        x.reshape([b, 1, o]).repeat_dim(1, k).reshape([b * k, o])
    };
    let noise: Vec<f32> = (0..rows * d).map(|_| rng.sample(StandardNormal)).collect();
    let noise = Tensor::<2>::from_data(TensorData::new(noise, [rows, d]), &device);
    let edits = edit
        .sample(repeat(obs.clone(), n), windows.clone(), noise, edit_scale)
        .edit;
    anyhow::ensure!(
        edit_gain.len() == d,
        "edit_and_select: {} edit gains for windows of {d}",
        edit_gain.len()
    );
    let gain = Tensor::<2>::from_data(TensorData::new(edit_gain.to_vec(), [1, d]), &device);
    let edited = windows.clone() + edits.clone() * gain;
    // [B, 2N, D] group-major: the group's N base windows, then their N edits.
    let candidates = Tensor::cat(
        vec![windows.reshape([b, n, d]), edited.reshape([b, n, d])],
        1,
    )
    .reshape([b * 2 * n, d]);
    let input = Tensor::cat(vec![repeat(obs, 2 * n), candidates.clone()], 1);
    let q = critic.min_pair(input, pair);
    let scores: Vec<f32> = q
        .clone()
        .try_into_vec_as::<f32>()
        .map_err(|e| anyhow::anyhow!("reading Q scores: {e:?}"))?;
    let best = best_in_groups(&scores, 2 * n);
    let rows_idx: Vec<i64> = best
        .iter()
        .enumerate()
        .map(|(g, &i)| (g * 2 * n + i) as i64)
        .collect();
    let idx = Tensor::<1, Int>::from_data(TensorData::new(rows_idx, [b]), &device);
    Ok(Selection {
        best,
        window: candidates.select(0, idx.clone()),
        q: q.select(0, idx),
        scores,
        edits,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rtexpo_nets::critic::CriticConfig;
    use rtexpo_nets::edit::EditConfig;

    #[test]
    fn picks_the_highest_min_pair_score_of_each_group() {
        let device = rtexpo_nets::device::inference();
        let (o, d, n, b) = (5, 6, 4, 3);
        let mut cc = CriticConfig::new(o + d);
        cc.ensemble = 3;
        let critic = cc.init(&device);
        let edit = EditConfig::new(o, d, 0.1).init(&device);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let obs: Vec<f32> = (0..b * o).map(|i| (i as f32 * 0.37).sin()).collect();
        let win: Vec<f32> = (0..b * n * d).map(|i| (i as f32 * 0.11).cos()).collect();
        let obs = Tensor::<2>::from_data(TensorData::new(obs, [b, o]), &device);
        let win = Tensor::<2>::from_data(TensorData::new(win, [b * n, d]), &device);
        let gain = vec![1.0; d];
        let s = edit_and_select(&critic, (0, 2), &edit, 0.1, &gain, obs, win, n, &mut rng).unwrap();
        assert_eq!(s.scores.len(), b * 2 * n);
        let q: Vec<f32> = s.q.clone().try_into_vec_as::<f32>().unwrap();
        for g in 0..b {
            let group = &s.scores[g * 2 * n..(g + 1) * 2 * n];
            let max = group.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(group[s.best[g]], max);
            assert!((q[g] - max).abs() < 1e-6);
        }
        let e: Vec<f32> = s.edits.try_into_vec_as::<f32>().unwrap();
        assert!(
            e.iter().all(|v| v.abs() <= 0.1 + 1e-6),
            "edits bounded by beta"
        );
        let (i, k) = sample_pair(10, &mut rng);
        assert!(i != k && i < 10 && k < 10);
    }
}
