//! Human and robot captioning: the real motion of each prompt, encoded by the bundle's VQ-VAE
//! and captioned greedily, scored with corpus BLEU@1/@4 and mean ROUGE-L against its captions.

use motionglot_core::engine::request::MotionInput;
use motionglot_core::engine::sampling::SamplingParams;
use motionglot_core::model::template::Task;

use super::scaled;
use crate::eval::data::spread_indices;
use crate::eval::metrics::{self, corpus_bleu, corpus_rouge_l, tokenize};
use crate::eval::report::CaptionReport;
use crate::eval::runner::{Job, Prompt, Sample};
use crate::eval::{phase_seed, Context, EvalData, Phase};

/// A motion to caption and its reference captions.
type CaptionItem = (MotionInput, Vec<String>);

/// The real motion and captions of each text-to-human sample, at most `limit`.
pub(in crate::eval) fn human_caption_items(
    data: &EvalData,
    limit: Option<usize>,
) -> Vec<CaptionItem> {
    spread_indices(data.human.len(), limit)
        .into_iter()
        .map(|i| {
            let s = &data.human[i];
            (
                MotionInput::HumanFeatures(s.features.clone()),
                s.captions.iter().map(|c| c.text.clone()).collect(),
            )
        })
        .collect()
}

/// The real motion and captions of each text-to-robot sample, at most `limit`.
pub(in crate::eval) fn robot_caption_items(
    data: &EvalData,
    limit: Option<usize>,
) -> Vec<CaptionItem> {
    spread_indices(data.robot.len(), limit)
        .into_iter()
        .map(|i| {
            let s = &data.robot[i];
            (
                MotionInput::RobotVelocities(s.velocities.clone()),
                s.captions.iter().map(|c| c.text.clone()).collect(),
            )
        })
        .collect()
}

pub(in crate::eval) fn caption_task(
    cx: &Context,
    task: Task,
    items: Vec<CaptionItem>,
) -> CaptionReport {
    let phase = if task == Task::CaptionHuman {
        Phase::CaptionHuman
    } else {
        Phase::CaptionRobot
    };
    cx.note(&format!("{task}: {} motions", items.len()));
    let mut jobs = Vec::new();
    let mut owners = Vec::new();
    let mut references = Vec::with_capacity(items.len());
    for (i, (motion, captions)) in items.into_iter().enumerate() {
        references.push(captions.iter().map(|c| tokenize(c)).collect::<Vec<_>>());
        jobs.push(Job {
            task,
            input: Prompt::Motion(motion),
            samples: 1,
            seed: phase_seed(cx.options.seed, phase, i),
            sampling: SamplingParams::greedy(),
            best_of: 1,
        });
        owners.push(i);
    }
    let mut texts = vec![None; references.len()];
    for (owner, mut out) in owners.into_iter().zip(cx.run(&jobs, task.name())) {
        if let Some(Ok(Sample::Caption(c))) = out.pop() {
            texts[owner] = Some(c.text);
        }
    }
    let failed = texts.iter().filter(|t| t.is_none()).count();
    let candidates: Vec<Vec<String>> = texts
        .iter()
        .map(|t| t.as_deref().map(tokenize).unwrap_or_default())
        .collect();
    let bleu = corpus_bleu(&candidates, &references);
    let lengths: Vec<f64> = candidates
        .iter()
        .zip(&texts)
        .filter(|(_, t)| t.is_some())
        .map(|(c, _)| c.len() as f64)
        .collect();
    // References among themselves: the first against the rest.
    let (ref_candidates, ref_rest): (Vec<Vec<String>>, Vec<Vec<Vec<String>>>) = references
        .iter()
        .filter(|r| r.len() >= 2)
        .map(|r| (r[0].clone(), r[1..].to_vec()))
        .unzip();
    let ref_bleu = corpus_bleu(&ref_candidates, &ref_rest);
    CaptionReport {
        samples: references.len(),
        failed,
        bleu1: scaled(bleu.map(|b| b.at(1))),
        bleu4: scaled(bleu.map(|b| b.at(4))),
        rouge_l: scaled(corpus_rouge_l(&candidates, &references)),
        mean_words: metrics::mean(&lengths),
        reference_bleu1: scaled(ref_bleu.map(|b| b.at(1))),
        reference_bleu4: scaled(ref_bleu.map(|b| b.at(4))),
        reference_rouge_l: scaled(corpus_rouge_l(&ref_candidates, &ref_rest)),
    }
}
