//! Evaluation of the demonstrator under observation delay: [`run_demonstrator`] runs it for a
//! range of seeds and counts the outcomes ([`DemoStats`]); the integration tests and the delay
//! numbers in the module doc use it.

use std::ops::Range;

use super::{DynamicPicking, DynamicPickingConfig, DynamicPickingDemonstrator, PickGains};
pub use crate::evaluation::DemoStats;
use crate::evaluation::run_episodes;

/// Runs the default demonstrator on the default task for every seed in `seeds`, acting at step
/// t on the observation of step `t - delay` (the first observation while `t < delay`).
pub fn run_demonstrator(delay: usize, seeds: Range<u64>) -> DemoStats {
    let (config, gains) = (DynamicPickingConfig::default(), PickGains::default());
    run_demonstrator_with(&config, &gains, delay, seeds)
}

/// [`run_demonstrator`] with a custom task configuration and demonstrator gains.
pub fn run_demonstrator_with(
    config: &DynamicPickingConfig,
    gains: &PickGains,
    delay: usize,
    seeds: Range<u64>,
) -> DemoStats {
    let mut task = DynamicPicking::with_config(config.clone());
    let mut demo = DynamicPickingDemonstrator::with_gains(gains.clone());
    run_episodes(&mut task, &mut demo, delay, seeds)
}
