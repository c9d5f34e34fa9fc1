//! Assembling a bundle from real checkpoints: an HF GPT-2 directory and two T2M-GPT VQ-VAEs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use candle_core::{DType, Device, Tensor};

use super::bundle::{
    read_finite_tensors, BundleConfig, BundleParts, MotionConfig, TextVocabulary, FORMAT_VERSION,
    MEAN_KEY, STD_KEY,
};
use super::gpt2;
use super::template::TaskPrefixes;
use super::tokenizer::{extend_with_motion_tokens, gpt2 as gpt2_tokenizer, TextCodec, END_OF_TEXT};
use super::vocabulary::{ControlTokens, NamedToken, TokenRange, VocabLayout};
use super::vqvae::VqVaeConfig;
use crate::motion::robot::GoalGrid;

/// One T2M-GPT VQ-VAE as its training code leaves it.
#[derive(Debug, Clone)]
pub struct VqVaeSource {
    /// `.pth` (`{'net': state_dict}`) or `.safetensors`, `vqvae.` prefix optional.
    pub checkpoint: PathBuf,
    /// Architecture in T2M-GPT option names.
    pub arch: PathBuf,
    /// `mean.npy` / `std.npy` of the features ([input_dim] float32); identity when absent.
    pub mean: Option<PathBuf>,
    pub std: Option<PathBuf>,
}

#[derive(Debug, Clone)]
pub struct ImportSources {
    pub name: String,
    /// `config.json` + `model.safetensors` (+ `tokenizer.json` for a MotionGlot checkpoint).
    pub gpt_dir: PathBuf,
    /// Overrides the tokenizer of `gpt_dir`; without either, GPT-2's BPE extended with the
    /// published MotionGlot tokens.
    pub tokenizer: Option<PathBuf>,
    pub human: VqVaeSource,
    pub robot: VqVaeSource,
}

pub fn import(sources: &ImportSources) -> anyhow::Result<BundleParts> {
    let device = Device::Cpu;
    let gpt_config = read_gpt_config(&sources.gpt_dir.join("config.json"))?;
    let tokenizer = import_tokenizer(sources)?;
    let codec = TextCodec::new(tokenizer.clone())?;
    let vocabulary = layout_from_tokenizer(&codec, gpt_config.vocab_size as u32)?;
    let text_vocabulary = if vocabulary.text.count == 50256 {
        TextVocabulary::Gpt2Bpe
    } else {
        TextVocabulary::CompactBpe
    };
    let mut gpt = read_finite_tensors(&sources.gpt_dir.join("model.safetensors"), &device)?;
    // The causal-mask buffers are constants the forward pass rebuilds.
    gpt.retain(|name, _| !name.ends_with(".attn.bias") && !name.ends_with(".attn.masked_bias"));
    let (human_vqvae, human_tensors) = import_vqvae(&sources.human)?;
    let (robot_vqvae, robot_tensors) = import_vqvae(&sources.robot)?;
    let config = BundleConfig {
        format_version: FORMAT_VERSION,
        name: sources.name.clone(),
        description: format!(
            "Imported from {} and T2M-GPT VQ-VAE checkpoints.",
            sources.gpt_dir.display()
        ),
        text_vocabulary,
        gpt: gpt_config.clone(),
        human_vqvae,
        robot_vqvae,
        vocabulary,
        prefixes: TaskPrefixes::default(),
        motion: MotionConfig::fitting(gpt_config.n_positions),
        goal_grid: GoalGrid::default(),
    };
    Ok(BundleParts {
        config,
        tokenizer,
        gpt,
        human_vqvae: human_tensors,
        robot_vqvae: robot_tensors,
    })
}

fn read_gpt_config(path: &Path) -> anyhow::Result<gpt2::Config> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let config: gpt2::Config =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    config
        .validate()
        .with_context(|| path.display().to_string())?;
    Ok(config)
}

fn import_tokenizer(sources: &ImportSources) -> anyhow::Result<tokenizers::Tokenizer> {
    let beside = sources.gpt_dir.join("tokenizer.json");
    let path = sources
        .tokenizer
        .clone()
        .or_else(|| beside.is_file().then_some(beside));
    let tokenizer = match &path {
        Some(p) => tokenizers::Tokenizer::from_file(p)
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        None => gpt2_tokenizer()?,
    };
    if tokenizer.token_to_id("<human_motion_id_0>").is_some() {
        return Ok(tokenizer);
    }
    // A plain text tokenizer: give it the MotionGlot tokens after its text vocabulary.
    let Some(eot) = tokenizer.token_to_id(END_OF_TEXT) else {
        bail!("the tokenizer has neither MotionGlot tokens nor {END_OF_TEXT}");
    };
    Ok(extend_with_motion_tokens(
        tokenizer,
        &VocabLayout::after_text(eot, 512, 128, 784),
    )?)
}

/// Reads the layout off the tokenizer's token names, so a checkpoint's own tokenizer decides.
pub fn layout_from_tokenizer(codec: &TextCodec, size: u32) -> anyhow::Result<VocabLayout> {
    let id = |name: &str| {
        codec
            .token_to_id(name)
            .with_context(|| format!("the tokenizer has no {name}"))
    };
    let range = |pattern: &str| -> anyhow::Result<TokenRange> {
        let name = |c: u32| pattern.replace("{}", &c.to_string());
        let start = id(&name(0))?;
        let count = (0..)
            .take_while(|&c| codec.token_to_id(&name(c)) == Some(start + c))
            .count() as u32;
        Ok(TokenRange {
            start,
            count,
            name_pattern: Some(pattern.to_string()),
        })
    };
    let eot = id(END_OF_TEXT)?;
    let reference = VocabLayout::published();
    let named = |t: &NamedToken| -> anyhow::Result<NamedToken> {
        Ok(NamedToken {
            name: t.name.clone(),
            id: id(&t.name)?,
        })
    };
    let c = &reference.control;
    let control = ControlTokens {
        eop: named(&c.eop)?,
        toh: named(&c.toh)?,
        tor: named(&c.tor)?,
        tog: named(&c.tog)?,
        mtt: named(&c.mtt)?,
        rmtt: named(&c.rmtt)?,
        trott: named(&c.trott)?,
        gallop: named(&c.gallop)?,
        eog_tthm: named(&c.eog_tthm)?,
        eog_ttrm: named(&c.eog_ttrm)?,
        eog_hmtt: named(&c.eog_hmtt)?,
        eog_rmtt: named(&c.eog_rmtt)?,
        eog_rmg: named(&c.eog_rmg)?,
    };
    let layout = VocabLayout {
        text: TokenRange {
            start: 0,
            count: eot,
            name_pattern: None,
        },
        end_of_text: NamedToken {
            name: END_OF_TEXT.to_string(),
            id: eot,
        },
        human_motion: range("<human_motion_id_{}>")?,
        robot_motion: range("<robot_motion_id_{}>")?,
        goal: range("<goal_id_{}>")?,
        control,
        size,
    };
    layout.validate()?;
    Ok(layout)
}

/// Reads a T2M-GPT checkpoint's tensors, without the `vqvae.` prefix.
pub fn read_vqvae_tensors(path: &Path) -> anyhow::Result<HashMap<String, Tensor>> {
    let is_pth = matches!(
        path.extension().and_then(|e| e.to_str()),
        Some("pth" | "pt" | "tar")
    );
    let tensors: HashMap<String, Tensor> = if is_pth {
        candle_core::pickle::read_all_with_key(path, Some("net"))
            .with_context(|| format!("reading {} (torch pickle, key 'net')", path.display()))?
            .into_iter()
            .collect()
    } else {
        read_finite_tensors(path, &Device::Cpu)?
    };
    Ok(tensors
        .into_iter()
        .map(|(name, t)| {
            let name = name
                .strip_prefix("vqvae.")
                .map(str::to_string)
                .unwrap_or(name);
            (name, t)
        })
        .collect())
}

fn import_vqvae(source: &VqVaeSource) -> anyhow::Result<(VqVaeConfig, HashMap<String, Tensor>)> {
    let config = VqVaeConfig::from_arch_json(&source.arch)?;
    let mut tensors = read_vqvae_tensors(&source.checkpoint)?;
    let d = config.input_dim;
    let stat = |path: &Option<PathBuf>, default: f32| -> anyhow::Result<Tensor> {
        match path {
            Some(p) => Ok(Tensor::read_npy(p)
                .with_context(|| format!("reading {}", p.display()))?
                .to_dtype(DType::F32)?
                .flatten_all()?),
            None => Ok(Tensor::full(default, d, &Device::Cpu)?),
        }
    };
    tensors.insert(MEAN_KEY.to_string(), stat(&source.mean, 0.0)?);
    tensors.insert(STD_KEY.to_string(), stat(&source.std, 1.0)?);
    Ok((config, tensors))
}
