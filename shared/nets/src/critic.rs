//! The REDQ critic ensemble: `E` independent MLPs `Q(s, a)` with LayerNorm (3 x 256 by default).
//! Every Q evaluation samples 2 members and takes their minimum (paper appendix, "Value
//! function").

use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

/// Sizes of one critic and of the ensemble.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriticConfig {
    /// Input size (critic observation + flattened action window).
    pub input_dim: usize,
    pub hidden: Vec<usize>,
    /// Ensemble size.
    pub ensemble: usize,
}

impl CriticConfig {
    pub fn new(input_dim: usize) -> Self {
        Self {
            input_dim,
            hidden: vec![256, 256, 256],
            ensemble: 10,
        }
    }

    pub fn init(&self, device: &Device) -> CriticEnsemble {
        let members = (0..self.ensemble)
            .map(|_| {
                let mut layers = Vec::new();
                let mut norms = Vec::new();
                let mut width = self.input_dim;
                for &h in &self.hidden {
                    layers.push(LinearConfig::new(width, h).init(device));
                    norms.push(LayerNormConfig::new(h).init(device));
                    width = h;
                }
                Critic {
                    layers,
                    norms,
                    head: LinearConfig::new(width, 1).init(device),
                }
            })
            .collect();
        CriticEnsemble { members }
    }
}

/// One Q network: (Linear -> LayerNorm -> ReLU) x depth -> Linear(1).
#[derive(Module, Debug)]
pub struct Critic {
    layers: Vec<Linear>,
    norms: Vec<LayerNorm>,
    head: Linear,
}

impl Critic {
    /// `x: [B, input_dim]` -> `[B]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<1> {
        let mut h = x;
        for (layer, norm) in self.layers.iter().zip(&self.norms) {
            h = relu(norm.forward(layer.forward(h)));
        }
        let b = h.dims()[0];
        self.head.forward(h).reshape([b])
    }

    /// The hidden layers, their LayerNorms and the head (read by [`crate::ensemble::Ensemble`]).
    pub fn parts(&self) -> (&[Linear], &[LayerNorm], &Linear) {
        (&self.layers, &self.norms, &self.head)
    }

    /// A critic from its parts (one LayerNorm per hidden layer).
    pub fn from_parts(layers: Vec<Linear>, norms: Vec<LayerNorm>, head: Linear) -> Self {
        assert_eq!(
            layers.len(),
            norms.len(),
            "Critic::from_parts: one LayerNorm per hidden layer"
        );
        Self {
            layers,
            norms,
            head,
        }
    }
}

/// The ensemble (separate modules measured faster than one batched module here).
#[derive(Module, Debug)]
pub struct CriticEnsemble {
    pub members: Vec<Critic>,
}

impl CriticEnsemble {
    /// Every member's Q: `[E, B]`.
    pub fn forward_all(&self, x: Tensor<2>) -> Tensor<2> {
        Tensor::stack(
            self.members.iter().map(|m| m.forward(x.clone())).collect(),
            0,
        )
    }

    /// The ensemble with every member's output layer at zero (weights and bias): every input
    /// scores 0 until training moves them.
    pub fn with_zero_heads(self, device: &Device) -> Self {
        let members = self
            .members
            .into_iter()
            .map(|m| {
                let width = m.head.weight.dims()[0];
                let head = LinearConfig::new(width, 1)
                    .with_initializer(Initializer::Zeros)
                    .init(device);
                Critic { head, ..m }
            })
            .collect();
        Self { members }
    }

    /// Minimum over the two members `pair`: `[B]`.
    pub fn min_pair(&self, x: Tensor<2>, pair: (usize, usize)) -> Tensor<1> {
        let q0 = self.members[pair.0].forward(x.clone());
        let q1 = self.members[pair.1].forward(x);
        q0.min_pair(q1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_heads_score_every_input_alike_and_keep_the_hidden_layers() {
        let device = crate::device::inference();
        let mut cfg = CriticConfig::new(6);
        cfg.hidden = vec![8, 8];
        cfg.ensemble = 3;
        let fresh = cfg.init(&device);
        let x = Tensor::<2>::random(
            [5, 6],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        let before: Vec<f32> = fresh
            .forward_all(x.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(before.iter().any(|&q| q != 0.0));
        let hidden: Vec<f32> = fresh.members[0].layers[0]
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let zeroed = fresh.with_zero_heads(&device);
        let after: Vec<f32> = zeroed
            .forward_all(x)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(after.iter().all(|&q| q == 0.0), "{after:?}");
        let kept: Vec<f32> = zeroed.members[0].layers[0]
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(hidden, kept);
    }
}
