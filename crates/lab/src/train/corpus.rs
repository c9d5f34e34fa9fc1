//! The stage-2 corpus: the compact text BPE and the instruction-formatted token sequences of
//! the six tasks, built from a dataset written by [`crate::data::build_dataset`] and the two
//! trained VQ-VAEs.
//!
//! Sequence = `Template::prompt` (prefix + input, `<eop>`, task start) + answer + task end:
//! - robot: each caption of a robot sample -> `<trott>`/`<gallop>` (the program's gait) + codes
//! - caption-robot: the robot codes -> each caption
//! - goal: the goal cell of a goal sample -> the codes of its trajectory or stretch (no gait
//!   token)
//! - human: each caption of a human sample -> codes; caption-human: codes -> each caption
//! - answer: the question of a question sample -> the codes of its answer motion

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};
use tokenizers::decoders::byte_level::ByteLevel as ByteLevelDecoder;
use tokenizers::models::bpe::{BpeTrainerBuilder, BPE};
use tokenizers::models::TrainerWrapper;
use tokenizers::pre_tokenizers::byte_level::ByteLevel;
use tokenizers::{AddedToken, Tokenizer};

use super::distractors::Distractors;
use crate::data::{load_samples, GoalSample, HumanSample, QuestionSample, RobotSample, Split};
use motionglot_core::model::bundle::{MotionTokenizer, MEAN_KEY, STD_KEY};
use motionglot_core::model::template::{Gait, Task, TaskInput, TaskPrefixes, Template};
use motionglot_core::model::tokenizer::{TextCodec, END_OF_TEXT};
use motionglot_core::model::vqvae::{Normalizer, VqVae, VqVaeConfig};
use motionglot_core::motion::robot::velocities_to_flat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// One training sequence: `ids[..prompt_len]` is the prompt, the rest the answer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sequence {
    pub task: Task,
    pub ids: Vec<u32>,
    pub prompt_len: usize,
}

/// Every text of the train split that the model reads or writes, plus the task prefixes:
/// the corpus of the compact BPE.
pub fn corpus_texts(data: &Path, prefixes: &TaskPrefixes) -> anyhow::Result<Vec<String>> {
    let mut texts: Vec<String> = motionglot_core::model::template::Task::ALL
        .iter()
        .map(|&t| prefixes.get(t).to_string())
        .collect();
    let robot: Vec<RobotSample> = load_samples(data, Split::Train)?;
    texts.extend(
        robot
            .iter()
            .flat_map(|s| s.captions.iter().map(|c| c.text.clone())),
    );
    let human: Vec<HumanSample> = load_samples(data, Split::Train)?;
    texts.extend(
        human
            .iter()
            .flat_map(|s| s.captions.iter().map(|c| c.text.clone())),
    );
    let questions: Vec<QuestionSample> = load_samples(data, Split::Train)?;
    texts.extend(questions.iter().map(|s| s.question.clone()));
    Ok(texts)
}

/// Trains a byte-level BPE of about `vocab_size` ids (256 byte tokens + merges; fewer when
/// the corpus runs out of pairs seen twice) and appends `<|endoftext|>` after it.
pub fn train_bpe(texts: &[String], vocab_size: usize) -> anyhow::Result<Tokenizer> {
    if vocab_size < 256 {
        anyhow::bail!("the text vocabulary needs at least 256 ids (the bytes), got {vocab_size}");
    }
    let trainer = BpeTrainerBuilder::new()
        .vocab_size(vocab_size)
        .min_frequency(2)
        .show_progress(false)
        .initial_alphabet(ByteLevel::alphabet().into_iter().collect())
        .build();
    let mut trainer = TrainerWrapper::BpeTrainer(trainer);
    let mut tokenizer = Tokenizer::new(BPE::default());
    tokenizer.with_pre_tokenizer(Some(ByteLevel::new(false, true, true)));
    tokenizer.with_decoder(Some(ByteLevelDecoder::default()));
    tokenizer
        .train(&mut trainer, texts.iter())
        .map_err(|e| anyhow::anyhow!("training the BPE: {e}"))?;
    tokenizer
        .add_special_tokens([AddedToken::from(END_OF_TEXT, true)])
        .map_err(|e| anyhow::anyhow!("adding {END_OF_TEXT}: {e}"))?;
    let eot = tokenizer.token_to_id(END_OF_TEXT);
    let text_count = tokenizer.get_vocab_size(false) as u32;
    if eot != Some(text_count) {
        anyhow::bail!("{END_OF_TEXT} landed on id {eot:?}, expected {text_count}");
    }
    Ok(tokenizer)
}

/// Number of BPE ids (without `<|endoftext|>`).
pub fn text_count(tokenizer: &Tokenizer) -> u32 {
    tokenizer.get_vocab_size(false) as u32
}

/// A motion tokenizer from bundle-format VQ-VAE tensors (weights + normalisation).
pub fn motion_tokenizer(
    config: &VqVaeConfig,
    tensors: &HashMap<String, Tensor>,
) -> anyhow::Result<MotionTokenizer> {
    let stat = |key: &str| {
        tensors
            .get(key)
            .cloned()
            .with_context(|| format!("the VQ-VAE tensors lack {key}"))
    };
    let normalizer = Normalizer::new(stat(MEAN_KEY)?, stat(STD_KEY)?, config.input_dim)?;
    let vb = VarBuilder::from_tensors(tensors.clone(), candle_core::DType::F32, &Device::Cpu);
    let vqvae = std::sync::Arc::new(VqVae::load(vb, config)?);
    Ok(MotionTokenizer { vqvae, normalizer })
}

fn codes_of(tok: &MotionTokenizer, flat: &[f32], dim: usize) -> anyhow::Result<Vec<u32>> {
    let frames = flat.len() / dim;
    let t = Tensor::from_slice(flat, (frames, dim), &Device::Cpu)?;
    Ok(tok.encode(&t)?)
}

/// What [`task_sequences`] left out.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct CorpusStats {
    pub per_task: std::collections::BTreeMap<String, usize>,
    /// Sequences longer than the context window (dropped).
    pub too_long: usize,
    /// Motions too short to give one code (dropped).
    pub too_short: usize,
    /// Extra text-to-motion sequences whose prompt has distractor words inserted.
    pub distracted: usize,
}

/// The sequences of all six tasks for one split; with `distractors`, also a distracted copy
/// of some text-to-robot and text-to-human prompts (the same answer), drawn from `seed`.
#[allow(clippy::too_many_arguments)]
pub fn task_sequences(
    data: &Path,
    split: Split,
    template: &Template,
    codec: &TextCodec,
    human: &MotionTokenizer,
    robot: &MotionTokenizer,
    max_len: usize,
    distractors: Option<(&Distractors, u64)>,
) -> anyhow::Result<(Vec<Sequence>, CorpusStats)> {
    let mut rng = ChaCha8Rng::seed_from_u64(distractors.map_or(0, |(_, seed)| seed));
    let mut distracted = |text: &str| distractors.and_then(|(d, _)| d.distract(text, &mut rng));
    let mut out = Vec::new();
    let mut stats = CorpusStats::default();
    // Whether the sequence fits the context window (and was kept).
    let mut push = |task: Task, prompt: Vec<u32>, answer: Vec<u32>, stats: &mut CorpusStats| {
        let prompt_len = prompt.len();
        let mut ids = prompt;
        ids.extend(answer);
        ids.push(template.end_token(task));
        if ids.len() > max_len {
            stats.too_long += 1;
            return false;
        }
        *stats.per_task.entry(task.name().to_string()).or_default() += 1;
        out.push(Sequence {
            task,
            ids,
            prompt_len,
        });
        true
    };
    let layout = &template.layout;
    let robot_ids = |codes: &[u32]| -> Vec<u32> {
        codes
            .iter()
            .map(|&c| layout.robot_motion.start + c)
            .collect()
    };
    let human_ids = |codes: &[u32]| -> Vec<u32> {
        codes
            .iter()
            .map(|&c| layout.human_motion.start + c)
            .collect()
    };

    let robots: Vec<RobotSample> = load_samples(data, split)?;
    let mut robot_codes: HashMap<String, (usize, Vec<u32>)> = HashMap::new();
    for s in &robots {
        let codes = if s.frames >= 4 {
            codes_of(robot, &velocities_to_flat(&s.velocities), 3)?
        } else {
            Vec::new()
        };
        if codes.is_empty() {
            stats.too_short += 1;
            continue;
        }
        let gait = match s.program.gait {
            crate::data::Gait::Trot => Gait::Trot,
            crate::data::Gait::Gallop => Gait::Gallop,
        };
        for caption in &s.captions {
            let prompt = template.prompt(
                codec,
                Task::Robot,
                &TaskInput::Text(caption.text.clone()),
                None,
            )?;
            let mut answer = vec![template.gait_token(gait)];
            answer.extend(robot_ids(&codes));
            if let Some(text) = distracted(&caption.text) {
                let prompt = template.prompt(codec, Task::Robot, &TaskInput::Text(text), None)?;
                if push(Task::Robot, prompt, answer.clone(), &mut stats) {
                    stats.distracted += 1;
                }
            }
            push(Task::Robot, prompt, answer, &mut stats);
            let prompt = template.prompt(
                codec,
                Task::CaptionRobot,
                &TaskInput::RobotCodes(codes.clone()),
                None,
            )?;
            push(
                Task::CaptionRobot,
                prompt,
                codec.encode(&caption.text)?,
                &mut stats,
            );
        }
        robot_codes.insert(s.id.clone(), (s.frames, codes));
    }
    let goals: Vec<GoalSample> = load_samples(data, split)?;
    for g in &goals {
        let whole = robot_codes
            .get(&g.robot_id)
            .filter(|(frames, _)| g.start_frame == 0 && g.frames == *frames);
        let codes = match whole {
            Some((_, c)) => c.clone(),
            None if g.frames >= 4 => codes_of(robot, &velocities_to_flat(&g.velocities), 3)?,
            None => Vec::new(),
        };
        if codes.is_empty() {
            stats.too_short += 1;
            continue;
        }
        let prompt = template.prompt(codec, Task::Goal, &TaskInput::GoalCell(g.cell), None)?;
        push(Task::Goal, prompt, robot_ids(&codes), &mut stats);
    }
    let humans: Vec<HumanSample> = load_samples(data, split)?;
    for s in &humans {
        let codes = if s.frames >= 4 {
            codes_of(human, &s.features, 263)?
        } else {
            Vec::new()
        };
        if codes.is_empty() {
            stats.too_short += 1;
            continue;
        }
        for caption in &s.captions {
            let prompt = template.prompt(
                codec,
                Task::Human,
                &TaskInput::Text(caption.text.clone()),
                None,
            )?;
            if let Some(text) = distracted(&caption.text) {
                let prompt = template.prompt(codec, Task::Human, &TaskInput::Text(text), None)?;
                if push(Task::Human, prompt, human_ids(&codes), &mut stats) {
                    stats.distracted += 1;
                }
            }
            push(Task::Human, prompt, human_ids(&codes), &mut stats);
            let prompt = template.prompt(
                codec,
                Task::CaptionHuman,
                &TaskInput::HumanCodes(codes.clone()),
                None,
            )?;
            push(
                Task::CaptionHuman,
                prompt,
                codec.encode(&caption.text)?,
                &mut stats,
            );
        }
    }
    let questions: Vec<QuestionSample> = load_samples(data, split)?;
    for q in &questions {
        let codes = if q.frames >= 4 {
            codes_of(human, &q.features, 263)?
        } else {
            Vec::new()
        };
        if codes.is_empty() {
            stats.too_short += 1;
            continue;
        }
        let prompt = template.prompt(
            codec,
            Task::Answer,
            &TaskInput::Text(q.question.clone()),
            None,
        )?;
        push(Task::Answer, prompt, human_ids(&codes), &mut stats);
    }
    Ok((out, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use motionglot_core::model::tokenizer::extend_with_motion_tokens;
    use motionglot_core::model::vocabulary::VocabLayout;

    #[test]
    fn compact_bpe_round_trips_and_extends_with_the_published_structure() {
        let texts: Vec<String> = (0..50)
            .map(|i| format!("walk forward {i} meters, then turn left slowly"))
            .collect();
        let bpe = train_bpe(&texts, 300).unwrap();
        let n = text_count(&bpe);
        assert!(n > 256 && n <= 300, "{n}");
        let layout = VocabLayout::after_text(n, 16, 8, 784);
        let tok = extend_with_motion_tokens(bpe, &layout).unwrap();
        let codec = TextCodec::new(tok).unwrap();
        let ids = codec.encode("walk forward 3 meters").unwrap();
        assert!(ids.iter().all(|&id| id < n));
        assert_eq!(codec.decode(&ids).unwrap(), "walk forward 3 meters");
        assert_eq!(codec.token_to_id("<eop>"), Some(layout.control.eop.id));
        assert!(train_bpe(&texts, 10).is_err());
    }

    /// With distractors (here every prompt), each text-to-robot and text-to-human prompt
    /// comes twice, with one or two table words inserted and as written, with the same answer;
    /// the captioning tasks are untouched.
    #[test]
    fn distracted_copies_repeat_the_answer_of_their_prompt() {
        use crate::data::{build_dataset, DatasetOptions, DatasetSize};
        use motionglot_core::model::presets::{random_bundle, Preset};
        let dir = tempfile::tempdir().unwrap();
        let options = DatasetOptions {
            seed: 3,
            size: DatasetSize::Tiny,
        };
        build_dataset(&options, dir.path(), false).unwrap();
        let bundle_dir = dir.path().join("bundle");
        random_bundle(Preset::Tiny, 1)
            .unwrap()
            .write(&bundle_dir)
            .unwrap();
        let bundle =
            motionglot_core::model::bundle::ModelBundle::load(&bundle_dir, &Device::Cpu).unwrap();
        let texts = corpus_texts(dir.path(), &bundle.config.prefixes).unwrap();
        let distractors = Distractors::excluding_words_of(&texts, 1.0);
        let (seqs, stats) = task_sequences(
            dir.path(),
            Split::Train,
            &bundle.template,
            &bundle.text,
            &bundle.human,
            &bundle.robot,
            10_000,
            Some((&distractors, 7)),
        )
        .unwrap();
        let count = |task: Task| seqs.iter().filter(|s| s.task == task).count();
        let captions = count(Task::CaptionRobot) + count(Task::CaptionHuman);
        assert!(count(Task::CaptionRobot) > 0 && count(Task::CaptionHuman) > 0);
        assert_eq!(count(Task::Robot), 2 * count(Task::CaptionRobot));
        assert_eq!(count(Task::Human), 2 * count(Task::CaptionHuman));
        assert_eq!(stats.distracted, captions);
        // Each copy comes right before its original (captions and their captioning sequences
        // alternate otherwise): same task and answer, a longer prompt.
        let mut copies = 0;
        for pair in seqs.windows(2) {
            let (copy, original) = (&pair[0], &pair[1]);
            if copy.task != original.task || !matches!(copy.task, Task::Robot | Task::Human) {
                continue;
            }
            assert_eq!(
                copy.ids[copy.prompt_len..],
                original.ids[original.prompt_len..]
            );
            assert!(copy.prompt_len > original.prompt_len);
            copies += 1;
        }
        assert_eq!(copies, captions);
    }
}
