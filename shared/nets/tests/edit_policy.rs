//! The edit policy's samples stay inside [-beta, beta] and its log-probability is the density of
//! the squashed, scaled Gaussian.

use burn::prelude::*;
use rtexpo_nets::device;
use rtexpo_nets::edit::EditConfig;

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
