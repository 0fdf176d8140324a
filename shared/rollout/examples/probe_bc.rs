use rand::SeedableRng;
use rtexpo_nets::{ChunkRequest, checkpoint, device};
fn main() {
    let (_, p) = checkpoint::load("runs/policy.ckpt".as_ref(), &device::inference()).unwrap();
    let (_, eps) = rtexpo_rollout::episodes::read_episodes("runs/demos.mcap".as_ref()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    println!(
        "norm action mean {:?}\n std {:?}",
        p.norm.action.mean, p.norm.action.std
    );
    for e in eps.iter().take(3) {
        for t in [0usize, 5, 10, 20] {
            if t + 8 > e.len() {
                continue;
            }
            let out = p
                .sample(
                    &[ChunkRequest {
                        obs: &e.policy_obs[t],
                        prefix: &[],
                        n: 1,
                        noise: None,
                    }],
                    &mut rng,
                )
                .unwrap();
            let a = &out[0].actions;
            let mut err = 0.0;
            let mut mag = 0.0;
            for j in 0..8 {
                for k in 0..7 {
                    let d = a[j * 7 + k] - e.actions[t + j][k];
                    err += d * d;
                    mag += e.actions[t + j][k].powi(2);
                }
            }
            println!(
                "ep {} t {t}: rmse {:.3} rms {:.3}  first pred {:?}\n   first demo {:?}",
                e.id,
                (err / 56.0f32).sqrt(),
                (mag / 56.0f32).sqrt(),
                &a[21..28]
                    .iter()
                    .map(|v| (v * 100.0).round() / 100.0)
                    .collect::<Vec<_>>(),
                e.actions[t + 3]
                    .iter()
                    .map(|v| (v * 100.0).round() / 100.0)
                    .collect::<Vec<_>>()
            );
        }
    }
}
