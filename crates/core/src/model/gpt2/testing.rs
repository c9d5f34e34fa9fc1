//! The HF tiny-GPT-2 fixture and helpers shared by the GPT-2 unit tests.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};

use super::{load_hf_dir, Gpt2};
use crate::test_support::fixtures_dir;

pub(super) fn tiny() -> Option<(Gpt2, HashMap<String, Tensor>)> {
    let dir = fixtures_dir()?.join("hf_gpt2_tiny");
    let model = load_hf_dir(&dir, &Device::Cpu).unwrap();
    let io = candle_core::safetensors::load(dir.join("io.safetensors"), &Device::Cpu).unwrap();
    Some((model, io))
}

pub(super) fn ids(io: &HashMap<String, Tensor>, key: &str) -> Vec<u32> {
    io[key]
        .to_dtype(DType::I64)
        .unwrap()
        .to_vec1::<i64>()
        .unwrap()
        .into_iter()
        .map(|x| x as u32)
        .collect()
}

pub(super) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}
