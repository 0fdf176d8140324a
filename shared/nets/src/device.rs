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
