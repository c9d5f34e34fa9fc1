//! A model bundle: one directory with everything a MotionGlot model needs.
//!
//! ```text
//! models/<name>/
//!   config.json               BundleConfig: GPT-2 and VQ-VAE architectures, vocabulary layout,
//!                             task prefixes, motion rates and length limits, goal grid
//!   tokenizer.json            HF tokenizers file (text BPE + motion/goal/control tokens)
//!   gpt2.safetensors          GPT-2 weights, HF names
//!   vqvae_human.safetensors   T2M-GPT VQ-VAE weights (no `vqvae.` prefix) and
//!   vqvae_robot.safetensors   `normalization.mean` / `normalization.std` [input_dim]
//!   synonyms.tsv              optional: words outside the training texts -> words in them
//!   known_words.txt           optional: the words of the training texts (others that have
//!                             no synonym are left out of prompts)
//! ```
//! Loading checks every file and reports the file and the problem.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::gpt2::{self, Gpt2, Weights};
use super::synonyms::{KnownWords, Synonyms};
use super::template::{TaskPrefixes, Template};
use super::tokenizer::{check_layout, TextCodec};
use super::vocabulary::VocabLayout;
use super::vqvae::{Normalizer, VqVae, VqVaeConfig};
use crate::motion::robot::GoalGrid;

pub const CONFIG_FILE: &str = "config.json";
pub const TOKENIZER_FILE: &str = "tokenizer.json";
pub const GPT_FILE: &str = "gpt2.safetensors";
pub const HUMAN_VQVAE_FILE: &str = "vqvae_human.safetensors";
pub const ROBOT_VQVAE_FILE: &str = "vqvae_robot.safetensors";
pub const SYNONYMS_FILE: &str = "synonyms.tsv";
pub const KNOWN_WORDS_FILE: &str = "known_words.txt";
pub const MEAN_KEY: &str = "normalization.mean";
pub const STD_KEY: &str = "normalization.std";
pub const FORMAT_VERSION: u32 = 1;

/// The shipped default model, relative to the working directory.
pub const DEFAULT_BUNDLE: &str = "models/motionglot-tiny";

/// Which text vocabulary the bundle's tokenizer uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TextVocabulary {
    /// GPT-2's byte-level BPE (the published MotionGlot layout).
    Gpt2Bpe,
    /// A smaller byte-level BPE trained on the bundle's own corpus, same token structure.
    CompactBpe,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MotionConfig {
    /// Motion frames per second (both embodiments).
    pub fps: f32,
    /// Frames per motion token (the VQ-VAEs' temporal downsampling).
    pub frames_per_token: usize,
    /// HumanML3D clips are at most 196 frames = 49 tokens.
    pub max_human_tokens: usize,
    pub max_robot_tokens: usize,
    pub max_text_tokens: usize,
    /// Longest prompt (prefix, input and control tokens) the service accepts.
    pub max_prompt_tokens: usize,
    /// Goal requests look at where the robot stands and re-aim the model every this many
    /// motion codes (see `engine::goal_plan`); 0 samples the whole path open loop, as the paper
    /// does. Requests may choose their own.
    #[serde(default = "default_goal_replan_tokens")]
    pub goal_replan_tokens: usize,
    /// Text-to-robot and text-to-human texts that chain clauses ("walk forward, then turn
    /// left") are answered clause by clause (see `engine::clause_plan`): for a model that does
    /// single steps far better than the compositions it never saw. Off for checkpoints that
    /// do not say (a model trained on real compositions reads them whole). Requests may choose.
    #[serde(default)]
    pub split_clauses: bool,
}

/// Four codes (0.8 s): measured on the shipped model, fewer re-aim before the motion gets
/// under way, more let it overshoot (see the model card).
pub const DEFAULT_GOAL_REPLAN_TOKENS: usize = 4;

fn default_goal_replan_tokens() -> usize {
    DEFAULT_GOAL_REPLAN_TOKENS
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            fps: 20.0,
            frames_per_token: 4,
            max_human_tokens: 49,
            max_robot_tokens: 100,
            max_text_tokens: 64,
            max_prompt_tokens: 128,
            goal_replan_tokens: DEFAULT_GOAL_REPLAN_TOKENS,
            split_clauses: false,
        }
    }
}

impl MotionConfig {
    /// The default limits, shrunk where a small context window cannot hold them: at most half
    /// of the positions for the prompt and half for the answer.
    pub fn fitting(n_positions: usize) -> Self {
        let d = Self::default();
        let half = n_positions / 2;
        let answer = half.saturating_sub(2);
        Self {
            max_human_tokens: d.max_human_tokens.min(answer),
            max_robot_tokens: d.max_robot_tokens.min(answer),
            max_text_tokens: d.max_text_tokens.min(answer),
            max_prompt_tokens: d.max_prompt_tokens.min(n_positions - half),
            ..d
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BundleConfig {
    pub format_version: u32,
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub text_vocabulary: TextVocabulary,
    pub gpt: gpt2::Config,
    pub human_vqvae: VqVaeConfig,
    pub robot_vqvae: VqVaeConfig,
    pub vocabulary: VocabLayout,
    pub prefixes: TaskPrefixes,
    pub motion: MotionConfig,
    pub goal_grid: GoalGrid,
}

#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    #[error("{}: file not found", .0.display())]
    Missing(PathBuf),
    #[error("{}: {problem}", path.display())]
    Invalid { path: PathBuf, problem: String },
}

fn invalid(path: &Path, problem: impl std::fmt::Display) -> BundleError {
    BundleError::Invalid {
        path: path.to_path_buf(),
        problem: problem.to_string(),
    }
}

impl BundleConfig {
    /// Cross-checks the parts of the config against each other.
    pub fn validate(&self) -> Result<(), String> {
        if self.format_version != FORMAT_VERSION {
            return Err(format!(
                "format_version {} is not supported (expected {FORMAT_VERSION})",
                self.format_version
            ));
        }
        self.gpt.validate().map_err(|e| e.to_string())?;
        self.vocabulary.validate().map_err(|e| e.to_string())?;
        let v = &self.vocabulary;
        if self.gpt.vocab_size != v.size as usize {
            return Err(format!(
                "gpt.vocab_size {} differs from the vocabulary layout's {} ids",
                self.gpt.vocab_size, v.size
            ));
        }
        for (name, vq, codes, dim) in [
            ("human_vqvae", &self.human_vqvae, v.human_motion.count, 263),
            ("robot_vqvae", &self.robot_vqvae, v.robot_motion.count, 3),
        ] {
            vq.validate().map_err(|e| format!("{name}: {e}"))?;
            if vq.nb_code as u32 != codes {
                return Err(format!(
                    "{name}.nb_code {} differs from the vocabulary's {codes} motion tokens",
                    vq.nb_code
                ));
            }
            if vq.input_dim != dim {
                return Err(format!(
                    "{name}.input_dim is {}, expected {dim}",
                    vq.input_dim
                ));
            }
            if vq.frames_per_token() != self.motion.frames_per_token {
                return Err(format!(
                    "{name} has {} frames per token, motion.frames_per_token is {}",
                    vq.frames_per_token(),
                    self.motion.frames_per_token
                ));
            }
        }
        if self.goal_grid.cell_count() != v.goal.count {
            return Err(format!(
                "the goal grid has {} cells, the vocabulary {} goal tokens",
                self.goal_grid.cell_count(),
                v.goal.count
            ));
        }
        let m = &self.motion;
        if !(m.fps.is_finite() && m.fps > 0.0) {
            return Err(format!("motion.fps must be positive, got {}", m.fps));
        }
        let longest = m
            .max_human_tokens
            .max(m.max_robot_tokens + 1)
            .max(m.max_text_tokens)
            + 1;
        if m.max_prompt_tokens + longest > self.gpt.n_positions {
            return Err(format!(
                "max_prompt_tokens {} + the longest answer {longest} exceed gpt.n_positions {}",
                m.max_prompt_tokens, self.gpt.n_positions
            ));
        }
        Ok(())
    }
}

/// A motion VQ-VAE with the statistics its features are normalised with.
#[derive(Debug)]
pub struct MotionTokenizer {
    /// Shared with streaming decoders.
    pub vqvae: Arc<VqVae>,
    pub normalizer: Normalizer,
}

impl MotionTokenizer {
    /// Raw features `[T, D]` -> codes.
    pub fn encode(&self, features: &Tensor) -> Result<Vec<u32>, super::vqvae::VqVaeError> {
        let normalised = self.normalizer.normalize(features)?;
        let codes = self.vqvae.encode(&normalised.unsqueeze(0)?)?;
        Ok(codes.squeeze(0)?.to_vec1::<u32>()?)
    }

    /// Codes -> raw features `[T, D]`.
    pub fn decode(&self, codes: &[u32]) -> Result<Tensor, super::vqvae::VqVaeError> {
        let normalised = self.vqvae.decode_codes(codes)?;
        self.normalizer.denormalize(&normalised)
    }

    /// Code sequences of one length -> raw features `[T, D]` each, in one decoder batch.
    pub fn decode_batch(&self, codes: &[&[u32]]) -> Result<Vec<Tensor>, super::vqvae::VqVaeError> {
        let Some(first) = codes.first() else {
            return Ok(Vec::new());
        };
        if codes.iter().any(|c| c.len() != first.len()) {
            return Err(super::vqvae::VqVaeError::Config(
                "a decoder batch needs code sequences of one length".into(),
            ));
        }
        for c in codes {
            self.vqvae.check_codes(c)?;
        }
        let flat: Vec<u32> = codes.iter().flat_map(|c| c.iter().copied()).collect();
        let batch = Tensor::from_vec(flat, (codes.len(), first.len()), self.vqvae.device())?;
        let decoded = self.vqvae.decode(&batch)?;
        (0..codes.len())
            .map(|i| self.normalizer.denormalize(&decoded.get(i)?))
            .collect()
    }
}

/// A loaded, validated bundle.
pub struct ModelBundle {
    pub dir: PathBuf,
    pub config: BundleConfig,
    pub text: TextCodec,
    pub template: Template,
    pub gpt: Gpt2,
    pub human: MotionTokenizer,
    pub robot: MotionTokenizer,
    /// Applied to text prompts before tokenisation (see [`super::synonyms`]).
    pub synonyms: Synonyms,
}

impl ModelBundle {
    pub fn load(dir: &Path, device: &Device) -> Result<Self, BundleError> {
        Self::load_with_weights(dir, device, Weights::F32)
    }

    /// Loads with the GPT's weights stored as `weights` (quantized formats read several times
    /// fewer bytes per decode step; embeddings, norms and activations stay f32).
    pub fn load_with_weights(
        dir: &Path,
        device: &Device,
        weights: Weights,
    ) -> Result<Self, BundleError> {
        if !dir.is_dir() {
            return Err(BundleError::Missing(dir.to_path_buf()));
        }
        let config = read_config(&dir.join(CONFIG_FILE))?;
        let tokenizer_path = require(&dir.join(TOKENIZER_FILE))?;
        let text =
            TextCodec::from_file(&tokenizer_path).map_err(|e| invalid(&tokenizer_path, e))?;
        check_layout(text.tokenizer(), &config.vocabulary)
            .map_err(|e| invalid(&tokenizer_path, e))?;
        let gpt = load_gpt(&dir.join(GPT_FILE), &config.gpt, device, weights)?;
        let human =
            load_motion_tokenizer(&dir.join(HUMAN_VQVAE_FILE), &config.human_vqvae, device)?;
        let robot =
            load_motion_tokenizer(&dir.join(ROBOT_VQVAE_FILE), &config.robot_vqvae, device)?;
        let template = Template::new(config.vocabulary.clone(), config.prefixes.clone());
        let synonyms = load_synonyms(dir)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            config,
            text,
            template,
            gpt,
            human,
            robot,
            synonyms,
        })
    }

    /// Total size of the bundle's files in bytes.
    pub fn size_on_disk(&self) -> u64 {
        [
            CONFIG_FILE,
            TOKENIZER_FILE,
            GPT_FILE,
            HUMAN_VQVAE_FILE,
            ROBOT_VQVAE_FILE,
            SYNONYMS_FILE,
            KNOWN_WORDS_FILE,
        ]
        .iter()
        .filter_map(|f| std::fs::metadata(self.dir.join(f)).ok())
        .map(|m| m.len())
        .sum()
    }
}

fn load_synonyms(dir: &Path) -> Result<Synonyms, BundleError> {
    let path = dir.join(SYNONYMS_FILE);
    let synonyms = if path.exists() {
        Synonyms::read(&path).map_err(|e| invalid(&path, e))?
    } else {
        Synonyms::default()
    };
    let path = dir.join(KNOWN_WORDS_FILE);
    if !path.exists() {
        return Ok(synonyms);
    }
    let known = KnownWords::read(&path).map_err(|e| invalid(&path, e))?;
    Ok(synonyms.with_known_words(known))
}

fn require(path: &Path) -> Result<PathBuf, BundleError> {
    if path.is_file() {
        Ok(path.to_path_buf())
    } else {
        Err(BundleError::Missing(path.to_path_buf()))
    }
}

pub fn read_config(path: &Path) -> Result<BundleConfig, BundleError> {
    let path = require(path)?;
    let text = std::fs::read_to_string(&path).map_err(|e| invalid(&path, e))?;
    let config: BundleConfig = serde_json::from_str(&text).map_err(|e| invalid(&path, e))?;
    config.validate().map_err(|e| invalid(&path, e))?;
    Ok(config)
}

/// Reads a safetensors file and rejects non-finite weights, naming the tensor.
pub fn read_finite_tensors(
    path: &Path,
    device: &Device,
) -> Result<HashMap<String, Tensor>, BundleError> {
    let path = require(path)?;
    let tensors = candle_core::safetensors::load(&path, device).map_err(|e| invalid(&path, e))?;
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    for name in names {
        let values = tensors[name]
            .to_dtype(DType::F32)
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .map_err(|e| invalid(&path, format!("{name}: {e}")))?;
        if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
            return Err(invalid(&path, format!("tensor {name} contains {bad}")));
        }
    }
    Ok(tensors)
}

fn load_gpt(
    path: &Path,
    config: &gpt2::Config,
    device: &Device,
    weights: Weights,
) -> Result<Gpt2, BundleError> {
    let tensors = read_finite_tensors(path, device)?;
    // The dense layers take the builder's dtype; everything else is converted to F32 at load.
    let vb = VarBuilder::from_tensors(tensors, weights.load_dtype(), device);
    Gpt2::load_as(vb, config, weights).map_err(|e| invalid(path, e))
}

fn load_motion_tokenizer(
    path: &Path,
    config: &VqVaeConfig,
    device: &Device,
) -> Result<MotionTokenizer, BundleError> {
    let tensors = read_finite_tensors(path, device)?;
    let stat = |key: &str| {
        tensors
            .get(key)
            .cloned()
            .ok_or_else(|| invalid(path, format!("tensor {key} is missing")))
    };
    let normalizer = Normalizer::new(stat(MEAN_KEY)?, stat(STD_KEY)?, config.input_dim)
        .map_err(|e| invalid(path, e))?;
    let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
    let vqvae = Arc::new(VqVae::load(vb, config).map_err(|e| invalid(path, e))?);
    Ok(MotionTokenizer { vqvae, normalizer })
}

/// Everything needed to write a bundle directory.
pub struct BundleParts {
    pub config: BundleConfig,
    pub tokenizer: tokenizers::Tokenizer,
    pub gpt: HashMap<String, Tensor>,
    pub human_vqvae: HashMap<String, Tensor>,
    pub robot_vqvae: HashMap<String, Tensor>,
}

impl BundleParts {
    /// Writes the files, then loads the result back so that a bundle that would not load is
    /// never left behind silently.
    pub fn write(self, dir: &Path) -> anyhow::Result<ModelBundle> {
        use anyhow::Context;
        self.config
            .validate()
            .map_err(|e| anyhow::anyhow!("bundle config: {e}"))?;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let config_path = dir.join(CONFIG_FILE);
        std::fs::write(
            &config_path,
            serde_json::to_string_pretty(&self.config)? + "\n",
        )
        .with_context(|| format!("writing {}", config_path.display()))?;
        self.tokenizer
            .save(dir.join(TOKENIZER_FILE), false)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", TOKENIZER_FILE))?;
        for (file, tensors) in [
            (GPT_FILE, &self.gpt),
            (HUMAN_VQVAE_FILE, &self.human_vqvae),
            (ROBOT_VQVAE_FILE, &self.robot_vqvae),
        ] {
            let path = dir.join(file);
            candle_core::safetensors::save(tensors, &path)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        Ok(ModelBundle::load(dir, &Device::Cpu)?)
    }
}
