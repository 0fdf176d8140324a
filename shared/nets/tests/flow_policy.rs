//! Behaviour of the base policy a user relies on: the prefix is reproduced exactly, BC learns,
//! checkpoints round-trip, damaged checkpoints are refused with one clear line.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::bc::{BcBatch, BcConfig, BcTrainer};
use rtexpo_nets::{
    BasePolicy, ChunkRequest, FlowConfig, GuidedRequest, Normalizer, Stats, checkpoint, device,
};

const OBS: usize = 6;
const ACT: usize = 3;
const H: usize = 8;

fn small_config() -> FlowConfig {
    FlowConfig {
        channel_dim: 32,
        channel_hidden_dim: 64,
        token_hidden_dim: 16,
        num_blocks: 2,
        ..FlowConfig::new(OBS, ACT, H)
    }
}

fn policy(config: FlowConfig) -> BasePolicy {
    let dev = device::inference();
    dev.seed(0);
    BasePolicy::new(
        config.clone(),
        Normalizer {
            obs: Stats::identity(OBS),
            action: Stats {
                mean: vec![0.1, -0.2, 0.0],
                std: vec![0.5, 2.0, 1.0],
            },
        },
        config.init(&dev),
        10,
    )
}

#[test]
fn prefix_sampling_reproduces_the_prefix_exactly() {
    let p = policy(small_config());
    let obs = [0.3f32, -0.1, 0.2, 0.0, 1.0, -1.0];
    let prefix: Vec<f32> = (0..3 * ACT).map(|i| 0.1 * i as f32 - 0.37).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let out = p
        .sample(
            &[ChunkRequest {
                obs: &obs,
                prefix: &prefix,
                n: 5,
                noise: None,
            }],
            &mut rng,
        )
        .unwrap();
    assert_eq!(out[0].actions.len(), 5 * H * ACT);
    for cand in out[0].actions.chunks(H * ACT) {
        assert_eq!(&cand[..prefix.len()], &prefix[..]);
        assert!(cand.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn batched_requests_match_single_requests_and_given_noise_is_used() {
    let p = policy(small_config());
    let obs_a = [0.3f32, -0.1, 0.2, 0.0, 1.0, -1.0];
    let obs_b = [-0.5f32, 0.4, 0.0, 0.7, 0.0, 0.2];
    let pre_b = [0.2f32, 0.1, -0.3];
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let noise_a: Vec<f32> = (0..2 * H * ACT)
        .map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0)
        .collect();
    let noise_b: Vec<f32> = (0..3 * H * ACT)
        .map(|i| ((i * 5 % 13) as f32 - 6.0) / 6.0)
        .collect();
    let req_a = ChunkRequest {
        obs: &obs_a,
        prefix: &[],
        n: 2,
        noise: Some(&noise_a),
    };
    let req_b = ChunkRequest {
        obs: &obs_b,
        prefix: &pre_b,
        n: 3,
        noise: Some(&noise_b),
    };
    let both = p.sample(&[req_a, req_b], &mut rng).unwrap();
    let a = p.sample(&[req_a], &mut rng).unwrap();
    let b = p.sample(&[req_b], &mut rng).unwrap();
    assert_eq!(both[0].noise, noise_a);
    for (x, y) in both[0]
        .actions
        .iter()
        .zip(&a[0].actions)
        .chain(both[1].actions.iter().zip(&b[0].actions))
    {
        assert!((x - y).abs() < 1e-4, "{x} vs {y}");
    }
}

#[test]
fn wrong_sizes_are_errors_not_panics() {
    let p = policy(small_config());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let err = p
        .sample(
            &[ChunkRequest {
                obs: &[0.0; 5],
                prefix: &[],
                n: 1,
                noise: None,
            }],
            &mut rng,
        )
        .unwrap_err();
    assert!(
        err.to_string().contains("observation has 5 values"),
        "{err}"
    );
    let err = p
        .sample(
            &[ChunkRequest {
                obs: &[0.0; OBS],
                prefix: &[0.0; 4],
                n: 1,
                noise: None,
            }],
            &mut rng,
        )
        .unwrap_err();
    assert!(err.to_string().contains("prefix has 4 values"), "{err}");
}

#[test]
fn guided_sampling_follows_the_previous_chunk() {
    let p = policy(small_config());
    let obs = [0.3f32, -0.1, 0.2, 0.0, 1.0, -1.0];
    let previous: Vec<f32> = vec![0.8; 4 * ACT];
    let noise: Vec<f32> = (0..4 * H * ACT)
        .map(|i| ((i * 7 % 11) as f32 - 5.0) / 5.0)
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let guided = p
        .sample_guided(
            &GuidedRequest {
                obs: &obs,
                previous: &previous,
                d: 2,
                n: 4,
                noise: Some(&noise),
            },
            &mut rng,
        )
        .unwrap();
    let free = p
        .sample(
            &[ChunkRequest {
                obs: &obs,
                prefix: &[],
                n: 4,
                noise: Some(&noise),
            }],
            &mut rng,
        )
        .unwrap();
    let dist = |chunks: &[f32]| -> f32 {
        chunks
            .chunks(H * ACT)
            .map(|c| c[..2 * ACT].iter().map(|v| (v - 0.8).abs()).sum::<f32>())
            .sum()
    };
    assert!(
        dist(&guided.actions) < 0.5 * dist(&free[0].actions),
        "guidance pulls the prefix toward the previous chunk"
    );
}

fn toy_batch(rng: &mut ChaCha8Rng, b: usize) -> BcBatch {
    use rand::Rng;
    let mut batch = BcBatch::default();
    for _ in 0..b {
        let o: Vec<f32> = (0..OBS).map(|_| rng.random_range(-1.0..1.0)).collect();
        // A smooth chunk that depends on the observation.
        for t in 0..H {
            for j in 0..ACT {
                batch
                    .actions
                    .push((o[j] + 0.1 * t as f32 * o[j + ACT]).tanh());
            }
            batch.valid.push(1.0);
        }
        batch.obs.extend(o);
        batch.prefix_len.push(rng.random_range(0..=3));
    }
    batch
}

#[test]
fn bc_loss_falls_on_a_small_dataset() {
    let config = small_config();
    let dev = device::training();
    dev.seed(0);
    let mut model = config.init(&dev);
    let mut trainer = BcTrainer::new(BcConfig {
        warmup_steps: 10,
        learning_rate: 1e-3,
        ..BcConfig::default()
    });
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut data_rng = ChaCha8Rng::seed_from_u64(6);
    let data: Vec<BcBatch> = (0..8).map(|_| toy_batch(&mut data_rng, 64)).collect();
    let mut losses = Vec::new();
    for step in 0..300 {
        let loss;
        (model, loss) = trainer.step(model, &data[step % data.len()], H, ACT, &mut rng);
        losses.push(loss);
    }
    let first: f32 = losses[..20].iter().sum::<f32>() / 20.0;
    let last: f32 = losses[280..].iter().sum::<f32>() / 20.0;
    assert!(last < 0.6 * first, "loss {first} -> {last}");
}

#[test]
fn checkpoint_round_trip_gives_identical_samples() {
    let p = policy(small_config());
    let dir = std::env::temp_dir().join(format!("rtexpo-ckpt-{}", std::process::id()));
    let path = dir.join("policy.ckpt");
    checkpoint::save(&path, "toy", &p, 3, serde_json::json!({"note": "test"})).unwrap();
    let (header, q) = checkpoint::load(&path, &device::inference()).unwrap();
    assert_eq!(header.version, 3);
    assert_eq!(header.task, "toy");
    assert_eq!(q.norm, p.norm);
    let obs = [0.3f32, -0.1, 0.2, 0.0, 1.0, -1.0];
    let noise: Vec<f32> = (0..2 * H * ACT).map(|i| (i as f32 * 0.37).sin()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let req = ChunkRequest {
        obs: &obs,
        prefix: &[0.1, 0.2, 0.3],
        n: 2,
        noise: Some(&noise),
    };
    let a = p.sample(&[req], &mut rng).unwrap();
    let b = q.sample(&[req], &mut rng).unwrap();
    assert_eq!(a, b);

    // Damage: truncation, a flipped byte, garbage. Each is one line naming the file.
    let bytes = std::fs::read(&path).unwrap();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated", bytes[..bytes.len() / 2].to_vec(), "truncated"),
        (
            "flipped",
            {
                let mut b = bytes.clone();
                let i = b.len() - 100;
                b[i] ^= 0xff;
                b
            },
            "checksum mismatch",
        ),
        (
            "garbage",
            b"hello world, not a checkpoint".to_vec(),
            "bad magic",
        ),
    ];
    for (name, data, expect) in cases {
        let bad = dir.join(format!("{name}.ckpt"));
        std::fs::write(&bad, data).unwrap();
        let msg = checkpoint::load(&bad, &device::inference())
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains(expect) && msg.contains(&bad.display().to_string()),
            "{msg}"
        );
        assert!(!msg.contains('\n'), "one line: {msg}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
