//! Recorded episodes (demonstrations) as MCAP files of protobuf messages:
//! `/demo/step` ([`DemoStep`]: observation before the action, the action, its outcome),
//! `/demo/episode` ([`EpisodeEnd`]) and `/run/info` ([`RunInfo`]).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, ensure};
use rtexpo_log::{DemoStep, EpisodeEnd, LogWriter, RunInfo, now_ns, read_messages};
use rtexpo_tasks::{Observation, Step};

pub const STEP_TOPIC: &str = "/demo/step";
pub const EPISODE_TOPIC: &str = "/demo/episode";
pub const INFO_TOPIC: &str = "/run/info";

/// One recorded episode at the control rate.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Episode {
    pub id: u64,
    pub seed: u64,
    /// Policy observation before each action.
    pub policy_obs: Vec<Vec<f32>>,
    /// Critic observation before each action.
    pub critic_obs: Vec<Vec<f32>>,
    /// Actions executed.
    pub actions: Vec<Vec<f32>>,
    /// The policy's actions before execution noise (the imitation targets); equal to `actions`
    /// when no noise was added.
    pub intended: Vec<Vec<f32>>,
    pub rewards: Vec<f32>,
    /// The observation after the last action.
    pub final_obs: Option<Observation>,
    pub success: bool,
    pub terminated: bool,
    /// The scene before each action (empty if the task draws nothing or it was not recorded).
    pub scenes: Vec<Vec<rtexpo_tasks::scene::Primitive>>,
}

impl Episode {
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Appends one control step: the observation the action was chosen on, the intended and
    /// the executed action, and the result.
    pub fn push(&mut self, obs: &Observation, intended: &[f32], executed: &[f32], step: &Step) {
        self.policy_obs.push(obs.policy.clone());
        self.critic_obs.push(obs.critic.clone());
        self.actions.push(executed.to_vec());
        self.intended.push(intended.to_vec());
        self.rewards.push(step.reward);
        if step.done() {
            self.success = step.success;
            self.terminated = step.terminated;
            self.final_obs = Some(step.obs.clone());
        }
    }
}

/// Writes episodes to an MCAP file, one flush per episode.
pub struct EpisodeWriter {
    log: LogWriter,
    steps: rtexpo_log::Channel<DemoStep>,
    ends: rtexpo_log::Channel<EpisodeEnd>,
    /// Added when the first episode with scenes is written.
    scenes: Option<rtexpo_log::Channel<rtexpo_log::foxglove::SceneUpdate>>,
}

impl EpisodeWriter {
    pub fn create(path: &Path, info: RunInfo) -> Result<Self> {
        let mut log = LogWriter::create(path)?;
        let info_channel = log.channel::<RunInfo>(INFO_TOPIC)?;
        log.write(&info_channel, now_ns(), &info)?;
        let steps = log.channel::<DemoStep>(STEP_TOPIC)?;
        let ends = log.channel::<EpisodeEnd>(EPISODE_TOPIC)?;
        Ok(Self {
            log,
            steps,
            ends,
            scenes: None,
        })
    }

    pub fn write(&mut self, episode: &Episode) -> Result<()> {
        let last = episode.len().saturating_sub(1);
        for t in 0..episode.len() {
            let msg = DemoStep {
                episode: episode.id,
                step: t as u32,
                policy_obs: episode.policy_obs[t].clone(),
                critic_obs: episode.critic_obs[t].clone(),
                action: episode.actions[t].clone(),
                intended_action: if episode.intended[t] == episode.actions[t] {
                    Vec::new()
                } else {
                    episode.intended[t].clone()
                },
                reward: episode.rewards[t],
                terminated: t == last && episode.terminated,
                truncated: t == last && !episode.terminated,
                success: t == last && episode.success,
            };
            let t_ns = now_ns();
            self.log.write(&self.steps, t_ns, &msg)?;
            if let Some(scene) = episode.scenes.get(t).filter(|s| !s.is_empty()) {
                let channel = match self.scenes {
                    Some(c) => c,
                    None => *self
                        .scenes
                        .insert(self.log.channel(crate::scene::SCENE_TOPIC)?),
                };
                let update = crate::scene::scene_update(scene, t_ns);
                self.log.write(&channel, t_ns, &update)?;
            }
        }
        let end = EpisodeEnd {
            episode: episode.id,
            seed: episode.seed,
            length: episode.len() as u32,
            episode_return: episode.rewards.iter().sum(),
            success: episode.success,
            actor_id: 0,
        };
        self.log.write(&self.ends, now_ns(), &end)?;
        self.log.flush()
    }

    pub fn finish(self) -> Result<std::path::PathBuf> {
        self.log.finish()
    }
}

/// The run information and the episodes of an episode file.
pub fn read_episodes(path: &Path) -> Result<(RunInfo, Vec<Episode>)> {
    let info = read_messages::<RunInfo>(path, INFO_TOPIC)?
        .into_iter()
        .next()
        .map(|(_, m)| m)
        .with_context(|| format!("{}: no run info", path.display()))?;
    let ends: BTreeMap<u64, EpisodeEnd> = read_messages::<EpisodeEnd>(path, EPISODE_TOPIC)?
        .into_iter()
        .map(|(_, e)| (e.episode, e))
        .collect();
    let mut episodes: BTreeMap<u64, Episode> = BTreeMap::new();
    for (_, step) in read_messages::<DemoStep>(path, STEP_TOPIC)? {
        let ep = episodes.entry(step.episode).or_insert_with(|| Episode {
            id: step.episode,
            ..Default::default()
        });
        ensure!(
            step.step as usize == ep.len(),
            "{}: episode {} step {} out of order",
            path.display(),
            step.episode,
            step.step
        );
        ep.policy_obs.push(step.policy_obs);
        ep.critic_obs.push(step.critic_obs);
        ep.intended.push(if step.intended_action.is_empty() {
            step.action.clone()
        } else {
            step.intended_action
        });
        ep.actions.push(step.action);
        ep.rewards.push(step.reward);
        if step.terminated || step.truncated {
            ep.terminated = step.terminated;
            ep.success = step.success;
        }
    }
    for (id, ep) in episodes.iter_mut() {
        if let Some(end) = ends.get(id) {
            ep.seed = end.seed;
            ep.success = end.success;
        }
    }
    Ok((info, episodes.into_values().collect()))
}
