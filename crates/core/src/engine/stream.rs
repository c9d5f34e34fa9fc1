//! Motion frames of one sample as soon as they are final, while its codes are still being
//! generated: the VQ-VAE's windowed decode, then the embodiment's conversion. A step's windowed
//! decodes of all streams run as one VQ-VAE batch per embodiment ([`decode_due`]).

use candle_core::Tensor;

use super::generate::GenerateError;
use crate::model::bundle::{ModelBundle, MotionTokenizer};
use crate::model::template::OutputKind;
use crate::model::vqvae::{decode_windows, DecodeWindow, StreamingDecoder};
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
    /// recover_from_ric is a running sum over frames, so the joints of new frames are
    /// recovered from the whole prefix of the stream's features.
    Human,
}

/// The windowed decodes one stream needs before it can emit this step's frames.
#[derive(Debug)]
pub struct DueDecode {
    kind: OutputKind,
    windows: Vec<DecodeWindow>,
}

/// Each windowed decode recomputes the decoder's whole receptive field (about 45 tokens for
/// T2M-GPT shapes) to release a few frames, so codes are decoded `interval` at a time once the
/// first chunk, a token's worth of frames, is out.
pub struct SampleStream {
    decoder: Option<StreamingDecoder>,
    pending: Vec<u32>,
    interval: usize,
    embodiment: Embodiment,
    frames_per_token: usize,
    frames_sent: usize,
    /// The raw (denormalised) features of every frame sent, `[frames_sent, width]` row-major.
    features: Vec<f32>,
    fps: f32,
    /// The motion has ended: the decoder goes once its last windows are accepted.
    ended: bool,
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
            OutputKind::HumanMotion => (&bundle.human, Embodiment::Human),
            OutputKind::Text => return None,
        };
        Some(Self {
            decoder: Some(StreamingDecoder::new(tokenizer.vqvae.clone())),
            pending: Vec::new(),
            interval: interval.max(1),
            embodiment,
            frames_per_token: tokenizer.vqvae.frames_per_token(),
            frames_sent: 0,
            features: Vec::new(),
            fps: bundle.config.motion.fps,
            ended: false,
        })
    }

    /// Takes one step of the sample: its motion code, if it emitted one, and whether the motion
    /// ended. Returns the decodes that [`Self::release`] needs, if frames became final: once
    /// `interval` codes wait, and for everything left at the end.
    pub fn advance(
        &mut self,
        code: Option<u32>,
        ended: bool,
    ) -> Result<Option<DueDecode>, GenerateError> {
        let Some(decoder) = self.decoder.as_mut().filter(|_| !self.ended) else {
            return Ok(None);
        };
        // Until the first token's worth of frames is out (a robot client's first chunk), codes
        // are handed over as they come, so that it leaves on the step its frames become final
        // rather than up to `interval - 1` steps later (no decode runs before the first frame
        // is final: the window is empty).
        let first_chunk = decoder.frames_emitted() < self.frames_per_token;
        self.pending.extend(code);
        let mut windows = Vec::new();
        if self.pending.len() >= self.interval || ended || (first_chunk && !self.pending.is_empty())
        {
            decoder.append(&std::mem::take(&mut self.pending))?;
            // At the end, the frames that the last codes made final are released on their own
            // (the window of a stream that goes on), then the rest; the client gets one chunk.
            let due = decoder.due_window();
            let closing = ended
                .then(|| decoder.closing_window(due.as_ref()))
                .flatten();
            windows.extend(due.into_iter().chain(closing));
        }
        self.ended = ended;
        if ended && windows.is_empty() {
            self.decoder = None;
        }
        Ok((!windows.is_empty()).then(|| DueDecode {
            kind: self.kind(),
            windows,
        }))
    }

    /// Takes the decodes of `due` (from [`decode_due`]) and returns the frames that became
    /// final.
    pub fn release(
        &mut self,
        bundle: &ModelBundle,
        due: DueDecode,
        decoded: Vec<Tensor>,
    ) -> Result<Option<MotionChunk>, GenerateError> {
        let Some(decoder) = self.decoder.as_mut() else {
            return Ok(None);
        };
        let frames = due
            .windows
            .iter()
            .zip(&decoded)
            .map(|(window, decoded)| decoder.accept(window, decoded))
            .collect::<Result<Vec<_>, _>>()?;
        if self.ended {
            self.decoder = None;
        }
        let mut chunk = None;
        for frames in frames {
            let next = self.convert(bundle, frames)?;
            chunk = merge(chunk, next);
        }
        Ok(chunk)
    }

    /// The raw features `[frames, width]` of every frame sent, once the motion has ended and
    /// its last windows have gone out: what a one-shot decode of its codes gives (the windows
    /// are exact), so that the final answer need not decode the motion again. None before.
    pub fn released_features(&self, bundle: &ModelBundle) -> Option<Tensor> {
        let vqvae = &self.tokenizer(bundle).vqvae;
        let width = vqvae.config().input_dim;
        let complete =
            self.ended && self.decoder.is_none() && self.features.len() == self.frames_sent * width;
        complete
            .then(|| Tensor::from_slice(&self.features, (self.frames_sent, width), vqvae.device()))
            .and_then(Result::ok)
    }

    /// Less than a token's worth of frames has gone out and the motion goes on.
    pub fn awaits_first_chunk(&self) -> bool {
        self.frames_sent < self.frames_per_token && !self.ended
    }

    fn kind(&self) -> OutputKind {
        match self.embodiment {
            Embodiment::Robot { .. } => OutputKind::RobotMotion,
            Embodiment::Human => OutputKind::HumanMotion,
        }
    }

    fn tokenizer<'b>(&self, bundle: &'b ModelBundle) -> &'b MotionTokenizer {
        tokenizer(bundle, self.kind())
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
        self.features.extend_from_slice(&flat);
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
            Embodiment::Human => {
                let joints = human::recover_from_ric(&self.features)?;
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

fn tokenizer(bundle: &ModelBundle, kind: OutputKind) -> &MotionTokenizer {
    match kind {
        OutputKind::HumanMotion => &bundle.human,
        _ => &bundle.robot,
    }
}

/// Decodes the windows of many streams (of any requests), one VQ-VAE call per embodiment and
/// window length, and returns each stream's decodes in order. A stream's decodes are the same
/// whatever else is decoded with it.
pub fn decode_due(
    bundle: &ModelBundle,
    due: &[&DueDecode],
) -> Result<Vec<Vec<Tensor>>, GenerateError> {
    let mut decoded: Vec<Vec<Tensor>> = due
        .iter()
        .map(|d| Vec::with_capacity(d.windows.len()))
        .collect();
    for kind in [OutputKind::RobotMotion, OutputKind::HumanMotion] {
        let members: Vec<(usize, &DecodeWindow)> = due
            .iter()
            .enumerate()
            .filter(|(_, d)| d.kind == kind)
            .flat_map(|(i, d)| d.windows.iter().map(move |w| (i, w)))
            .collect();
        if members.is_empty() {
            continue;
        }
        let windows: Vec<&DecodeWindow> = members.iter().map(|(_, w)| *w).collect();
        let frames = decode_windows(&tokenizer(bundle, kind).vqvae, &windows)?;
        for ((i, _), frames) in members.iter().zip(frames) {
            decoded[*i].push(frames);
        }
    }
    Ok(decoded)
}

/// One chunk of two consecutive ones of a sample.
fn merge(first: Option<MotionChunk>, second: Option<MotionChunk>) -> Option<MotionChunk> {
    match (first, second) {
        (
            Some(MotionChunk::Robot {
                start_frame,
                mut velocities,
                mut path,
                mut clamped,
            }),
            Some(MotionChunk::Robot {
                velocities: v2,
                path: p2,
                clamped: c2,
                ..
            }),
        ) => {
            velocities.extend(v2);
            path.extend(p2);
            clamped.extend(c2);
            Some(MotionChunk::Robot {
                start_frame,
                velocities,
                path,
                clamped,
            })
        }
        (
            Some(MotionChunk::Human {
                start_frame,
                mut joints,
            }),
            Some(MotionChunk::Human { joints: j2, .. }),
        ) => {
            joints.extend(j2);
            Some(MotionChunk::Human {
                start_frame,
                joints,
            })
        }
        (a, b) => a.or(b),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bundle() -> (tempfile::TempDir, ModelBundle) {
        crate::test_support::random_tiny_bundle(5)
    }

    /// One sample's steps: a code (or the end token: None) per step; the last step ends it.
    struct Script {
        kind: OutputKind,
        steps: Vec<Option<u32>>,
    }

    fn scripts(bundle: &ModelBundle) -> Vec<Script> {
        let codes = |n: usize, nb: usize, salt: usize| -> Vec<Option<u32>> {
            (0..n).map(|i| Some(((i * 7 + salt) % nb) as u32)).collect()
        };
        let robot = bundle.robot.vqvae.config().nb_code;
        let human = bundle.human.vqvae.config().nb_code;
        let with_end = |mut steps: Vec<Option<u32>>| {
            steps.push(None);
            steps
        };
        vec![
            // Ends with the end token, on its own step.
            Script {
                kind: OutputKind::RobotMotion,
                steps: with_end(codes(37, robot, 1)),
            },
            // Ends at the length limit: its last code and its end in one step.
            Script {
                kind: OutputKind::RobotMotion,
                steps: codes(30, robot, 3),
            },
            Script {
                kind: OutputKind::RobotMotion,
                steps: with_end(codes(9, robot, 5)),
            },
            Script {
                kind: OutputKind::HumanMotion,
                steps: with_end(codes(26, human, 2)),
            },
            Script {
                kind: OutputKind::HumanMotion,
                steps: codes(33, human, 4),
            },
        ]
    }

    /// Runs the scripts side by side, decoding each step's windows together or per stream.
    fn run(bundle: &ModelBundle, together: bool) -> Vec<Vec<MotionChunk>> {
        let scripts = scripts(bundle);
        let mut streams: Vec<SampleStream> = scripts
            .iter()
            .map(|s| SampleStream::new(bundle, s.kind, 4, None).unwrap())
            .collect();
        let mut chunks = vec![Vec::new(); scripts.len()];
        let longest = scripts.iter().map(|s| s.steps.len()).max().unwrap();
        for step in 0..longest {
            let mut due = Vec::new();
            for (i, script) in scripts.iter().enumerate() {
                let Some(&code) = script.steps.get(step) else {
                    continue;
                };
                let ended = step + 1 == script.steps.len();
                if let Some(d) = streams[i].advance(code, ended).unwrap() {
                    due.push((i, d));
                }
            }
            let decoded: Vec<Vec<Tensor>> = if together {
                let all: Vec<&DueDecode> = due.iter().map(|(_, d)| d).collect();
                decode_due(bundle, &all).unwrap()
            } else {
                due.iter()
                    .map(|(_, d)| decode_due(bundle, &[d]).unwrap().remove(0))
                    .collect()
            };
            for ((i, d), frames) in due.into_iter().zip(decoded) {
                chunks[i].extend(streams[i].release(bundle, d, frames).unwrap());
            }
        }
        chunks
    }

    #[test]
    fn streams_decoded_together_emit_what_they_emit_alone() {
        let (_dir, bundle) = bundle();
        let together = run(&bundle, true);
        let alone = run(&bundle, false);
        // Exact equality: a stream's motion must not depend on what else shares the batch.
        assert_eq!(together, alone);
        let fpt = bundle.robot.vqvae.frames_per_token();
        for (script, chunks) in scripts(&bundle).iter().zip(&together) {
            let codes = script.steps.iter().flatten().count();
            let frames: usize = chunks.iter().map(MotionChunk::frames).sum();
            assert_eq!(frames, codes * fpt);
            // Chunks follow one another without gaps.
            let mut next = 0;
            for chunk in chunks {
                let start = match chunk {
                    MotionChunk::Robot { start_frame, .. }
                    | MotionChunk::Human { start_frame, .. } => *start_frame,
                };
                assert_eq!(start, next);
                next += chunk.frames();
            }
        }
    }

    #[test]
    fn the_first_tokens_frames_leave_on_the_step_they_become_final() {
        let (_dir, bundle) = bundle();
        let reach = bundle.robot.vqvae.reach();
        let fpt = bundle.robot.vqvae.frames_per_token();
        let first_frame = (1..64).find(|&n| reach.frames_final_after(n) > 0).unwrap();
        let needed = (1..64)
            .find(|&n| reach.frames_final_after(n) >= fpt)
            .unwrap();
        let interval = 4;
        assert!(
            needed > first_frame && (needed - first_frame) % interval != 0,
            "pick an interval that shows the difference (first frame after {first_frame} codes, \
             a token's worth after {needed})"
        );
        let mut stream =
            SampleStream::new(&bundle, OutputKind::RobotMotion, interval, None).unwrap();
        let (mut sent, mut whole_token_at) = (0, None);
        for step in 1..=40 {
            assert_eq!(stream.awaits_first_chunk(), sent < fpt);
            if let Some(due) = stream.advance(Some((step % 7) as u32), false).unwrap() {
                let decoded = decode_due(&bundle, &[&due]).unwrap().remove(0);
                if let Some(chunk) = stream.release(&bundle, due, decoded).unwrap() {
                    sent += chunk.frames();
                    if sent >= fpt && whole_token_at.is_none() {
                        whole_token_at = Some(step);
                    }
                }
            }
        }
        assert_eq!(whole_token_at, Some(needed));
    }

    #[test]
    fn a_streamed_robot_motion_matches_its_one_shot_decode() {
        let (_dir, bundle) = bundle();
        let script = &scripts(&bundle)[1];
        let chunks = &run(&bundle, true)[1];
        let codes: Vec<u32> = script.steps.iter().flatten().copied().collect();
        let one_shot = bundle.robot.decode_batch(&[&codes]).unwrap().remove(0);
        let flat = one_shot.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let expected = robot::velocities_from_flat(&flat).unwrap();
        let streamed: Vec<BodyVelocity> = chunks
            .iter()
            .flat_map(|c| match c {
                MotionChunk::Robot { velocities, .. } => velocities.clone(),
                MotionChunk::Human { .. } => panic!("a robot stream sent human frames"),
            })
            .collect();
        assert_eq!(streamed.len(), expected.len());
        for (a, b) in streamed.iter().zip(&expected) {
            let close = [
                (a.forward, b.forward),
                (a.left, b.left),
                (a.yaw_rate, b.yaw_rate),
            ]
            .iter()
            .all(|(x, y)| (x - y).abs() < 1e-4);
            assert!(close, "{a:?} vs {b:?}");
        }
    }
}
