//! Polyak averaging of a target network: `theta' <- (1 - tau) theta' + tau theta`, parameter by
//! parameter (the target starts as a copy of the online network, so parameter ids match).

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::prelude::*;

struct Collect(HashMap<ParamId, Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let n = t.shape().num_elements();
        self.0.insert(param.id, t.reshape([n]));
    }
}

struct Blend {
    online: HashMap<ParamId, Tensor<1>>,
    tau: f32,
    missing: usize,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        match self.online.get(&param.id) {
            Some(src) => {
                let src = src.clone();
                let tau = self.tau;
                param.map(|t| {
                    let dims = t.dims();
                    t.mul_scalar(1.0 - tau) + src.reshape(dims).mul_scalar(tau)
                })
            }
            None => {
                self.missing += 1;
                param
            }
        }
    }
}

/// `target <- (1 - tau) target + tau online`; both on the same (non-autodiff) device.
/// Panics if the two modules do not share parameter ids (the target was not cloned from it).
pub fn soft_update<M: Module>(target: M, online: &M, tau: f32) -> M {
    let mut collect = Collect(HashMap::new());
    online.visit(&mut collect);
    let mut blend = Blend {
        online: collect.0,
        tau,
        missing: 0,
    };
    let out = target.map(&mut blend);
    assert_eq!(
        blend.missing, 0,
        "soft_update: target parameters without an online counterpart"
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::critic::CriticConfig;

    #[test]
    fn blends_every_parameter() {
        let device = crate::device::inference();
        let mut cfg = CriticConfig::new(4);
        cfg.ensemble = 2;
        let online = cfg.init(&device);
        let target = online.clone();
        // Perturb the online network (one map over its parameters).
        struct Shift;
        impl ModuleMapper for Shift {
            fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
                p.map(|t| t.add_scalar(1.0))
            }
        }
        let online = online.map(&mut Shift);
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.3f32; 8], [2, 4]), &device);
        let q_on: Vec<f32> = online.forward_all(x.clone()).try_into_vec_as().unwrap();
        let same = soft_update(target.clone(), &online, 1.0);
        let q_same: Vec<f32> = same.forward_all(x.clone()).try_into_vec_as().unwrap();
        assert_eq!(q_on, q_same, "tau = 1 copies");
        let kept = soft_update(target.clone(), &online, 0.0);
        let q_t: Vec<f32> = target.forward_all(x.clone()).try_into_vec_as().unwrap();
        let q_k: Vec<f32> = kept.forward_all(x).try_into_vec_as().unwrap();
        assert_eq!(q_t, q_k, "tau = 0 keeps");
    }
}
