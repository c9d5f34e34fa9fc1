//! Text to human and Q&A: the action classifier (trained on the train split) scores whether
//! each generated motion performs the prompt's action(s); FID, Diversity and MMod on its
//! penultimate features.

use motionglot_core::model::template::Task;
use motionglot_core::motion::human::{recover_from_ric, Pose};

use super::{mmod_prompt_count, percent, uses_held_out_phrasing};
use crate::data::ActionKind;
use crate::eval::classifier::{
    class_index, joint_features, set_match, ActionClassifier, ClassifierConfig, Example,
};
use crate::eval::data::spread_indices;
use crate::eval::metrics::{fid, mmod};
use crate::eval::report::{AccuracyGroup, ActionAccuracy, HumanPromptResult, HumanReport};
use crate::eval::runner::{Job, Outcome, Prompt, Sample};
use crate::eval::{phase_seed, Context, EvalData, EvalError, Phase};

pub(in crate::eval) struct HumanPrompt<'a> {
    id: &'a str,
    text: String,
    /// What makes the sample novel (`template:<id>`, `composition:<first>><second>`).
    held_out: &'a [String],
    /// The text uses a test-only phrasing (a synonym never seen in training).
    novel_phrasing: bool,
    /// A question about a situation no training question describes (Q&A only).
    novel_situation: bool,
    labels: Vec<usize>,
    /// The real motion's HumanML3D features.
    features: &'a [f32],
}

/// One prompt per text-to-human sample (its first caption), at most `limit`, spread over the set.
pub(in crate::eval) fn text_to_human_prompts(
    data: &EvalData,
    limit: Option<usize>,
) -> Vec<HumanPrompt<'_>> {
    let held_out = crate::data::human_text::held_out_templates();
    spread_indices(data.human.len(), limit)
        .into_iter()
        .map(|i| {
            let s = &data.human[i];
            let caption = s.captions.first();
            HumanPrompt {
                id: &s.id,
                text: caption.map(|c| c.text.clone()).unwrap_or_default(),
                held_out: &s.held_out,
                novel_phrasing: caption
                    .is_some_and(|c| uses_held_out_phrasing(&c.templates, &held_out)),
                novel_situation: false,
                labels: s.actions.iter().map(|a| class_index(a.kind())).collect(),
                features: &s.features,
            }
        })
        .collect()
}

/// One prompt per question sample, at most `limit`, spread over the set.
pub(in crate::eval) fn question_prompts(
    data: &EvalData,
    limit: Option<usize>,
) -> Vec<HumanPrompt<'_>> {
    let held_out = crate::data::questions::held_out_templates();
    spread_indices(data.questions.len(), limit)
        .into_iter()
        .map(|i| {
            let s = &data.questions[i];
            HumanPrompt {
                id: &s.id,
                text: s.question.clone(),
                held_out: &s.held_out,
                novel_phrasing: uses_held_out_phrasing(&s.templates, &held_out),
                novel_situation: s
                    .held_out
                    .iter()
                    .any(|id| id.starts_with("template:situation.")),
                labels: vec![class_index(s.action.kind())],
                features: &s.features,
            }
        })
        .collect()
}

fn human_joint_features(features: &[f32], fps: f32) -> Option<Vec<f32>> {
    let joints = recover_from_ric(features).ok()?;
    (!joints.is_empty()).then(|| joint_features(&joints, fps))
}

pub(in crate::eval) fn train_classifier(
    data: &EvalData,
    config: &ClassifierConfig,
) -> Result<ActionClassifier, EvalError> {
    let fps = motionglot_core::motion::human::FPS;
    let mut examples = Vec::new();
    for s in &data.train_human {
        if let Some(features) = human_joint_features(&s.features, fps) {
            let labels = s.actions.iter().map(|a| class_index(a.kind())).collect();
            examples.push(Example { features, labels });
        }
    }
    for s in &data.train_questions {
        if let Some(features) = human_joint_features(&s.features, fps) {
            let labels = vec![class_index(s.action.kind())];
            examples.push(Example { features, labels });
        }
    }
    if examples.is_empty() {
        return Err(EvalError::Invalid(
            "no train-split human motions to train the action classifier on (see --data and \
             --classifier-samples)"
                .into(),
        ));
    }
    Ok(ActionClassifier::train(&examples, config)?)
}

fn joints_of(outcome: &Outcome) -> Option<&[Pose]> {
    match outcome {
        Ok(Sample::Human(s)) => Some(&s.joints),
        _ => None,
    }
}

/// Motions of some prompts, classified: which prompts' motions perform their action(s), and
/// every motion's classifier features.
struct Judged {
    judged: usize,
    correct: Vec<usize>,
    /// Per judged motion: its prompt and the class the classifier scores highest.
    top_class: Vec<(usize, usize)>,
    embeddings: Vec<Vec<f64>>,
}

impl Judged {
    /// Among the motions of prompts naming `class` that were judged wrong, the class they are
    /// most often read as instead (one the prompt does not name).
    fn mostly_read_as(&self, class: usize, prompts: &[HumanPrompt]) -> Option<&'static str> {
        let mut counts = [0usize; ActionKind::ALL.len()];
        for &(i, top) in &self.top_class {
            let labels = &prompts[i].labels;
            if labels.contains(&class) && !labels.contains(&top) && !self.correct.contains(&i) {
                counts[top] += 1;
            }
        }
        let (best, &count) = counts
            .iter()
            .enumerate()
            .max_by_key(|&(c, n)| (n, -(c as i64)))?;
        (count > 0).then(|| ActionKind::ALL[best].label())
    }
}

/// Classifies `motions` (prompt index, joint features) against their prompts' labels.
fn judge(
    classifier: &ActionClassifier,
    motions: &[(usize, Vec<f32>)],
    prompts: &[HumanPrompt],
) -> Result<Judged, EvalError> {
    let classified = classifier.classify(motions.iter().map(|(_, f)| f.as_slice()))?;
    let correct = motions
        .iter()
        .zip(&classified)
        .filter(|((i, _), c)| set_match(&c.scores, &prompts[*i].labels))
        .map(|((i, _), _)| *i)
        .collect();
    let top_class = motions
        .iter()
        .zip(&classified)
        .map(|((i, _), c)| {
            let top = (0..c.scores.len())
                .max_by(|&a, &b| c.scores[a].total_cmp(&c.scores[b]).then(b.cmp(&a)))
                .unwrap_or(0);
            (*i, top)
        })
        .collect();
    Ok(Judged {
        judged: motions.len(),
        correct,
        top_class,
        embeddings: classified.into_iter().map(|c| c.embedding).collect(),
    })
}

/// Accuracy per action class over the prompts that carry it (a motion that failed counts as
/// missed, as in the task's accuracy).
fn by_action(
    prompts: &[HumanPrompt],
    generated: &Judged,
    real: &Judged,
    round_trip: &Judged,
) -> Vec<ActionAccuracy> {
    ActionKind::ALL
        .iter()
        .map(|&kind| {
            let class = class_index(kind);
            let with: Vec<usize> = (0..prompts.len())
                .filter(|&i| prompts[i].labels.contains(&class))
                .collect();
            let rate = |correct: &[usize]| {
                let hits = with.iter().filter(|i| correct.contains(i)).count();
                percent(hits, with.len())
            };
            ActionAccuracy {
                action: kind.label().to_owned(),
                prompts: with.len(),
                accuracy: rate(&generated.correct),
                real_accuracy: rate(&real.correct),
                round_trip_accuracy: rate(&round_trip.correct),
                generated_read_as: generated.mostly_read_as(class, prompts).map(str::to_owned),
                round_trip_read_as: round_trip.mostly_read_as(class, prompts).map(str::to_owned),
            }
        })
        .collect()
}

pub(in crate::eval) fn human_task(
    cx: &Context,
    classifier: &ActionClassifier,
    prompts: &[HumanPrompt],
    task: Task,
) -> Result<HumanReport, EvalError> {
    let (phase, mmod_phase, label) = if task == Task::Answer {
        (Phase::Answer, Phase::AnswerMmod, "Q&A")
    } else {
        (Phase::Human, Phase::HumanMmod, "text to human")
    };
    cx.note(&format!("{label}: {} prompts", prompts.len()));
    let job = |i: usize, p: &HumanPrompt, samples: usize, phase: Phase| Job {
        task,
        input: Prompt::Text(p.text.clone()),
        samples,
        seed: phase_seed(cx.options.seed, phase, i),
        sampling: cx.options.sampling,
        best_of: if task == Task::Human {
            cx.options.best_of
        } else {
            1
        },
    };
    let jobs: Vec<Job> = prompts
        .iter()
        .enumerate()
        .map(|(i, p)| job(i, p, 1, phase))
        .collect();
    let outcomes: Vec<Outcome> = cx
        .run(&jobs, label)
        .into_iter()
        .map(|mut o| o.pop().unwrap_or_else(|| Err("no sample".into())))
        .collect();
    let fps = cx.fps;
    let generated: Vec<(usize, Vec<f32>)> = outcomes
        .iter()
        .enumerate()
        .filter_map(|(i, o)| joints_of(o).map(|j| (i, joint_features(j, fps))))
        .collect();
    let failed = prompts.len() - generated.len();
    let generated = judge(classifier, &generated, prompts)?;
    let correct = &generated.correct;
    let hits = correct.len();
    let group = |belongs: &dyn Fn(&HumanPrompt) -> bool| {
        let prompts_in = prompts.iter().filter(|p| belongs(p)).count();
        let hits_in = correct.iter().filter(|&&i| belongs(&prompts[i])).count();
        AccuracyGroup {
            prompts: prompts_in,
            accuracy: percent(hits_in, prompts_in),
        }
    };
    let fps_real = motionglot_core::motion::human::FPS;
    let real: Vec<(usize, Vec<f32>)> = prompts
        .iter()
        .enumerate()
        .filter_map(|(i, p)| human_joint_features(p.features, fps_real).map(|f| (i, f)))
        .collect();
    let real = judge(classifier, &real, prompts)?;
    let round_trip: Vec<(usize, Vec<f32>)> = prompts
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let decoded = super::human_vq::through_tokenizer(cx, p.features)?;
            human_joint_features(&decoded, fps_real).map(|f| (i, f))
        })
        .collect();
    let round_trip = judge(classifier, &round_trip, prompts)?;
    let salt = if task == Task::Answer { 7 } else { 5 };
    let mmod_prompts = mmod_prompt_count(cx, prompts.len());
    cx.note(&format!(
        "{label} MMod: {mmod_prompts} prompts x {}",
        cx.options.mmod_samples
    ));
    let mmod_jobs: Vec<Job> = prompts[..mmod_prompts]
        .iter()
        .enumerate()
        .map(|(i, p)| job(i, p, cx.options.mmod_samples, mmod_phase))
        .collect();
    let mut groups = Vec::with_capacity(mmod_prompts);
    for outs in cx.run(&mmod_jobs, &format!("{label} MMod")) {
        let features: Vec<Vec<f32>> = outs
            .iter()
            .filter_map(joints_of)
            .map(|j| joint_features(j, fps))
            .collect();
        let classified = classifier.classify(features.iter().map(Vec::as_slice))?;
        groups.push(classified.into_iter().map(|c| c.embedding).collect());
    }
    Ok(HumanReport {
        prompts: prompts.len(),
        samples: prompts.len(),
        failed,
        accuracy: percent(hits, prompts.len()),
        seen_phrasing: group(&|p| !p.novel_phrasing),
        novel_phrasing: group(&|p| p.novel_phrasing),
        seen_situation: group(&|p| !p.novel_situation),
        novel_situation: group(&|p| p.novel_situation),
        by_action: by_action(prompts, &generated, &real, &round_trip),
        real_accuracy: percent(real.correct.len(), real.judged),
        round_trip_accuracy: percent(round_trip.correct.len(), round_trip.judged),
        round_trip_diversity: cx.diversity(&round_trip.embeddings, salt + 2),
        round_trip_fid: fid(&round_trip.embeddings, &real.embeddings),
        fid: fid(&generated.embeddings, &real.embeddings),
        diversity: cx.diversity(&generated.embeddings, salt),
        real_diversity: cx.diversity(&real.embeddings, salt + 1),
        mmod: mmod(&groups),
        mmod_prompts,
        mmod_samples: cx.options.mmod_samples,
        per_prompt: per_prompt_results(cx, prompts, &outcomes, &generated, &real, &round_trip),
    })
}

fn per_prompt_results(
    cx: &Context,
    prompts: &[HumanPrompt],
    outcomes: &[Outcome],
    generated: &Judged,
    real: &Judged,
    round_trip: &Judged,
) -> Vec<HumanPromptResult> {
    let top_of: std::collections::HashMap<usize, usize> =
        generated.top_class.iter().copied().collect();
    prompts
        .iter()
        .zip(outcomes)
        .enumerate()
        .map(|(i, (p, outcome))| HumanPromptResult {
            id: p.id.to_owned(),
            read_as: cx.bundle.synonyms.rewrite(&p.text).text,
            text: p.text.clone(),
            held_out: p.held_out.to_vec(),
            actions: p
                .labels
                .iter()
                .map(|&c| ActionKind::ALL[c].label().to_owned())
                .collect(),
            generated_top_class: top_of
                .get(&i)
                .map(|&c| ActionKind::ALL[c].label().to_owned()),
            generated_correct: generated.correct.contains(&i),
            real_correct: real.correct.contains(&i),
            round_trip_correct: round_trip.correct.contains(&i),
            error: outcome.as_ref().err().cloned(),
        })
        .collect()
}
