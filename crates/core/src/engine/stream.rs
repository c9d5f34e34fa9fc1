//! Motion frames of one sample as soon as they are final, while its codes are still being
//! generated: the VQ-VAE's windowed decode, then the embodiment's conversion.

use super::generate::GenerateError;
use crate::model::bundle::{ModelBundle, MotionTokenizer};
use crate::model::template::OutputKind;
use crate::model::vqvae::StreamingDecoder;
use crate::motion::human::{self, Pose};
use crate::motion::robot::{self, BodyVelocity, Pose2, VelocityLimits};

/// Frames `start_frame ..` of one sample.
#[derive(Debug, Clone, PartialEq)]
pub enum MotionChunk {
    Robot {
        start_frame: usize,
        /// Per frame, in the body frame, within the stream's limits.
        velocities: Vec<BodyVelocity>,
        /// Per frame end, in the start frame: the integral of `velocities`.
        path: Vec<Pose2>,
        /// Per frame: whether the velocity was clamped to the limits.
        clamped: Vec<bool>,
    },
    Human {
        start_frame: usize,
        joints: Vec<Pose>,
    },
}

impl MotionChunk {
    pub fn frames(&self) -> usize {
        match self {
            MotionChunk::Robot { velocities, .. } => velocities.len(),
            MotionChunk::Human { joints, .. } => joints.len(),
        }
    }
}

enum Embodiment {
    Robot {
        pose: Pose2,
        limits: Option<VelocityLimits>,
    },
    /// recover_from_ric is a running sum over frames, so the features so far are kept and the
    /// joints of new frames recovered from the whole prefix.
    Human { features: Vec<f32> },
}

/// Each windowed decode recomputes the decoder's whole receptive field (about 45 tokens for
/// T2M-GPT shapes) to release a few frames, so codes are decoded `interval` at a time.
pub struct SampleStream {
    decoder: Option<StreamingDecoder>,
    pending: Vec<u32>,
    interval: usize,
    embodiment: Embodiment,
    frames_sent: usize,
    fps: f32,
}

impl SampleStream {
    /// A stream for a motion task; None for a text task. Robot velocities are clamped to
    /// `limits` before they are integrated.
    pub fn new(
        bundle: &ModelBundle,
        kind: OutputKind,
        interval: usize,
        limits: Option<VelocityLimits>,
    ) -> Option<Self> {
        let (tokenizer, embodiment) = match kind {
            OutputKind::RobotMotion => (
                &bundle.robot,
                Embodiment::Robot {
                    pose: Pose2::default(),
                    limits,
                },
            ),
            OutputKind::HumanMotion => (
                &bundle.human,
                Embodiment::Human {
                    features: Vec::new(),
                },
            ),
            OutputKind::Text => return None,
        };
        Some(Self {
            decoder: Some(StreamingDecoder::new(tokenizer.vqvae.clone())),
            pending: Vec::new(),
            interval: interval.max(1),
            embodiment,
            frames_sent: 0,
            fps: bundle.config.motion.fps,
        })
    }

    /// Adds one motion code; returns the frames that became final, once `interval` codes wait.
    pub fn push(
        &mut self,
        bundle: &ModelBundle,
        code: u32,
    ) -> Result<Option<MotionChunk>, GenerateError> {
        self.pending.push(code);
        if self.pending.len() < self.interval {
            return Ok(None);
        }
        let Some(decoder) = self.decoder.as_mut() else {
            return Ok(None);
        };
        let frames = decoder.push(&std::mem::take(&mut self.pending))?;
        self.convert(bundle, frames)
    }

    /// The motion ended: returns the remaining frames.
    pub fn finish(&mut self, bundle: &ModelBundle) -> Result<Option<MotionChunk>, GenerateError> {
        let Some(mut decoder) = self.decoder.take() else {
            return Ok(None);
        };
        let released = decoder.push(&std::mem::take(&mut self.pending))?;
        if decoder.codes_pushed() == 0 {
            return Ok(None);
        }
        let frames = candle_core::Tensor::cat(&[released, decoder.finish()?], 0)?;
        self.convert(bundle, frames)
    }

    fn tokenizer<'b>(&self, bundle: &'b ModelBundle) -> &'b MotionTokenizer {
        match self.embodiment {
            Embodiment::Robot { .. } => &bundle.robot,
            Embodiment::Human { .. } => &bundle.human,
        }
    }

    fn convert(
        &mut self,
        bundle: &ModelBundle,
        normalised: candle_core::Tensor,
    ) -> Result<Option<MotionChunk>, GenerateError> {
        if normalised.dim(0)? == 0 {
            return Ok(None);
        }
        let raw = self.tokenizer(bundle).normalizer.denormalize(&normalised)?;
        let flat = raw.flatten_all()?.to_vec1::<f32>()?;
        let start_frame = self.frames_sent;
        let chunk = match &mut self.embodiment {
            Embodiment::Robot { pose, limits } => {
                let (velocities, clamped): (Vec<BodyVelocity>, Vec<bool>) =
                    robot::velocities_from_flat(&flat)?
                        .into_iter()
                        .map(|v| match limits {
                            Some(limits) => limits.clamp(v),
                            None => (v, false),
                        })
                        .unzip();
                let path = robot::integrate_from(pose, &velocities, self.fps)?;
                MotionChunk::Robot {
                    start_frame,
                    velocities,
                    path,
                    clamped,
                }
            }
            Embodiment::Human { features } => {
                features.extend_from_slice(&flat);
                let joints = human::recover_from_ric(features)?;
                MotionChunk::Human {
                    start_frame,
                    joints: joints[start_frame..].to_vec(),
                }
            }
        };
        self.frames_sent += chunk.frames();
        Ok(Some(chunk))
    }
}
