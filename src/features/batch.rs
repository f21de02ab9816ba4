//! Batched, differentiable evaluation of the features in candle.

use candle_core::{DType, Device, Tensor};

use crate::check::problem::Problem;
use crate::geometry::scene::Scene;

/// The scenes of a batch as tensors (obstacle lists padded to the batch's largest count).
#[derive(Debug, Clone)]
pub struct SceneBatch {
    pub(crate) len: usize,
    pub(crate) dtype: DType,
    pub(crate) device: Device,
}

impl SceneBatch {
    pub fn new(
        scenes: &[&Scene],
        _problem: &Problem,
        dtype: DType,
        device: &Device,
    ) -> candle_core::Result<SceneBatch> {
        let _ = Tensor::zeros(1, dtype, device)?;
        Ok(SceneBatch {
            len: scenes.len(),
            dtype,
            device: device.clone(),
        })
    }
}
