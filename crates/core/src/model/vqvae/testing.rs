//! Fixtures and small models shared by the VQ-VAE unit tests.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::{Result, VqVae, VqVaeConfig};

pub(super) const TOL: f32 = 1e-4;

pub(super) struct Fixture {
    pub(super) model: VqVae,
    pub(super) io: HashMap<String, Tensor>,
}

pub(super) fn load_fixture(dir: &Path, name: &str, ext: &str) -> Result<Fixture> {
    let stem = format!("t2mgpt_vqvae_{name}_small");
    let cfg = VqVaeConfig::from_arch_json(dir.join(format!("{stem}.arch.json")))?;
    let model = VqVae::from_checkpoint(dir.join(format!("{stem}.{ext}")), &cfg, &Device::Cpu)?;
    let io =
        candle_core::safetensors::load(dir.join(format!("{stem}.io.safetensors")), &Device::Cpu)?;
    Ok(Fixture { model, io })
}

pub(super) fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
    assert_eq!(a.dims(), b.dims());
    Ok((a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?)
}

pub(super) fn human_config() -> VqVaeConfig {
    VqVaeConfig {
        input_dim: 263,
        nb_code: 32,
        code_dim: 16,
        output_emb_width: 16,
        width: 24,
        ..VqVaeConfig::t2m_gpt_humanml3d()
    }
}

pub(super) fn random_model(cfg: &VqVaeConfig) -> Result<(VarMap, VqVae)> {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = VqVae::load(vb, cfg)?;
    Ok((varmap, model))
}

pub(super) fn pseudo_random_codes(n: usize, nb_code: usize) -> Vec<u32> {
    (0..n).map(|i| ((i * 7 + 3) % nb_code) as u32).collect()
}
