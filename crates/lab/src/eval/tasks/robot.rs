//! Text to robot (direction adherence, back-translation, Diversity, MMod) and sentiment to
//! gait, which the same samples answer.

use motionglot_core::engine::request::MotionInput;
use motionglot_core::engine::sampling::SamplingParams;
use motionglot_core::model::template::{Gait, Task};
use motionglot_core::motion::robot::BodyVelocity;

use super::{mmod_prompt_count, percent, scaled, through_robot_tokenizer, uses_held_out_phrasing};
use crate::eval::data::spread_indices;
use crate::eval::metrics::{corpus_bleu, corpus_rouge_l, mmod, tokenize, Standardizer};
use std::collections::BTreeMap;

use crate::eval::report::{
    AdherenceGroup, GaitReport, LengthAdherence, RobotPromptResult, RobotSampleResult,
    StepAdherence, TextToRobotReport,
};
use crate::eval::robot_checks::{check_program, follows_in_some_timing, robot_features, StepCheck};
use crate::eval::runner::{Job, Outcome, Prompt, Sample};
use crate::eval::{phase_seed, Context, EvalData, Phase};

/// The model's gait for the gait of a data program.
fn gait_of(gait: crate::data::Gait) -> Gait {
    match gait {
        crate::data::Gait::Trot => Gait::Trot,
        crate::data::Gait::Gallop => Gait::Gallop,
    }
}

/// Counts of one kind of step over the samples.
#[derive(Debug, Clone, Copy, Default)]
struct StepTally {
    steps: usize,
    with_amount: usize,
    direction: usize,
    passed: usize,
    passed_with_amount: usize,
}

impl StepTally {
    fn add(&mut self, check: &StepCheck) {
        self.steps += 1;
        self.with_amount += usize::from(check.names_amount);
        self.direction += usize::from(check.direction_passed);
        self.passed += usize::from(check.passed);
        self.passed_with_amount += usize::from(check.passed && check.names_amount);
    }

    fn report(&self, step: &str) -> StepAdherence {
        StepAdherence {
            step: step.to_owned(),
            steps: self.steps,
            with_amount: self.with_amount,
            direction: percent(self.direction, self.steps),
            passed: percent(self.passed, self.steps),
            passed_with_amount: percent(self.passed_with_amount, self.with_amount),
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct PhrasingGroup {
    prompts: usize,
    follows: usize,
    follows_free: usize,
}

impl PhrasingGroup {
    fn report(&self) -> AdherenceGroup {
        AdherenceGroup {
            prompts: self.prompts,
            direction_adherence: percent(self.follows, self.prompts),
            direction_adherence_free_timing: percent(self.follows_free, self.prompts),
        }
    }
}

pub(in crate::eval) fn text_to_robot(
    cx: &Context,
    data: &EvalData,
) -> (TextToRobotReport, GaitReport) {
    let prompts: Vec<_> = spread_indices(data.robot.len(), cx.options.limit)
        .into_iter()
        .map(|i| &data.robot[i])
        .collect();
    cx.note(&format!("text to robot: {} prompts", prompts.len()));
    let job = |i: usize, text: &str, samples: usize, phase: Phase| Job {
        task: Task::Robot,
        input: Prompt::Text(text.to_owned()),
        samples,
        seed: phase_seed(cx.options.seed, phase, i),
        sampling: cx.options.sampling,
        best_of: cx.options.best_of,
    };
    let text = |s: &crate::data::RobotSample| {
        s.captions
            .first()
            .map(|c| c.text.clone())
            .unwrap_or_default()
    };
    let jobs: Vec<Job> = prompts
        .iter()
        .enumerate()
        .map(|(i, s)| job(i, &text(s), 1, Phase::Robot))
        .collect();
    let outcomes: Vec<Outcome> = cx
        .run(&jobs, "text to robot")
        .into_iter()
        .map(|mut o| o.pop().unwrap_or_else(|| Err("no sample".into())))
        .collect();
    let novel_templates = crate::data::robot_text::held_out_templates();
    let novel_phrasing = |s: &crate::data::RobotSample| {
        s.captions
            .first()
            .is_some_and(|c| uses_held_out_phrasing(&c.templates, &novel_templates))
    };
    let mut failed = 0;
    let (mut follows, mut real_follows) = (0, 0);
    let (mut follows_free, mut real_follows_free) = (0, 0);
    let (mut round_trip_follows, mut round_trip_follows_free) = (0, 0);
    // [seen phrasings, novel phrasings]: prompts, span-aligned hits, free-timing hits.
    let mut by_phrasing = [PhrasingGroup::default(); 2];
    let mut by_step: BTreeMap<&'static str, StepTally> = BTreeMap::new();
    // Program length -> (prompts, span-aligned hits).
    let mut by_length: BTreeMap<usize, (usize, usize)> = BTreeMap::new();
    let frames_per_token = cx.bundle.config.motion.frames_per_token;
    let (mut gait_hits, mut gallop_answers, mut gallop_hits, mut gallop_prompts) = (0, 0, 0, 0);
    let mut generated_features = Vec::new();
    let mut real_features = Vec::new();
    let mut back_jobs = Vec::new();
    let mut back_owner = Vec::new();
    let mut per_prompt: Vec<RobotPromptResult> = prompts
        .iter()
        .zip(&outcomes)
        .map(|(prompt, outcome)| {
            let text = text(prompt);
            RobotPromptResult {
                id: prompt.id.clone(),
                read_as: cx.bundle.synonyms.rewrite(&text).text,
                text,
                held_out: prompt.held_out.clone(),
                program: prompt.program.clone(),
                sample: None,
                error: outcome.as_ref().err().cloned(),
            }
        })
        .collect();
    for (i, (prompt, outcome)) in prompts.iter().zip(&outcomes).enumerate() {
        // Both rules on one motion: the span-aligned check and free timing.
        let judge = |velocities: &[BodyVelocity]| {
            let check = check_program(
                &prompt.program,
                &prompt.spans,
                prompt.frames,
                velocities,
                cx.fps,
            );
            let free =
                follows_in_some_timing(&prompt.program, velocities, cx.fps, frames_per_token);
            (check, free)
        };
        let (real, real_free) = judge(&prompt.velocities);
        real_follows += usize::from(real.follows);
        real_follows_free += usize::from(real_free);
        if let Some(decoded) = through_robot_tokenizer(&cx.bundle.robot, &prompt.velocities) {
            let (check, free) = judge(&decoded);
            round_trip_follows += usize::from(check.follows);
            round_trip_follows_free += usize::from(free);
        }
        real_features.push(robot_features(&prompt.velocities, cx.fps));
        let group = &mut by_phrasing[usize::from(novel_phrasing(prompt))];
        group.prompts += 1;
        let wanted = gait_of(prompt.program.gait);
        gallop_prompts += usize::from(wanted == Gait::Gallop);
        let Ok(Sample::Robot(sample)) = outcome else {
            failed += 1;
            continue;
        };
        let velocities = sample.velocities.clone();
        let (check, free) = judge(&velocities);
        per_prompt[i].sample = Some(RobotSampleResult {
            follows: check.follows,
            follows_free_timing: free,
            gait: sample.gait.map(|g| g.name().to_owned()),
            duration_s: f64::from(sample.duration_s),
            steps: check.steps.clone(),
            back_translation: String::new(),
        });
        follows += usize::from(check.follows);
        for step in &check.steps {
            by_step.entry(step.step).or_default().add(step);
        }
        let length = by_length.entry(prompt.program.steps.len()).or_default();
        length.0 += 1;
        length.1 += usize::from(check.follows);
        follows_free += usize::from(free);
        group.follows += usize::from(check.follows);
        group.follows_free += usize::from(free);
        gait_hits += usize::from(sample.gait == Some(wanted));
        if sample.gait == Some(Gait::Gallop) {
            gallop_answers += 1;
            gallop_hits += usize::from(wanted == Gait::Gallop);
        }
        generated_features.push(robot_features(&velocities, cx.fps));
        if !sample.tokens.is_empty() {
            back_jobs.push(Job {
                task: Task::CaptionRobot,
                input: Prompt::Motion(MotionInput::RobotCodes(sample.tokens.clone())),
                samples: 1,
                seed: phase_seed(cx.options.seed, Phase::BackTranslation, i),
                sampling: SamplingParams::greedy(),
                best_of: 1,
            });
            back_owner.push(i);
        }
    }
    cx.note(&format!("back-translation: {} captions", back_jobs.len()));
    let mut back_text = vec![String::new(); prompts.len()];
    for (owner, mut out) in back_owner
        .into_iter()
        .zip(cx.run(&back_jobs, "back-translation"))
    {
        if let Some(Ok(Sample::Caption(c))) = out.pop() {
            if let Some(sample) = &mut per_prompt[owner].sample {
                sample.back_translation.clone_from(&c.text);
            }
            back_text[owner] = c.text;
        }
    }
    let candidates: Vec<Vec<String>> = back_text.iter().map(|t| tokenize(t)).collect();
    let references: Vec<Vec<Vec<String>>> = prompts
        .iter()
        .map(|p| p.captions.iter().map(|c| tokenize(&c.text)).collect())
        .collect();
    let bleu = corpus_bleu(&candidates, &references);
    let scaler = Standardizer::fit(&real_features);
    let standardise = |f: &[Vec<f64>]| -> Vec<Vec<f64>> {
        scaler
            .as_ref()
            .map(|s| f.iter().map(|v| s.apply(v)).collect())
            .unwrap_or_default()
    };
    let diversity = cx.diversity(&standardise(&generated_features), 1);
    let real_diversity = cx.diversity(&standardise(&real_features), 2);
    let mmod_prompts = mmod_prompt_count(cx, prompts.len());
    cx.note(&format!(
        "text to robot MMod: {mmod_prompts} prompts x {}",
        cx.options.mmod_samples
    ));
    let mmod_jobs: Vec<Job> = prompts[..mmod_prompts]
        .iter()
        .enumerate()
        .map(|(i, s)| job(i, &text(s), cx.options.mmod_samples, Phase::RobotMmod))
        .collect();
    let groups: Vec<Vec<Vec<f64>>> = cx
        .run(&mmod_jobs, "text to robot MMod")
        .into_iter()
        .map(|outs| {
            let features: Vec<Vec<f64>> = outs
                .iter()
                .filter_map(|o| match o {
                    Ok(Sample::Robot(s)) => Some(robot_features(&s.velocities, cx.fps)),
                    _ => None,
                })
                .collect();
            standardise(&features)
        })
        .collect();
    let n = prompts.len();
    let report = TextToRobotReport {
        prompts: n,
        samples: n,
        failed,
        direction_adherence: percent(follows, n),
        real_direction_adherence: percent(real_follows, n),
        direction_adherence_free_timing: percent(follows_free, n),
        seen_phrasing: by_phrasing[0].report(),
        novel_phrasing: by_phrasing[1].report(),
        by_step: by_step.iter().map(|(step, t)| t.report(step)).collect(),
        by_program_length: by_length
            .iter()
            .map(|(&steps, &(prompts, hits))| LengthAdherence {
                steps,
                prompts,
                direction_adherence: percent(hits, prompts),
            })
            .collect(),
        real_direction_adherence_free_timing: percent(real_follows_free, n),
        round_trip_direction_adherence: percent(round_trip_follows, n),
        round_trip_direction_adherence_free_timing: percent(round_trip_follows_free, n),
        back_translation_bleu1: scaled(bleu.map(|b| b.at(1))),
        back_translation_bleu4: scaled(bleu.map(|b| b.at(4))),
        back_translation_rouge_l: scaled(corpus_rouge_l(&candidates, &references)),
        diversity,
        real_diversity,
        diversity_ratio: match (diversity, real_diversity) {
            (Some(d), Some(r)) if r > 0.0 => Some(d / r),
            _ => None,
        },
        mmod: mmod(&groups),
        mmod_prompts,
        mmod_samples: cx.options.mmod_samples,
        per_prompt,
    };
    let gait = GaitReport {
        samples: n,
        gallop_prompts,
        accuracy: percent(gait_hits, n),
        gallop_precision: percent(gallop_hits, gallop_answers),
        gallop_recall: percent(gallop_hits, gallop_prompts),
    };
    (report, gait)
}
