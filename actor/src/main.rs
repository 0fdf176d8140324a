//! `rtexpo-actor`: one of the three online processes of Real-Time EXPO-FT.
//!
//! Not implemented yet: the online system (iceoryx2 services, training) is issue [F2]. Today the
//! binary only shows that it can load a base-policy checkpoint:
//! `rtexpo-actor --check-checkpoint FILE`.

use std::process::ExitCode;

fn main() -> ExitCode {
    rtexpo_nets::device::limit_threads();
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.as_slice() {
        [flag, path] if flag == "--check-checkpoint" => {
            match rtexpo_nets::checkpoint::load(path.as_ref(), &rtexpo_nets::device::inference()) {
                Ok((header, policy)) => {
                    println!(
                        "{path}: task {}, version {}, obs {} -> {} x {} actions, {} Euler steps",
                        header.task,
                        header.version,
                        policy.config.obs_dim,
                        policy.config.horizon,
                        policy.config.action_dim,
                        policy.flow_steps
                    );
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::FAILURE
                }
            }
        }
        _ => {
            eprintln!(
                "error: rtexpo-actor is not implemented yet (issue [F2]); usage: rtexpo-actor --check-checkpoint FILE"
            );
            ExitCode::from(2)
        }
    }
}
