//! `rtexpo pretrain`: offline prefix-conditioned BC of the flow base policy (paper eq. BC with
//! training-time RTC: d ~ U{0..d_max} per example, prefix clean at tau = 1, loss on the postfix;
//! `max_prefix = 0` is plain, not delay-conditioned BC). The trainer's state (weights, AdamW
//! moments, step, the random stream) is saved every `--save-every` steps and at the end next
//! to the checkpoint, so `--resume` continues a run that was stopped, or one that ended, to a
//! larger `--steps`, exactly as one run would have gone on.

use rtexpo_process::TaskArgs;
use std::path::PathBuf;
use std::time::Instant;
use tracing::info;

use anyhow::{Result, ensure};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rtexpo_config::ObsNoise;
use rtexpo_nets::bc::{BcBatch, add_obs_noise};
use rtexpo_nets::flow_train::FlowTrainer;
use rtexpo_nets::state::{StateReader, StateWriter, write_atomic};
use rtexpo_nets::{BasePolicy, Normalizer, Stats, checkpoint, device};
use rtexpo_rollout::episodes::{Episode, read_episodes};

const STATE_KIND: &str = "rtexpo pretrain";

use crate::report::progress;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    task: TaskArgs,
    /// Demonstrations (from `rtexpo demos`); repeat for several files. With the config's
    /// `success_only`, only their successful episodes are kept.
    #[arg(long, required = true)]
    demos: Vec<PathBuf>,
    /// DAgger rounds' data (`rtexpo demos --relabel`); repeat for several. Every episode is
    /// kept whatever its outcome: its targets are the demonstrator's, not the policy's.
    #[arg(long)]
    relabelled: Vec<PathBuf>,
    /// Start from this checkpoint's weights and normalizer instead of fresh ones.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Continue from the trainer state saved beside `--out` (`OUT.state`) if there is one.
    #[arg(long)]
    resume: bool,
    /// Steps between two saves of the trainer state.
    #[arg(long, default_value_t = 500)]
    save_every: usize,
    /// Checkpoint to write.
    #[arg(long)]
    out: PathBuf,
    /// Gradient steps (default: the task config's).
    #[arg(long)]
    steps: Option<usize>,
}

/// Chunks of recorded episodes in normalized space, sampled uniformly over (episode, step).
pub struct ChunkDataset {
    obs: Vec<Vec<Vec<f32>>>,
    actions: Vec<Vec<Vec<f32>>>,
    index: Vec<(usize, usize)>,
    horizon: usize,
}

impl ChunkDataset {
    pub fn new(episodes: &[Episode], norm: &Normalizer, horizon: usize) -> Self {
        let obs: Vec<Vec<Vec<f32>>> = episodes
            .iter()
            .map(|e| {
                e.policy_obs
                    .iter()
                    .map(|o| {
                        let mut o = o.clone();
                        norm.obs(&mut o);
                        o
                    })
                    .collect()
            })
            .collect();
        let actions = episodes
            .iter()
            .map(|e| {
                e.intended
                    .iter()
                    .map(|a| {
                        let mut a = a.clone();
                        norm.action.normalize(&mut a);
                        a
                    })
                    .collect()
            })
            .collect();
        let index = episodes
            .iter()
            .enumerate()
            .flat_map(|(i, e)| (0..e.len()).map(move |t| (i, t)))
            .collect();
        Self {
            obs,
            actions,
            index,
            horizon,
        }
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// A random minibatch; prefix lengths drawn from `U{0..max_prefix}`; `obs_noise` is added
    /// to the (normalized) observations and `prefix_noise` (a std, normalized action units;
    /// 0: none, and no draws) to the prefix actions the example is conditioned on.
    pub fn batch(
        &self,
        size: usize,
        max_prefix: usize,
        obs_noise: &[ObsNoise],
        prefix_noise: f32,
        rng: &mut impl Rng,
    ) -> BcBatch {
        let mut batch = BcBatch::default();
        for _ in 0..size {
            let (e, t) = self.index[rng.random_range(0..self.index.len())];
            let (obs, acts) = (&self.obs[e], &self.actions[e]);
            let mut o = obs[t].clone();
            add_obs_noise(&mut o, obs_noise, rng);
            batch.obs.extend_from_slice(&o);
            for j in 0..self.horizon {
                let valid = t + j < acts.len();
                batch
                    .actions
                    .extend_from_slice(&acts[(t + j).min(acts.len() - 1)]);
                batch.valid.push(valid as u8 as f32);
            }
            let d = rng.random_range(0..=max_prefix);
            batch.prefix_len.push(d);
            if prefix_noise > 0.0 {
                let a = acts[0].len();
                let start = batch.actions.len() - self.horizon * a;
                for v in &mut batch.actions[start..start + d.min(self.horizon) * a] {
                    *v += prefix_noise * rng.sample::<f32, _>(StandardNormal);
                }
            }
        }
        batch
    }
}

/// The episodes of every `--demos` file (successful ones only under `success_only`) and of
/// every `--relabelled` file; returns them and how many were read.
fn load_episodes(args: &Args, success_only: bool) -> Result<(Vec<Episode>, usize)> {
    let (mut kept, mut total) = (Vec::new(), 0);
    for (path, relabelled) in args
        .demos
        .iter()
        .map(|p| (p, false))
        .chain(args.relabelled.iter().map(|p| (p, true)))
    {
        let (_info, episodes) = read_episodes(path)?;
        total += episodes.len();
        kept.extend(
            episodes
                .into_iter()
                .filter(|e| relabelled || !success_only || e.success),
        );
    }
    Ok((kept, total))
}

fn state_path(out: &std::path::Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".state");
    PathBuf::from(s)
}

pub fn run(args: Args) -> Result<()> {
    let config = args.task.load_config()?;
    let spec = args.task.make_task()?.spec().clone();
    let (episodes, total) = load_episodes(&args, config.pretrain.success_only)?;
    let sources = args.demos.len() + args.relabelled.len();
    ensure!(
        !episodes.is_empty(),
        "no usable demonstrations in {sources} file(s) ({total} episodes, none successful)"
    );
    for e in &episodes {
        ensure!(
            e.policy_obs.iter().all(|o| o.len() == spec.policy_obs_dim)
                && e.actions.iter().all(|a| a.len() == spec.action_dim),
            "episode {} (seed {}) does not match task {} (obs {} / action {} values)",
            e.id,
            e.seed,
            spec.name,
            spec.policy_obs_dim,
            spec.action_dim
        );
    }
    let init = match &args.init {
        Some(path) => Some(checkpoint::load(path, &device::inference())?.1),
        None => None,
    };
    let norm = match &init {
        Some(policy) => policy.norm.clone(),
        None => Normalizer {
            obs: Stats::fit(
                spec.policy_obs_dim,
                episodes
                    .iter()
                    .flat_map(|e| e.policy_obs.iter().map(|o| o.as_slice())),
            ),
            action: Stats::fit(
                spec.action_dim,
                episodes
                    .iter()
                    .flat_map(|e| e.actions.iter().map(|a| a.as_slice())),
            ),
        },
    };
    for n in &config.pretrain.obs_noise {
        ensure!(
            n.start < n.end && n.end <= spec.policy_obs_dim,
            "config: pretrain.obs_noise range {}..{} outside the {}-value policy observation",
            n.start,
            n.end,
            spec.policy_obs_dim
        );
    }
    let flow = config.flow(spec.policy_obs_dim, spec.action_dim);
    let data = ChunkDataset::new(&episodes, &norm, flow.horizon);
    let steps = args.steps.unwrap_or(config.pretrain.steps);
    let infer = device::inference();
    infer.seed(config.pretrain.seed);
    // BC with the hand-written backward (`rtexpo_nets::flow_train`, pinned to burn's gradients).
    let start_model = match &init {
        Some(policy) => {
            ensure!(
                policy.config == flow,
                "--init: the checkpoint's model sizes differ from the config's"
            );
            policy.model().clone()
        }
        None => flow.init(&infer),
    };
    let mut trainer = FlowTrainer::new(&start_model, config.pretrain.optimizer.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(config.pretrain.seed);
    // What a saved state must agree with to be resumed: the data and the batch.
    let identity = [data.len() as u64, config.pretrain.batch_size as u64];
    let state_file = state_path(&args.out);
    if args.resume && state_file.exists() {
        let bytes = std::fs::read(&state_file)?;
        let r = StateReader::parse(&bytes, STATE_KIND)
            .map_err(|e| anyhow::anyhow!("{}: {e}", state_file.display()))?;
        ensure!(
            r.u64s::<2>("identity")? == identity,
            "{}: saved for other data or another batch size; remove it to start afresh",
            state_file.display()
        );
        trainer.restore(&r, "trainer")?;
        rng = r.rng("rng")?;
    }
    info!(
        "{}: {} episodes ({} of {total} in {sources} file(s) kept), {} chunks, {steps} steps of batch {}",
        args.task.name,
        episodes.len(),
        episodes.len(),
        data.len(),
        config.pretrain.batch_size
    );
    if trainer.steps > 0 {
        info!("resuming at step {} of {steps}", trainer.steps);
    }
    let save = |trainer: &FlowTrainer, rng: &ChaCha8Rng| -> Result<()> {
        let mut w = StateWriter::new(STATE_KIND);
        w.u64s("identity", &identity);
        trainer.save(&mut w, "trainer");
        w.rng("rng", rng);
        write_atomic(&state_file, &w.finish())
    };
    let mut bar = progress(steps as u64, "pretrain");
    bar.set_position(trainer.steps.min(steps) as u64);
    let start = Instant::now();
    let (mut ema, mut last) = (f32::NAN, f32::NAN);
    for step in trainer.steps..steps {
        let batch = data.batch(
            config.pretrain.batch_size,
            config.chunk.max_prefix,
            &config.pretrain.obs_noise,
            config.pretrain.prefix_noise,
            &mut rng,
        );
        let loss = trainer.step(&batch, flow.horizon, flow.action_dim, &mut rng);
        ensure!(
            loss.is_finite(),
            "pretrain: loss became {loss} at step {step}"
        );
        ema = if ema.is_nan() {
            loss
        } else {
            0.98 * ema + 0.02 * loss
        };
        last = loss;
        bar.inc(1);
        if step % 10 == 0 {
            bar.set_message(format!("loss {ema:.4} lr {:.1e}", trainer.learning_rate()));
        }
        if (step + 1).is_multiple_of(args.save_every.max(1)) {
            save(&trainer, &rng)?;
        }
    }
    bar.finish();
    save(&trainer, &rng)?;
    let model = trainer.to_model(&infer);
    let policy = BasePolicy::new(flow, norm, model, config.chunk.flow_steps);
    let meta = serde_json::json!({
        "demos": args.demos.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "relabelled": args.relabelled.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "init": args.init.as_ref().map(|p| p.display().to_string()),
        "episodes": episodes.len(),
        "steps": steps,
        "batch_size": config.pretrain.batch_size,
        "final_loss_ema": ema,
        "final_loss": last,
        "seconds": start.elapsed().as_secs_f64(),
    });
    checkpoint::save(&args.out, &args.task.name, &policy, 0, meta)?;
    println!(
        "{}: {steps} steps in {:.0} s, final loss {ema:.4} (EMA)",
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
