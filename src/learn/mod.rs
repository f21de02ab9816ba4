//! Learning: one conditional WGAN (generator G(z, c), critic D(x, c)) per factor of the plan,
//! trained with a gradient penalty and the paper's analytic term (eq. 6).
//!
//! The pieces: [`config`] (hyper-parameters, YAML), [`spec`] (what each module samples and
//! from what), [`nets`] (image encoder, generator, critic), [`wgan`] (the losses),
//! [`dataset`] (tensors for training), [`checkpoint`] (safetensors + manifest), [`curves`]
//! (loss CSV and PNG), [`train`] (the resumable loop), and for reusing trained modules in
//! other problems [`signature`] (what a factor's module computes, without names) and
//! [`library`] (a directory of modules matched to factors by signature).

pub mod checkpoint;
pub mod config;
pub mod curves;
pub mod dataset;
pub mod library;
pub mod nets;
pub mod problem;
pub mod relation;
pub mod signature;
pub mod spec;
pub mod train;
pub mod wgan;

use std::path::PathBuf;

pub use config::{RelativeCritic, TrainConfig};
pub use nets::ModuleSizes;
pub use problem::{model_spec, module_sizes};
pub use spec::{FactorSpec, ModelSpec, Slot, SlotKind, Variant};

/// Errors of the learning phase.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum LearnError {
    /// The message carries the cause, so it is not also a `source` (miette would print it
    /// twice); sampling code turns these errors into text.
    #[error("tensor computation failed: {0}")]
    Candle(candle_core::Error),
    /// As for [`LearnError::Candle`], the message carries the I/O error.
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{path}: invalid training config")]
    Config {
        path: PathBuf,
        #[source]
        source: config::ConfigError,
    },
    #[error("{path}: unreadable model manifest: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error("{path}: the model does not match this problem: {what}")]
    Mismatch { path: PathBuf, what: String },
    #[error("training data: {0}")]
    Data(String),
    #[error("module library: {0}")]
    Library(String),
    #[error(transparent)]
    Signature(#[from] signature::SignatureError),
    #[error(
        "non-finite {which} ({value}) in factor `{factor}` at step {step}; \
         training stopped, the last good checkpoint is kept in {dir}"
    )]
    NonFinite {
        factor: String,
        step: usize,
        which: &'static str,
        value: f32,
        dir: PathBuf,
    },
    #[error("interrupted; progress up to step {step} of factor `{factor}` is saved in {dir}")]
    Interrupted {
        factor: String,
        step: usize,
        dir: PathBuf,
    },
}

pub type Result<T> = std::result::Result<T, LearnError>;

/// Sets up the process once, at start-up, before any thread exists (the `dgcs` binary and
/// the benches call it; changing the environment while threads run is a data race):
/// - candle keeps the graph of its backward pass (`CANDLE_GRAD_DO_NOT_DETACH`), without which
///   the gradient penalty's parameter gradient is silently zero (`cargo test` gets it from
///   `.cargo/config.toml`);
/// - rayon's global pool, where data generation and evaluation run in parallel, is built with
///   an explicit thread count (the user's `RAYON_NUM_THREADS`, else one per core), and then
///   candle's kernels are told to stay on their calling thread (candle reads
///   `RAYON_NUM_THREADS` at every matmul): for these small matrices splitting a matmul costs
///   more than it gains, and training runs one module per core instead (docs/learning.md).
pub fn prepare_process() {
    std::env::set_var("CANDLE_GRAD_DO_NOT_DETACH", "1");
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    // fails only if the pool was already built, which leaves it as it was
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global();
    std::env::set_var("RAYON_NUM_THREADS", "1");
}

/// The device every network and tensor of training and sampling lives on, chosen here only:
/// the first CUDA device when dgcs is built with `--features cuda` and one is present, else
/// the CPU.
pub fn device() -> candle_core::Device {
    #[cfg(feature = "cuda")]
    if let Ok(d) = candle_core::Device::new_cuda(0) {
        return d;
    }
    candle_core::Device::Cpu
}

/// A short name of a device for reports (`cpu`, `cuda:0`).
pub fn device_name(device: &candle_core::Device) -> String {
    match device.location() {
        candle_core::DeviceLocation::Cpu => "cpu".into(),
        candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
        candle_core::DeviceLocation::Metal { gpu_id } => format!("metal:{gpu_id}"),
    }
}

impl From<candle_core::Error> for LearnError {
    fn from(e: candle_core::Error) -> Self {
        LearnError::Candle(e)
    }
}

/// Attaches a path to an I/O error.
pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> LearnError {
    let path = path.into();
    move |error| LearnError::Io { path, error }
}
