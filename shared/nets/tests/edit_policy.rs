//! The edit policy's samples stay inside [-beta, beta] and its log-probability is the density of
//! the squashed, scaled Gaussian.

use burn::prelude::*;
use rtexpo_nets::device;
use rtexpo_nets::edit::{EditConfig, std_at_log_prob};

#[test]
fn edits_are_bounded_and_log_prob_matches_the_change_of_variables() {
    let dev = device::inference();
    dev.seed(3);
    let (obs_dim, d, beta) = (5, 4, 0.1f32);
    let policy = EditConfig {
        hidden: vec![16, 16],
        ..EditConfig::new(obs_dim, d, beta)
    }
    .init(&dev);
    let b = 3;
    let obs: Vec<f32> = (0..b * obs_dim).map(|i| (i as f32 * 0.7).sin()).collect();
    let win: Vec<f32> = (0..b * d).map(|i| (i as f32 * 0.3).cos()).collect();
    let noise: Vec<f32> = (0..b * d).map(|i| (i as f32 * 1.3).sin() * 2.0).collect();
    let t = |v: &Vec<f32>, c| Tensor::<2>::from_data(TensorData::new(v.clone(), [b, c]), &dev);
    let (mean, log_std) = policy.distribution(t(&obs, obs_dim), t(&win, d));
    let s = policy.sample(t(&obs, obs_dim), t(&win, d), t(&noise, d), beta);
    let edit: Vec<f32> = s.edit.try_into_vec_as().unwrap();
    let lp: Vec<f32> = s.log_prob.try_into_vec_as().unwrap();
    let mean: Vec<f32> = mean.try_into_vec_as().unwrap();
    let log_std: Vec<f32> = log_std.try_into_vec_as().unwrap();
    assert!(edit.iter().all(|e| e.abs() <= beta));
    #[allow(clippy::needless_range_loop)]
    for row in 0..b {
        let mut expect = 0f64;
        for j in 0..d {
            let k = row * d + j;
            let sigma = (log_std[k] as f64).exp();
            let u = mean[k] as f64 + sigma * noise[k] as f64;
            let z = (u - mean[k] as f64) / sigma;
            let log_n = -0.5 * z * z - sigma.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
            // e = beta tanh(u): de/du = beta (1 - tanh(u)^2)
            expect += log_n - (beta as f64 * (1.0 - u.tanh().powi(2))).ln();
            assert!(((edit[k] as f64) - beta as f64 * u.tanh()).abs() < 1e-5);
        }
        assert!(
            (lp[row] as f64 - expect).abs() < 1e-2 * expect.abs().max(1.0),
            "{} vs {expect}",
            lp[row]
        );
    }
}

#[test]
fn a_policy_started_at_its_target_entropy_has_small_centred_edits_at_that_entropy() {
    let dev = device::inference();
    dev.seed(5);
    let (obs_dim, d, beta) = (6, 56, 0.1f32);
    // The paper's target entropy -D/2: log pi of the [-1, 1] output is D/2, 0.5 per value.
    let std = std_at_log_prob(0.5);
    assert!((0.13..0.17).contains(&std), "sigma {std}");
    let policy = EditConfig {
        initial_std: Some(std),
        ..EditConfig::new(obs_dim, d, beta)
    }
    .init(&dev);
    let b = 256;
    let obs: Vec<f32> = (0..b * obs_dim)
        .map(|i| (i as f32 * 0.7).sin() * 2.0)
        .collect();
    let win: Vec<f32> = (0..b * d).map(|i| (i as f32 * 0.3).cos()).collect();
    let noise = Tensor::<2>::random([b, d], burn::tensor::Distribution::Normal(0.0, 1.0), &dev);
    let t = |v: &Vec<f32>, c| Tensor::<2>::from_data(TensorData::new(v.clone(), [b, c]), &dev);
    let s = policy.sample(t(&obs, obs_dim), t(&win, d), noise, beta);
    let edit: Vec<f32> = s.edit.try_into_vec_as().unwrap();
    let lp: Vec<f32> = s.log_prob.try_into_vec_as().unwrap();
    let n = edit.len() as f32;
    let mean_edit = edit.iter().sum::<f32>() / n;
    let mean_size = edit.iter().map(|e| e.abs()).sum::<f32>() / n;
    // E|beta tanh(sigma z)| ~= beta sigma sqrt(2 / pi) ~= 0.12 beta.
    assert!(mean_edit.abs() < 0.01 * beta, "mean edit {mean_edit}");
    assert!(
        (0.09 * beta..0.15 * beta).contains(&mean_size),
        "mean |edit| {mean_size}"
    );
    // log pi of the unit output, per value: the target 0.5.
    let unit = lp.iter().sum::<f32>() / b as f32 / d as f32 + beta.ln();
    assert!((unit - 0.5).abs() < 0.1, "log pi per value {unit}");
}

#[test]
fn a_policy_started_at_its_target_entropy_trains() {
    use burn::optim::{AdamConfig, GradientsParams};
    let dev = device::training();
    dev.seed(7);
    let (obs_dim, d, beta) = (3, 4, 0.1f32);
    let mut policy = EditConfig {
        hidden: vec![8],
        initial_std: Some(std_at_log_prob(0.5)),
        ..EditConfig::new(obs_dim, d, beta)
    }
    .init(&dev);
    let mut adam = AdamConfig::new().init();
    let mut means = Vec::new();
    for _ in 0..2 {
        let obs = Tensor::<2>::ones([2, obs_dim], &dev);
        let win = Tensor::<2>::zeros([2, d], &dev);
        let noise = Tensor::<2>::zeros([2, d], &dev);
        // Push every edit up: the mean must move (the rescaled heads are trainable leaves).
        let s = policy.sample(obs, win, noise, beta);
        means.push(s.edit.clone().mean().into_scalar::<f32>());
        let loss = s.edit.neg().mean();
        let grads = GradientsParams::from_grads(loss.backward(), &policy);
        policy = adam.step(1e-2, policy, grads);
    }
    assert!(means[1] > means[0], "edits {means:?}");
}
