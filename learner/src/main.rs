//! `rtexpo-learner`: one of the three online processes of Real-Time EXPO-FT.
//!
//! Not implemented yet: the online system (iceoryx2 services, training) is issue [F2]. Today the
//! binary only shows that it can load a base-policy checkpoint:
//! `rtexpo-learner --check-checkpoint FILE`.

fn main() -> std::process::ExitCode {
    rtexpo_nets::checkpoint::placeholder_main("rtexpo-learner")
}
