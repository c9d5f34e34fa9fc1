//! Random-weight bundles with the published MotionGlot vocabulary, for tests and benchmarks.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::bundle::{
    BundleConfig, BundleParts, MotionConfig, TextVocabulary, FORMAT_VERSION, MEAN_KEY, STD_KEY,
};
use super::gpt2::{self, Gpt2};
use super::template::TaskPrefixes;
use super::tokenizer::{extend_with_motion_tokens, gpt2 as gpt2_tokenizer};
use super::vocabulary::VocabLayout;
use super::vqvae::{Activation, VqVae, VqVaeConfig};
use crate::motion::robot::GoalGrid;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// 2 layers, width 64, small VQ-VAEs: loads and runs in milliseconds.
    Tiny,
    /// 4 layers, width 256: slow enough for tests that need generation to take a while.
    Small,
    /// GPT-2 small (12 layers, width 768) and the official T2M-GPT VQ-VAE shapes.
    Gpt2Small,
}

fn vqvae_config(input_dim: usize, nb_code: usize, width: usize) -> VqVaeConfig {
    VqVaeConfig {
        input_dim,
        nb_code,
        code_dim: width,
        output_emb_width: width,
        width,
        depth: 3,
        down_t: 2,
        stride_t: 2,
        dilation_growth_rate: 3,
        activation: Activation::Relu,
    }
}

/// The config of a random bundle of the given preset.
pub fn preset_config(preset: Preset) -> BundleConfig {
    let vocabulary = VocabLayout::published();
    let size = vocabulary.size as usize;
    let (name, gpt, vq_width) = match preset {
        Preset::Tiny => (
            "random-tiny",
            gpt2::Config::with_shape(size, 512, 64, 2, 4),
            32,
        ),
        Preset::Small => (
            "random-small",
            gpt2::Config::with_shape(size, 512, 256, 4, 8),
            64,
        ),
        Preset::Gpt2Small => ("random-gpt2-small", gpt2::Config::gpt2_small(size), 512),
    };
    BundleConfig {
        format_version: FORMAT_VERSION,
        name: name.to_string(),
        description: "Random weights with the published MotionGlot vocabulary; for tests and \
                      benchmarks only, its outputs mean nothing."
            .to_string(),
        text_vocabulary: TextVocabulary::Gpt2Bpe,
        gpt,
        human_vqvae: vqvae_config(263, vocabulary.human_motion.count as usize, vq_width),
        robot_vqvae: vqvae_config(3, vocabulary.robot_motion.count as usize, vq_width),
        vocabulary,
        prefixes: TaskPrefixes::default(),
        motion: MotionConfig::default(),
        goal_grid: GoalGrid::default(),
    }
}

/// A reproducible random bundle: GPT-2 initialised as GPT-2 is (normal 0.02, residual
/// projections scaled by 1/sqrt(2 n_layer)), VQ-VAE convolutions as PyTorch initialises them,
/// identity feature normalisation.
pub fn random_bundle(preset: Preset, seed: u64) -> anyhow::Result<BundleParts> {
    let config = preset_config(preset);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let layout = config.vocabulary.clone();
    let tokenizer = extend_with_motion_tokens(gpt2_tokenizer()?, &layout)?;
    let residual_std = 0.02 / (2.0 * config.gpt.n_layer as f32).sqrt();
    let gpt = random_tensors(
        &mut rng,
        |vb| Gpt2::load(vb, &config.gpt).map(drop).map_err(Into::into),
        |name, shape| match (name, shape.len()) {
            (n, 1) if n.ends_with("bias") => Init::Zero,
            (_, 1) => Init::One,
            (n, _) if n.ends_with("c_proj.weight") => Init::Normal(residual_std),
            _ => Init::Normal(0.02),
        },
    )?;
    let human_vqvae = random_vqvae(&mut rng, &config.human_vqvae)?;
    let robot_vqvae = random_vqvae(&mut rng, &config.robot_vqvae)?;
    Ok(BundleParts {
        config,
        tokenizer,
        gpt,
        human_vqvae,
        robot_vqvae,
    })
}

fn random_vqvae(
    rng: &mut ChaCha8Rng,
    config: &VqVaeConfig,
) -> anyhow::Result<HashMap<String, Tensor>> {
    let mut tensors = random_tensors(
        rng,
        |vb| VqVae::load(vb, config).map(drop).map_err(Into::into),
        |name, shape| match shape {
            _ if name.ends_with("codebook") => Init::Normal(1.0),
            [_, fan_in @ ..] if name.ends_with("weight") => {
                Init::Uniform(1.0 / (fan_in.iter().product::<usize>() as f32).sqrt())
            }
            _ => Init::Uniform(0.05),
        },
    )?;
    let d = config.input_dim;
    tensors.insert(
        MEAN_KEY.to_string(),
        Tensor::zeros(d, DType::F32, &Device::Cpu)?,
    );
    tensors.insert(
        STD_KEY.to_string(),
        Tensor::ones(d, DType::F32, &Device::Cpu)?,
    );
    Ok(tensors)
}

enum Init {
    Zero,
    One,
    Normal(f32),
    Uniform(f32),
}

/// Lets `build` declare a model's parameters on a VarMap, then fills each one from `rng` in
/// name order (so the result depends on the seed only).
fn random_tensors(
    rng: &mut ChaCha8Rng,
    build: impl FnOnce(VarBuilder) -> anyhow::Result<()>,
    init: impl Fn(&str, &[usize]) -> Init,
) -> anyhow::Result<HashMap<String, Tensor>> {
    let varmap = VarMap::new();
    build(VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu))?;
    let vars = varmap.data().lock().expect("varmap lock").clone();
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let mut tensors = HashMap::with_capacity(names.len());
    for name in names {
        let shape = vars[name].dims().to_vec();
        let n: usize = shape.iter().product();
        let values: Vec<f32> = match init(name, &shape) {
            Init::Zero => vec![0.0; n],
            Init::One => vec![1.0; n],
            Init::Normal(std) => (0..n).map(|_| std * standard_normal(rng)).collect(),
            Init::Uniform(bound) => (0..n).map(|_| rng.random_range(-bound..bound)).collect(),
        };
        tensors.insert(name.clone(), Tensor::from_vec(values, shape, &Device::Cpu)?);
    }
    Ok(tensors)
}

/// Box-Muller: rand's own normal distribution lives in another crate.
fn standard_normal(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_random_bundle_round_trips_through_disk() {
        let dir = tempfile::tempdir().unwrap();
        let bundle = random_bundle(Preset::Tiny, 3)
            .unwrap()
            .write(dir.path())
            .unwrap();
        assert_eq!(bundle.config.vocabulary.size, 51694);
        assert_eq!(bundle.text.token_to_id("<robot_motion_id_0>"), Some(50769));
        assert_eq!(bundle.text.encode("Hello world").unwrap(), vec![15496, 995]);
        let again = random_bundle(Preset::Tiny, 3).unwrap();
        let a = &again.gpt["h.0.attn.c_attn.weight"];
        let b = candle_core::safetensors::load(dir.path().join("gpt2.safetensors"), &Device::Cpu)
            .unwrap()
            .remove("h.0.attn.c_attn.weight")
            .unwrap();
        let diff: f32 = (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert_eq!(diff, 0.0, "same seed, same weights");
    }
}
