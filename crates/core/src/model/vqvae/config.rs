//! The VQ-VAE architecture ([`VqVaeConfig`]) with its validation, and the checkpoint tensors it
//! implies: names in T2M-GPT's layer numbering, and shapes.

use std::path::Path;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::{Result, VqVaeError};

/// The tensor under which the quantizer keeps its codebook.
pub(super) const CODEBOOK: &str = "quantizer.codebook";

/// Bounds the time downsampling so that frames-per-token and receptive-field arithmetic
/// cannot overflow; real models use 2 or 3.
const MAX_DOWN_T: usize = 16;

/// Non-linearity inside the residual blocks. The two stand-alone activations of the encoder
/// and decoder are always ReLU in T2M-GPT, whatever this says.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    #[default]
    Relu,
    Silu,
    /// The exact (erf) GELU, as `torch.nn.GELU()`.
    Gelu,
}

impl Activation {
    /// The non-linearity applied elementwise; the inference model and its training twin in the
    /// lab share it so that they cannot drift apart.
    pub fn apply(self, x: &Tensor) -> candle_core::Result<Tensor> {
        match self {
            Self::Relu => x.relu(),
            Self::Silu => x.silu(),
            Self::Gelu => x.gelu_erf(),
        }
    }
}

/// Architecture of a T2M-GPT VQ-VAE, in T2M-GPT's own option names so that its
/// `arch.json`/argument dumps deserialise directly (unknown fields are ignored).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VqVaeConfig {
    pub input_dim: usize,
    pub nb_code: usize,
    pub code_dim: usize,
    pub output_emb_width: usize,
    pub width: usize,
    pub depth: usize,
    pub down_t: usize,
    pub stride_t: usize,
    pub dilation_growth_rate: usize,
    #[serde(default)]
    pub activation: Activation,
}

/// A tensor a checkpoint must provide: its name (without `vqvae.`) and shape.
pub type TensorSpec = (String, Vec<usize>);

impl VqVaeConfig {
    /// The released T2M-GPT HumanML3D tokenizer.
    pub fn t2m_gpt_humanml3d() -> Self {
        Self {
            input_dim: 263,
            nb_code: 512,
            code_dim: 512,
            output_emb_width: 512,
            width: 512,
            depth: 3,
            down_t: 2,
            stride_t: 2,
            dilation_growth_rate: 3,
            activation: Activation::Relu,
        }
    }

    /// Reads and validates a T2M-GPT architecture JSON file.
    pub fn from_arch_json(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| VqVaeError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: Self = serde_json::from_str(&text).map_err(|source| VqVaeError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks that the numbers describe a model this module can build and run.
    pub fn validate(&self) -> Result<()> {
        self.check_sizes()?;
        self.check_time_axis()
    }

    fn check_sizes(&self) -> Result<()> {
        let positive = [
            ("input_dim", self.input_dim),
            ("nb_code", self.nb_code),
            ("code_dim", self.code_dim),
            ("output_emb_width", self.output_emb_width),
            ("width", self.width),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            return Err(VqVaeError::Config(format!("{name} must be positive")));
        }
        if self.output_emb_width != self.code_dim {
            return Err(VqVaeError::Config(format!(
                "output_emb_width ({}) must equal code_dim ({}): the quantizer compares encoder outputs with codebook rows",
                self.output_emb_width, self.code_dim
            )));
        }
        if self.nb_code > u32::MAX as usize {
            return Err(VqVaeError::Config("nb_code does not fit u32 codes".into()));
        }
        Ok(())
    }

    fn check_time_axis(&self) -> Result<()> {
        // T2M-GPT's decoder always upsamples by 2, so any other stride would not invert the
        // encoder's downsampling.
        if self.stride_t != 2 {
            return Err(VqVaeError::Config(format!(
                "stride_t must be 2 (the T2M-GPT decoder upsamples by 2), got {}",
                self.stride_t
            )));
        }
        if self.down_t > MAX_DOWN_T {
            return Err(VqVaeError::Config(format!(
                "down_t must be at most {MAX_DOWN_T}, got {}",
                self.down_t
            )));
        }
        match self.res_stack_reach() {
            Some(reach) if self.dilation_growth_rate > 0 && reach <= i32::MAX as usize => Ok(()),
            _ => Err(VqVaeError::Config(
                "dilation_growth_rate must be positive and, with depth, give dilations below 2^31"
                    .into(),
            )),
        }
    }

    /// Motion frames per code: the encoder's total time downsampling.
    pub fn frames_per_token(&self) -> usize {
        u32::try_from(self.down_t).map_or(usize::MAX, |e| self.stride_t.saturating_pow(e))
    }

    /// Every tensor `VqVae::load` reads, in layer order, with its shape under this config.
    pub fn tensor_shapes(&self) -> Vec<TensorSpec> {
        let (w, emb) = (self.width, self.output_emb_width);
        let mut specs = Vec::new();
        push_conv(&mut specs, &encoder_layer(0), w, self.input_dim, 3);
        for stage in 0..self.down_t {
            let prefix = encoder_layer(2 + stage);
            push_conv(&mut specs, &format!("{prefix}.0"), w, w, self.down_kernel());
            self.push_res_stack(&mut specs, &format!("{prefix}.1"));
        }
        push_conv(&mut specs, &encoder_layer(2 + self.down_t), emb, w, 3);
        push_conv(&mut specs, &decoder_layer(0), w, emb, 3);
        for stage in 0..self.down_t {
            let prefix = decoder_layer(2 + stage);
            self.push_res_stack(&mut specs, &format!("{prefix}.0"));
            push_conv(&mut specs, &format!("{prefix}.2"), w, w, 3);
        }
        push_conv(&mut specs, &decoder_layer(2 + self.down_t), w, w, 3);
        push_conv(
            &mut specs,
            &decoder_layer(4 + self.down_t),
            self.input_dim,
            w,
            3,
        );
        specs.push((CODEBOOK.to_string(), vec![self.nb_code, self.code_dim]));
        specs
    }

    fn push_res_stack(&self, specs: &mut Vec<TensorSpec>, prefix: &str) {
        for block in 0..self.depth {
            let w = self.width;
            push_conv(specs, &format!("{prefix}.model.{block}.conv1"), w, w, 3);
            push_conv(specs, &format!("{prefix}.model.{block}.conv2"), w, w, 1);
        }
    }

    pub(super) fn down_kernel(&self) -> usize {
        2 * self.stride_t
    }

    pub(super) fn down_padding(&self) -> usize {
        self.stride_t / 2
    }

    /// Dilations of the residual blocks in module order: T2M-GPT builds them growing and then
    /// reverses the list, so block 0 has the largest one.
    pub fn dilations(&self) -> Vec<usize> {
        (0..self.depth)
            .rev()
            .map(|i| self.dilation_growth_rate.saturating_pow(i as u32))
            .collect()
    }

    /// How far (in steps at its own resolution) one residual stack looks to either side.
    fn res_stack_reach(&self) -> Option<usize> {
        (0..self.depth).try_fold(0usize, |total, i| {
            let dilation = self
                .dilation_growth_rate
                .checked_pow(u32::try_from(i).ok()?)?;
            total.checked_add(dilation)
        })
    }
}

pub(super) fn encoder_layer(index: usize) -> String {
    format!("encoder.model.{index}")
}

pub(super) fn decoder_layer(index: usize) -> String {
    format!("decoder.model.{index}")
}

fn push_conv(specs: &mut Vec<TensorSpec>, name: &str, c_out: usize, c_in: usize, kernel: usize) {
    specs.push((format!("{name}.weight"), vec![c_out, c_in, kernel]));
    specs.push((format!("{name}.bias"), vec![c_out]));
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;
    use crate::model::vqvae::testing::{human_config, random_model};
    use crate::test_support::fixtures_dir;

    #[test]
    fn tensor_shapes_match_what_load_creates() -> Result<()> {
        let cfg = human_config();
        let (varmap, _) = random_model(&cfg)?;
        let created: HashMap<String, Vec<usize>> = varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.dims().to_vec()))
            .collect();
        let listed: HashMap<String, Vec<usize>> = cfg.tensor_shapes().into_iter().collect();
        assert_eq!(created, listed);
        Ok(())
    }

    /// Gradients reach every layer on a T2M-GPT training window (64 frames, 16 tokens), which
    /// is shorter than twice the largest padding at token resolution.

    #[test]
    fn arch_json_matches_fixture_description() -> Result<()> {
        let Some(dir) = fixtures_dir() else {
            return Ok(());
        };
        let human = VqVaeConfig::from_arch_json(dir.join("t2mgpt_vqvae_human_small.arch.json"))?;
        assert_eq!(human, human_config());
        assert_eq!(human.frames_per_token(), 4);
        let robot = VqVaeConfig::from_arch_json(dir.join("t2mgpt_vqvae_robot_small.arch.json"))?;
        assert_eq!((robot.input_dim, robot.nb_code), (3, 16));
        Ok(())
    }

    #[test]
    fn bad_configs_are_rejected() {
        let base = VqVaeConfig::t2m_gpt_humanml3d();
        let bad = [
            VqVaeConfig {
                stride_t: 3,
                ..base.clone()
            },
            VqVaeConfig {
                width: 0,
                ..base.clone()
            },
            VqVaeConfig {
                code_dim: 256,
                ..base.clone()
            },
            VqVaeConfig {
                down_t: 40,
                ..base.clone()
            },
            VqVaeConfig {
                depth: 64,
                ..base.clone()
            },
        ];
        for cfg in bad {
            assert!(
                matches!(cfg.validate(), Err(VqVaeError::Config(_))),
                "{cfg:?}"
            );
        }
        assert!(base.validate().is_ok());
    }

    #[test]
    fn arch_json_activations() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("arch.json");
        let mut json = serde_json::to_value(VqVaeConfig::t2m_gpt_humanml3d()).unwrap();
        json["activation"] = "gelu".into();
        std::fs::write(&path, json.to_string()).unwrap();
        let cfg = VqVaeConfig::from_arch_json(&path).unwrap();
        assert_eq!(cfg.activation, Activation::Gelu);

        json["activation"] = "tanh".into();
        std::fs::write(&path, json.to_string()).unwrap();
        assert!(matches!(
            VqVaeConfig::from_arch_json(&path),
            Err(VqVaeError::Json { .. })
        ));
    }
}
