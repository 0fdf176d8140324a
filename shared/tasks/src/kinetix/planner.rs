//! The Kinetix demonstrator: a sampling planner (model-predictive control by random shooting)
//! on a copy of the level's rapier world.
//!
//! Every `knot` control steps it restores its model world from the critic observation's raw
//! shape states, scores `candidates` piecewise-constant action plans of `knots` knots each
//! (the previous best plan shifted by one knot, perturbations of it at two scales, and constant
//! plans), and keeps the best. A plan's score: reaching blue scores high, earlier higher;
//! touching red scores low, later less low; otherwise minus the closest green-blue distance
//! reached and a part of the final distance. Planning is noiseless by default; the executed
//! actions get the task's noise and the next replan corrects for it. Where exact plans are
//! too fragile (trampoline), a plan's score is its mean over a few rollouts with the task's
//! action noise, the same draws for every plan of a replan.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::level::Level;
use super::world::{KinetixWorld, STATE_DIM};
use super::{
    ACTION_DIM, ACTION_NOISE_STD, MAX_EPISODE_STEPS, POLICY_OBS_DIM, action_mask, control_step,
};
use crate::{Demonstrator, Observation};

/// How a planner searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerParams {
    /// Control steps per knot (the planner replans at every knot).
    pub knot: usize,
    /// Knots per plan (horizon knot x knots control steps).
    pub knots: usize,
    /// Plans scored per replan.
    pub candidates: usize,
    /// Rollouts per plan: 1 scores the plan noiselessly; more score it as the mean over that
    /// many rollouts with the task's action noise (the same noise draws for every plan of a
    /// replan), which prefers plans that survive the noise over ones that work only exactly.
    pub rollouts: usize,
    /// How much better than the plan it warm-starts from (the previous best, shifted) a
    /// candidate must score to replace it. 0 takes any better candidate; a margin keeps the
    /// plan unless the change pays, so the action changes less from one replan to the next and
    /// less with the search's chance draws, which a policy imitating it cannot see.
    pub margin: f32,
    /// The same for a chunk proposed by a policy being relabelled ([`Demonstrator::propose`]):
    /// how much better than the proposal the planner's best must score to be the label.
    pub proposal_margin: f32,
}

impl PlannerParams {
    /// The setting used for `level` (a longer or finer search where the level needs it).
    pub fn for_level(level: &str) -> Self {
        let default = Self {
            knot: 4,
            knots: 12,
            candidates: 32,
            rollouts: 1,
            margin: 0.0,
            proposal_margin: 0.1,
        };
        match level {
            // The ball is thrown once: see its whole flight and the plank's fall.
            "catapult" => Self {
                knot: 4,
                knots: 20,
                candidates: 48,
                rollouts: 1,
                ..default
            },
            // The box must be dribbled far on the car's bouncy top, and a plan that works only
            // without the action noise drops it: a long horizon, each plan scored over three
            // noisy rollouts (66/100 against 48/100 noiseless-scored with 64 plans of 8-step
            // knots; `examples/plan_probe.rs`).
            "trampoline" => Self {
                knot: 4,
                knots: 40,
                candidates: 32,
                rollouts: 3,
                ..default
            },
            // Catching and grasping need quicker corrections.
            "catcher_v3" => Self {
                knot: 2,
                knots: 24,
                candidates: 48,
                rollouts: 1,
                ..default
            },
            "grasp_easy" => Self {
                knot: 2,
                knots: 16,
                candidates: 32,
                rollouts: 1,
                ..default
            },
            _ => default,
        }
    }
}

type Plan = Vec<[f32; ACTION_DIM]>;

#[derive(Clone)]
pub struct Planner {
    params: PlannerParams,
    initial: KinetixWorld,
    mask: [f32; ACTION_DIM],
    low: [f32; ACTION_DIM],
    best: Plan,
    step: usize,
    episode: u64,
    rng: ChaCha8Rng,
    /// A policy's chunk given for the next replan, as a plan.
    proposal: Option<Plan>,
}

impl Planner {
    pub fn new(level: Arc<Level>) -> Self {
        let params = PlannerParams::for_level(&level.name);
        Self::with_params(level, params)
    }

    pub fn with_params(level: Arc<Level>, params: PlannerParams) -> Self {
        assert!(
            params.knot > 0 && params.knots > 1 && params.candidates > 0 && params.rollouts > 0
        );
        let mut mask = [0.0; ACTION_DIM];
        mask.copy_from_slice(&action_mask(&level));
        let low = [-1.0, -1.0, -1.0, -1.0, 0.0, 0.0];
        Self {
            params,
            initial: KinetixWorld::new(level),
            mask,
            low,
            best: vec![[0.0; ACTION_DIM]; params.knots],
            step: 0,
            episode: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            proposal: None,
        }
    }

    /// Gives the planner's random search another stream (the plan it warm-starts from is kept):
    /// how much its next action changes measures how much of it is chance.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Forgets the plan it would warm-start from (the next replan starts from zero actions).
    pub fn forget_plan(&mut self) {
        self.best = vec![[0.0; ACTION_DIM]; self.params.knots];
    }

    /// The current plan's actions from the start of the current knot, a control step each.
    pub fn plan_actions(&self) -> Vec<[f32; ACTION_DIM]> {
        self.best
            .iter()
            .flat_map(|a| std::iter::repeat_n(*a, self.params.knot))
            .collect()
    }

    /// Control steps per knot: the planner replans when an episode's step count is a multiple.
    pub fn knot(&self) -> usize {
        self.params.knot
    }

    fn clip(&self, a: &mut [f32; ACTION_DIM]) {
        for ((x, low), mask) in a.iter_mut().zip(self.low).zip(self.mask) {
            *x = x.clamp(low, 1.0) * mask;
        }
    }

    /// Score of `plan` from the model world `start` at episode step `t`, its actions
    /// perturbed by `noise` (one entry per control step; zeros for a noiseless rollout).
    fn score(
        &self,
        start: &KinetixWorld,
        t: usize,
        plan: &Plan,
        noise: &[[f32; ACTION_DIM]],
    ) -> f32 {
        let mut w = start.clone();
        // (Collider poses follow a restored state only after the first step.)
        let mut closest = f32::INFINITY;
        let mut k = 0;
        for knot in plan {
            for _ in 0..self.params.knot {
                if t + k >= MAX_EPISODE_STEPS {
                    return -closest - 0.3 * w.green_blue_distance();
                }
                let mut a = *knot;
                for (x, n) in a.iter_mut().zip(noise[k]) {
                    *x += n;
                }
                self.clip(&mut a);
                let c = control_step(&mut w, &a);
                k += 1;
                if c.failure {
                    return -1000.0 + k as f32;
                }
                if c.success {
                    return 1000.0 - k as f32;
                }
                closest = closest.min(w.green_blue_distance());
            }
        }
        -closest - 0.3 * w.green_blue_distance()
    }

    /// The noise of each rollout for one replan: none for a single rollout, else the task's
    /// action noise.
    fn noise_draws(&mut self) -> Vec<Vec<[f32; ACTION_DIM]>> {
        let steps = self.params.knot * self.params.knots;
        if self.params.rollouts == 1 {
            return vec![vec![[0.0; ACTION_DIM]; steps]];
        }
        let n = Normal::new(0.0, ACTION_NOISE_STD).expect("valid std");
        (0..self.params.rollouts)
            .map(|_| {
                (0..steps)
                    .map(|_| std::array::from_fn(|_| n.sample(&mut self.rng)))
                    .collect()
            })
            .collect()
    }

    fn random_action(&mut self) -> [f32; ACTION_DIM] {
        let mut a = [0.0; ACTION_DIM];
        for (i, x) in a.iter_mut().enumerate() {
            *x = self.rng.random_range(self.low[i]..=1.0);
        }
        self.clip(&mut a);
        a
    }

    fn replan(&mut self, state: &[f32], t: usize) {
        let mut start = self.initial.clone();
        start.set_state(state);
        // Shift the previous best by one knot.
        let mut shifted = self.best.clone();
        shifted.rotate_left(1);
        let n = self.params.knots;
        shifted[n - 1] = shifted[n - 2];
        let mut candidates: Vec<Plan> = vec![shifted.clone()];
        // A proposal, if any, is candidate 1 and takes the place of a random one.
        let proposed = self.proposal.take();
        let first_random = 1 + proposed.is_some() as usize;
        candidates.extend(proposed);
        for c in first_random..self.params.candidates {
            let plan: Plan = match c % 4 {
                0 => {
                    let a = self.random_action();
                    vec![a; n]
                }
                1 => (0..n).map(|_| self.random_action()).collect(),
                k => {
                    let std = if k == 2 { 0.2 } else { 0.6 };
                    let n = Normal::new(0.0, std).expect("valid std");
                    shifted
                        .iter()
                        .map(|knot| {
                            let mut a = *knot;
                            for x in a.iter_mut() {
                                *x += n.sample(&mut self.rng);
                            }
                            self.clip(&mut a);
                            a
                        })
                        .collect()
                }
            };
            candidates.push(plan);
        }
        let noise = self.noise_draws();
        let mut best = (f32::NEG_INFINITY, 0);
        for (i, plan) in candidates.iter().enumerate() {
            let s = noise
                .iter()
                .map(|n| self.score(&start, t, plan, n))
                .sum::<f32>()
                / noise.len() as f32;
            // Candidate 0 is the shifted plan, 1 a proposal: the others must beat them by their
            // margins.
            let s = match i {
                0 => s + self.params.margin,
                1 if first_random == 2 => s + self.params.proposal_margin,
                _ => s,
            };
            if s > best.0 {
                best = (s, i);
            }
        }
        self.best = candidates.swap_remove(best.1);
    }
}

impl Planner {
    /// `chunk` (`[steps, ACTION_DIM]`) as a plan of this planner's knots: each knot the mean of
    /// its steps, knots past the chunk from the plan it would warm-start from.
    fn plan_of_chunk(&self, chunk: &[f32]) -> Plan {
        let (knot, n) = (self.params.knot, self.params.knots);
        let steps = chunk.len() / ACTION_DIM;
        let mut shifted = self.best.clone();
        shifted.rotate_left(1);
        shifted[n - 1] = shifted[n - 2];
        (0..n)
            .map(|k| {
                let range = k * knot..((k + 1) * knot).min(steps);
                if range.is_empty() {
                    return shifted[k];
                }
                let mut a = [0.0; ACTION_DIM];
                for t in range.clone() {
                    for (x, v) in a
                        .iter_mut()
                        .zip(&chunk[t * ACTION_DIM..(t + 1) * ACTION_DIM])
                    {
                        *x += v / range.len() as f32;
                    }
                }
                self.clip(&mut a);
                a
            })
            .collect()
    }
}

impl Demonstrator for Planner {
    fn propose(&mut self, chunk: &[f32]) {
        // Taken at the next replan; a chunk given between replans replaces an older one.
        if chunk.len() >= ACTION_DIM {
            self.proposal = Some(self.plan_of_chunk(chunk));
        }
    }

    fn reset(&mut self) {
        self.episode += 1;
        self.rng = ChaCha8Rng::seed_from_u64(self.episode);
        self.best = vec![[0.0; ACTION_DIM]; self.params.knots];
        self.step = 0;
        self.proposal = None;
    }

    fn act(&mut self, obs: &Observation) -> Vec<f32> {
        if self.step.is_multiple_of(self.params.knot) {
            let state = &obs.critic[POLICY_OBS_DIM..POLICY_OBS_DIM + STATE_DIM];
            let t = (obs.critic[POLICY_OBS_DIM + STATE_DIM] * MAX_EPISODE_STEPS as f32).round();
            self.replan(state, t as usize);
        }
        // The next replan shifts the plan past this knot.
        self.step += 1;
        self.best[0].to_vec()
    }
}
