//! `rtexpo demos`: scripted demonstrations recorded at the control rate, or (`--relabel`) the
//! data of one DAgger round: a pretrained base policy acts and the demonstrator, planning
//! alongside from every state the policy visits, records what it would do there.

use rtexpo_process::TaskArgs;
use std::path::PathBuf;
use tracing::warn;

use anyhow::{Result, ensure};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rtexpo_log::RunInfo;
use rtexpo_nets::{BasePolicy, ChunkRequest, checkpoint, device};
use rtexpo_rollout::episodes::{Episode, EpisodeWriter};
use rtexpo_rollout::schedule::EpisodeOutcome;
use rtexpo_rollout::stepwise::{ActionNoise, run_relabelled, run_stepwise};
use rtexpo_tasks::{Demonstrator, Observation, Task};

use crate::report::{progress, wilson95};

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    task: TaskArgs,
    /// Episodes to record (default: the task config's).
    #[arg(long)]
    episodes: Option<usize>,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    out: PathBuf,
    /// A pretrained checkpoint: it acts (a chunk from the latest observation every C steps,
    /// C from the task config) and the demonstrator's action at every visited state is
    /// recorded as the target (one DAgger round).
    #[arg(long)]
    relabel: Option<PathBuf>,
    /// With `--relabel`: the probability that a chunk's C steps are the demonstrator's own
    /// actions instead of the policy's (DAgger's mixing), so the expert's states stay covered.
    #[arg(long, default_value_t = 0.5)]
    expert_share: f64,
    /// With `--relabel`: show the demonstrator the policy's chunk at every chunk boundary, which
    /// a planner keeps as its label unless its own plan scores clearly better.
    #[arg(long)]
    propose: bool,
    /// An RL expert (`rtexpo expert`'s `expert.state`) is the demonstrator instead of the
    /// task's scripted one: its mean action at every step.
    #[arg(long)]
    expert: Option<PathBuf>,
    /// With `--expert`: act with samples of the expert's Gaussian (its own spread) instead of
    /// its mean, as the RTC Kinetix benchmark records its experts.
    #[arg(long)]
    expert_sample: bool,
    /// With `--expert-sample`: sample with this standard deviation (before the squash) instead
    /// of the expert's own.
    #[arg(long)]
    expert_sample_std: Option<f32>,
}

/// One DAgger round's actor: the base policy's chunk from the latest observation, executed
/// `exec` steps, or with probability `expert_share` the labeller's own actions for those steps.
struct MixedActor<'p> {
    policy: &'p BasePolicy,
    exec: usize,
    expert_share: f64,
    /// Whether the labeller is shown the policy's chunk ([`Demonstrator::propose`]).
    propose: bool,
    rng: ChaCha8Rng,
    chunk: Vec<f32>,
    expert: bool,
    step: usize,
}

impl MixedActor<'_> {
    /// The label and the executed action at `obs`.
    fn step(
        &mut self,
        obs: &Observation,
        demo: &mut dyn Demonstrator,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let boundary = self.step.is_multiple_of(self.exec);
        if boundary {
            self.expert = self.rng.random_bool(self.expert_share);
            let req = ChunkRequest {
                obs: &obs.policy,
                prefix: &[],
                n: 1,
                noise: None,
            };
            self.chunk = self.policy.sample(&[req], &mut self.rng)?.remove(0).actions;
            if self.propose {
                demo.propose(&self.chunk);
            }
        }
        let label = demo.act(obs);
        let i = self.step % self.exec;
        self.step += 1;
        let a = self.policy.action_dim();
        let act = if self.expert {
            label.clone()
        } else {
            self.chunk[i * a..(i + 1) * a].to_vec()
        };
        Ok((label, act))
    }
}

/// Runs one episode of `demo` (or of `actor`, `demo` labelling), recorded into `episode`.
fn record_episode(
    task: &mut dyn Task,
    demo: &mut dyn Demonstrator,
    actor: Option<&mut MixedActor>,
    noise: Option<&mut ActionNoise>,
    episode: &mut Episode,
) -> Result<EpisodeOutcome> {
    demo.reset();
    let Some(actor) = actor else {
        let mut act = |obs: &Observation| demo.act(obs);
        return Ok(run_stepwise(
            task,
            &mut act,
            0,
            episode.seed,
            noise,
            Some(episode),
        ));
    };
    actor.step = 0;
    let mut failed = None;
    let mut choose = |obs: &Observation| match actor.step(obs, demo) {
        Ok(pair) => pair,
        Err(e) => {
            let label = demo.act(obs);
            failed.get_or_insert(e);
            (label.clone(), label)
        }
    };
    let outcome = run_relabelled(task, &mut choose, episode.seed, noise, Some(episode));
    match failed {
        Some(e) => Err(e.context("sampling the policy to relabel")),
        None => Ok(outcome),
    }
}

pub fn run(args: Args) -> Result<()> {
    let config = args.task.load_config()?;
    let episodes = args.episodes.unwrap_or(config.demos.episodes);
    let seed0 = args.seed.unwrap_or(config.demos.seed);
    let mut task = args.task.make_task()?;
    let mut demo: Box<dyn Demonstrator> = match &args.expert {
        Some(path) => {
            let expert = rtexpo_expert::ExpertDemonstrator::load(path)?;
            expert.ensure_task(&args.task.name)?;
            ensure!(
                args.expert_sample_std
                    .is_none_or(|s| s > 0.0 && s.is_finite()),
                "--expert-sample-std must be > 0"
            );
            let seed = seed0 ^ 0x5a3b_1e00;
            match (args.expert_sample, args.expert_sample_std) {
                (true, None) => Box::new(expert.sampling(seed)),
                (true, Some(std)) => Box::new(expert.sampling(seed).with_sample_std(std)),
                (false, None) => Box::new(expert),
                (false, Some(_)) => anyhow::bail!("--expert-sample-std needs --expert-sample"),
            }
        }
        None => rtexpo_tasks::make_demonstrator(&args.task.name)?,
    };
    let info = RunInfo {
        task: args.task.name.clone(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        config_json: serde_json::to_string(&config)?,
        git_commit: option_env!("RTEXPO_GIT_COMMIT")
            .unwrap_or("unknown")
            .to_string(),
    };
    ensure!(
        (0.0..=1.0).contains(&args.expert_share),
        "--expert-share {} is not a probability",
        args.expert_share
    );
    let policy = match &args.relabel {
        Some(path) => {
            let (header, policy) = checkpoint::load(path, &device::inference())?;
            args.task.ensure_checkpoint_fits(path, &header.task)?;
            Some(policy)
        }
        None => None,
    };
    let mut actor = policy.as_ref().map(|policy| MixedActor {
        policy,
        exec: config.chunk.exec_horizon,
        expert_share: args.expert_share,
        propose: args.propose,
        rng: ChaCha8Rng::seed_from_u64(seed0 ^ 0x5eed_da99),
        chunk: Vec::new(),
        expert: false,
        step: 0,
    });
    let mut writer = EpisodeWriter::create(&args.out, info)?;
    // SIGINT/SIGTERM: stop after the episode in progress and finish the file.
    let stop = rtexpo_process::shutdown_flag()?;
    let mut bar = progress(episodes as u64, "demos");
    let (mut successes, mut steps, mut recorded) = (0usize, 0usize, 0usize);
    for i in 0..episodes {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            bar.suspend(|| warn!("interrupted after {i} episodes; finishing the file"));
            break;
        }
        let seed = seed0 + i as u64;
        let mut episode = Episode {
            id: i as u64,
            seed,
            ..Default::default()
        };
        let mut noise = ActionNoise {
            std: config.demos.action_noise,
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        let noise = (noise.std > 0.0).then_some(&mut noise);
        let outcome = record_episode(
            task.as_mut(),
            demo.as_mut(),
            actor.as_mut(),
            noise,
            &mut episode,
        )?;
        successes += outcome.success as usize;
        steps += outcome.length;
        writer.write(&episode)?;
        recorded += 1;
        bar.inc(1);
        bar.set_message(format!("success {successes}/{}", i + 1));
    }
    bar.finish();
    let path = writer.finish()?;
    let (lo, hi) = wilson95(successes, recorded);
    let who = if args.relabel.is_some() {
        "relabelled (policy acting)"
    } else {
        "demonstrator"
    };
    println!(
        "{}: {recorded} episodes, {steps} steps, action noise std {}, {who} success {successes}/{recorded} = {:.1}% [95% CI {:.1}-{:.1}%]",
        path.display(),
        config.demos.action_noise,
        100.0 * successes as f64 / recorded.max(1) as f64,
        100.0 * lo,
        100.0 * hi
    );
    Ok(())
}
