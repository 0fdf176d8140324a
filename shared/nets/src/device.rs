//! The one place the compute device is chosen.
//!
//! burn 0.22 picks the backend at run time through a `Device`. rtexpo uses the pure-Rust `flex`
//! CPU backend (with its AVX-512 kernels), measured fastest here by `rtexpo bench nets`.
//! Training adds autodiff on top of the same device.

use burn::prelude::Device;

/// The device networks run on for inference (sampling, Q evaluation).
pub fn inference() -> Device {
    Device::flex()
}

/// The same device with autodiff, for training.
pub fn training() -> Device {
    inference().autodiff()
}

/// Compute threads used by the CPU backend unless `RAYON_NUM_THREADS` says otherwise.
/// `rtexpo bench nets` measured one thread faster than two at these sizes on the 2-core
/// machine (the second thread costs more in synchronization than it gains, and it competes
/// with the simulator and the IPC).
pub const DEFAULT_THREADS: usize = 1;

/// Applies [`DEFAULT_THREADS`]. Call first thing in `main`, before any thread exists.
pub fn limit_threads() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: called at the start of `main`, before any other thread is spawned.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", DEFAULT_THREADS.to_string()) };
    }
}
