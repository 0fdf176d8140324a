//! The SAC temperature of the edit policy (Real-Time EXPO-FT) and of the SAC baselines:
//!
//! ```text
//! L_alpha = -log(alpha) (log pi + H_target)
//! ```
//!
//! minimized over `log alpha` with Adam: alpha rises while the policy's entropy estimate
//! `-log pi` is below the target entropy `H_target` and falls while it is above. `log pi` is the
//! log-density of the policy's `[-1, 1]^D` output ([`unit_log_prob`]), before the scale beta
//! (paper appendix, "Detailed Training Settings").

use rtexpo_nets::state::{StateReader, StateWriter};

/// Adam on one scalar (the log temperature).
#[derive(Debug, Default, Clone)]
pub struct ScalarAdam {
    m: f64,
    v: f64,
    t: i32,
}

impl ScalarAdam {
    /// One Adam step of `x` along `grad` at learning rate `lr`.
    pub fn step(&mut self, x: f32, grad: f32, lr: f64) -> f32 {
        let (b1, b2, eps) = (0.9, 0.999, 1e-8);
        self.t += 1;
        self.m = b1 * self.m + (1.0 - b1) * grad as f64;
        self.v = b2 * self.v + (1.0 - b2) * (grad as f64).powi(2);
        let mh = self.m / (1.0 - b1.powi(self.t));
        let vh = self.v / (1.0 - b2.powi(self.t));
        (x as f64 - lr * mh / (vh.sqrt() + eps)) as f32
    }
}

/// The log-density of the unscaled `[-1, 1]^D` output `u` of a policy whose sample is
/// `beta u`, from the log-density `log_pi` of the scaled sample: `log_pi + D ln(beta)`.
///
/// The scaled sample's density is larger by `D ln(1/beta)`; a target entropy of `-D/2` on it
/// would be out of reach for `beta < e^-1/2` and grow alpha without bound.
pub fn unit_log_prob(log_pi: f32, dim: usize, scale: f32) -> f32 {
    log_pi + dim as f32 * scale.ln()
}

/// The target entropy `-scale D` of a `D`-dimensional policy (`scale = 0.5`: the paper's
/// `-D/2`).
pub fn target_entropy(scale: f32, dim: usize) -> f32 {
    -scale * dim as f32
}

/// `log alpha` and its optimizer.
#[derive(Debug, Clone)]
pub struct Temperature {
    log_alpha: f32,
    opt: ScalarAdam,
}

impl Temperature {
    /// Starts at `alpha = initial`.
    pub fn new(initial: f32) -> Self {
        Self {
            log_alpha: initial.ln(),
            opt: ScalarAdam::default(),
        }
    }

    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    pub fn log_alpha(&self) -> f32 {
        self.log_alpha
    }

    /// `d L_alpha / d log(alpha) = -(log pi + H_target)`.
    pub fn gradient(log_pi_unit: f32, target_entropy: f32) -> f32 {
        -(log_pi_unit + target_entropy)
    }

    /// One Adam step of `log alpha` at learning rate `lr` on the batch mean `log_pi_unit`
    /// ([`unit_log_prob`]).
    /// Saves log alpha and its Adam state as section `name`.
    pub fn save(&self, w: &mut StateWriter, name: &str) {
        w.floats(name, &[self.log_alpha]);
        let o = &self.opt;
        w.u64s(
            &format!("{name}.adam"),
            &[o.m.to_bits(), o.v.to_bits(), o.t as u64],
        );
    }

    /// Restores what [`Self::save`] wrote.
    pub fn restore(&mut self, r: &StateReader, name: &str) -> anyhow::Result<()> {
        let mut la = [0.0];
        r.floats_into(name, &mut la)?;
        let [m, v, t] = r.u64s(&format!("{name}.adam"))?;
        self.log_alpha = la[0];
        self.opt = ScalarAdam {
            m: f64::from_bits(m),
            v: f64::from_bits(v),
            t: t as i32,
        };
        Ok(())
    }

    pub fn step(&mut self, log_pi_unit: f32, target_entropy: f32, lr: f64) {
        let grad = Self::gradient(log_pi_unit, target_entropy);
        self.log_alpha = self.opt.step(self.log_alpha, grad, lr);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alpha_rises_below_the_target_entropy_and_falls_above() {
        let h = target_entropy(0.5, 4);
        assert_eq!(h, -2.0);
        // Entropy estimate -log pi = -3 < -2: too certain, alpha rises.
        let mut t = Temperature::new(0.1);
        t.step(3.0, h, 1e-2);
        assert!(t.alpha() > 0.1, "{}", t.alpha());
        // -log pi = -1 > -2: too random, alpha falls.
        let mut t = Temperature::new(0.1);
        t.step(1.0, h, 1e-2);
        assert!(t.alpha() < 0.1, "{}", t.alpha());
        // Adam's first step moves log alpha by the learning rate.
        assert!((t.log_alpha() - (0.1f32.ln() - 1e-2)).abs() < 1e-5);
    }

    #[test]
    fn the_unit_log_density_undoes_the_scale() {
        // A uniform edit on [-beta, beta]^D has log-density -D ln(2 beta); its [-1, 1]^D
        // output's is -D ln 2.
        let (d, beta) = (3, 0.1f32);
        let scaled = -(d as f32) * (2.0 * beta).ln();
        let unit = unit_log_prob(scaled, d, beta);
        assert!((unit + d as f32 * 2f32.ln()).abs() < 1e-5, "{unit}");
        assert_eq!(unit_log_prob(-1.0, 5, 1.0), -1.0);
    }
}
