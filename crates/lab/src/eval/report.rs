//! The evaluation report: the JSON form (these structs, serialised) and one markdown table in
//! the style of the paper's result tables, with the paper's headline figures beside ours.
//!
//! Units: percentages (adherence, success, accuracy, precision) and translation scores
//! (BLEU, ROUGE-L) are on a 0-100 scale, as the paper prints them; distances are in the units
//! of their feature space (standardised robot summaries, classifier features). A value that
//! is undefined for the run (no sample, fewer than two for a distance) is `null`.

use serde::Serialize;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub settings: Settings,
    pub classifier: ClassifierReport,
    pub text_to_robot: TextToRobotReport,
    pub gait: GaitReport,
    pub goal: GoalReport,
    pub text_to_human: HumanReport,
    pub qa: HumanReport,
    pub caption_human: CaptionReport,
    pub caption_robot: CaptionReport,
    pub human_vqvae: HumanVqReport,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Settings {
    pub bundle: String,
    pub bundle_dir: String,
    pub split: String,
    pub data: String,
    pub seed: u64,
    pub limit: Option<usize>,
    pub goal_cells: usize,
    pub goal_samples: usize,
    pub mmod_prompts: usize,
    pub mmod_samples: usize,
    pub diversity_pairs: usize,
    pub batch: usize,
    pub sampling: String,
    /// Entries of the bundle's synonyms.tsv that text prompts were read with (0: as written).
    pub synonyms: usize,
    /// Words of the bundle's known_words.txt: other words of text prompts that have no synonym
    /// were left out (0: every word was read).
    pub known_words: usize,
    /// Text-to-robot and text-to-human texts that chain clauses were answered clause by
    /// clause (the bundle's `split_clauses`).
    pub split_clauses: bool,
    pub seconds: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassifierReport {
    pub train_examples: usize,
    /// % of its training motions the classifier gets right.
    pub train_accuracy: Option<f64>,
    pub input_dim: usize,
    pub feature_dim: usize,
    pub classes: Vec<&'static str>,
}

/// Action accuracy over a subset of the text-to-human or Q&A prompts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AccuracyGroup {
    pub prompts: usize,
    pub accuracy: Option<f64>,
}

/// Action accuracy over the text-to-human or Q&A prompts that name one action (alone or in a
/// composition): of the generated motions, of the real ones and of the real ones after a round
/// trip through the human VQ-VAE, so that an action the tokenizer loses shows as such.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ActionAccuracy {
    pub action: String,
    pub prompts: usize,
    pub accuracy: Option<f64>,
    pub real_accuracy: Option<f64>,
    pub round_trip_accuracy: Option<f64>,
    /// The action the missed generated motions, and the missed round trips, are most often
    /// classified as.
    pub generated_read_as: Option<String>,
    pub round_trip_read_as: Option<String>,
}

/// Direction adherence over a subset of the text-to-robot prompts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AdherenceGroup {
    pub prompts: usize,
    pub direction_adherence: Option<f64>,
    pub direction_adherence_free_timing: Option<f64>,
}

/// The span-aligned checks of one kind of program step over all text-to-robot samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepAdherence {
    pub step: String,
    pub steps: usize,
    /// Steps whose command names an amount (metres, degrees, turns, a radius).
    pub with_amount: usize,
    /// % of the steps going the right way, the amount aside ...
    pub direction: Option<f64>,
    /// ... and passing whole (within a third of the named amount as well).
    pub passed: Option<f64>,
    /// % of the steps with a named amount that pass whole.
    pub passed_with_amount: Option<f64>,
}

/// Direction adherence of the programs of one length (number of steps).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LengthAdherence {
    pub steps: usize,
    pub prompts: usize,
    pub direction_adherence: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TextToRobotReport {
    pub prompts: usize,
    pub samples: usize,
    pub failed: usize,
    /// % of samples whose path matches every step of the command program (direction, and
    /// within a third of every distance or angle the command names).
    pub direction_adherence: Option<f64>,
    /// The same rule on the real trajectories of the prompts.
    pub real_direction_adherence: Option<f64>,
    /// % of samples that perform every step in order with spans of their own timing
    /// ([`super::robot_checks::follows_in_some_timing`]).
    pub direction_adherence_free_timing: Option<f64>,
    pub real_direction_adherence_free_timing: Option<f64>,
    /// Both rules on the real trajectories after a round trip through the robot VQ-VAE: what
    /// the tokenizer leaves of them (a trajectory it cannot take counts as a miss).
    pub round_trip_direction_adherence: Option<f64>,
    pub round_trip_direction_adherence_free_timing: Option<f64>,
    /// The prompts whose caption uses only phrasings seen in training (their step
    /// transitions may still be new) ...
    pub seen_phrasing: AdherenceGroup,
    /// ... and those with a test-only phrasing (a synonym never seen in training).
    pub novel_phrasing: AdherenceGroup,
    /// The span-aligned check per kind of step, and per program length: where it fails.
    pub by_step: Vec<StepAdherence>,
    pub by_program_length: Vec<LengthAdherence>,
    /// Back-translation: the generated motion captioned by the model vs the references.
    pub back_translation_bleu1: Option<f64>,
    pub back_translation_bleu4: Option<f64>,
    pub back_translation_rouge_l: Option<f64>,
    pub diversity: Option<f64>,
    pub real_diversity: Option<f64>,
    /// diversity / real_diversity (the goal is within 0.8 .. 1.2).
    pub diversity_ratio: Option<f64>,
    pub mmod: Option<f64>,
    pub mmod_prompts: usize,
    pub mmod_samples: usize,
    /// What each prompt asked and what its sample did, for `eval --out-robot-samples`; not in
    /// the report itself.
    #[serde(skip)]
    pub per_prompt: Vec<RobotPromptResult>,
}

/// One text-to-robot prompt of the evaluation: the command, how the model read it, and what
/// its sample did against each step of the program.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotPromptResult {
    pub id: String,
    pub text: String,
    /// The text after the bundle's synonyms (the same as `text` when none applied).
    pub read_as: String,
    /// What makes the prompt novel: `transition:<from>><to>`, `template:<id>`.
    pub held_out: Vec<String>,
    pub program: crate::data::RobotProgram,
    /// None when no sample came back (`error` says why).
    pub sample: Option<RobotSampleResult>,
    pub error: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotSampleResult {
    pub follows: bool,
    pub follows_free_timing: bool,
    pub gait: Option<String>,
    pub duration_s: f64,
    pub steps: Vec<super::robot_checks::StepCheck>,
    /// The model's caption of its own motion.
    pub back_translation: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GaitReport {
    pub samples: usize,
    pub gallop_prompts: usize,
    /// % of text-to-robot samples whose gait token is the program's gait.
    pub accuracy: Option<f64>,
    /// % of samples answering with gallop whose prompt asked for it (sentiment precision).
    pub gallop_precision: Option<f64>,
    /// % of gallop prompts answered with gallop.
    pub gallop_recall: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GoalReport {
    pub cells: usize,
    pub samples_per_cell: usize,
    /// The bundle's receding horizon (motion codes between two looks; 0: open loop), which
    /// every figure here but the `open_loop_` ones uses.
    pub replan_tokens: usize,
    pub samples: usize,
    pub failed: usize,
    /// % of samples ending inside their goal cell.
    pub success: Option<f64>,
    /// How many of the cells are test-only goals (no training pair ends there).
    pub held_out_cells: usize,
    /// `success` over the samples of held-out cells, and over the others.
    pub success_held_out_cells: Option<f64>,
    pub success_seen_cells: Option<f64>,
    /// Mean distance (m) from a sample's end point to its cell's centre.
    pub mean_end_distance_m: Option<f64>,
    /// Mean length of the sampled motions (s).
    pub mean_duration_s: Option<f64>,
    /// The model alone: the same cells and seeds, each path sampled whole from the goal token.
    pub open_loop_success: Option<f64>,
    pub open_loop_success_held_out_cells: Option<f64>,
    pub open_loop_mean_end_distance_m: Option<f64>,
    pub diversity: Option<f64>,
    /// Diversity of the real goal trajectories of the chosen cells.
    pub real_diversity: Option<f64>,
    /// Mean pairwise distance among the samples of one cell.
    pub mmod: Option<f64>,
    /// % of the chosen cells' real paths that still end in their cell after a round trip
    /// through the robot VQ-VAE (encode, decode).
    pub round_trip_success: Option<f64>,
    /// Mean distance (m) between those paths' ends and the real ends.
    pub round_trip_end_error_m: Option<f64>,
}

/// The human VQ-VAE's reconstruction of the split's motions (see `tasks::human_vq`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HumanVqReport {
    pub motions: usize,
    pub failed: usize,
    pub frames: usize,
    /// Mean joint position error over all joints and frames (mm), as recovered: the root
    /// trajectory's drift counts.
    pub mean_error_mm: Option<f64>,
    /// The same relative to the pelvis (over the 21 other joints): the body's pose alone.
    pub root_relative_error_mm: Option<f64>,
    /// In SMPL joint order.
    pub per_joint: Vec<JointError>,
    pub waves: WaveHeights,
    pub turns: TurnAmounts,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointError {
    pub joint: String,
    pub mean_error_mm: Option<f64>,
    pub root_relative_error_mm: Option<f64>,
    /// Mean speed relative to the pelvis (m/s) of the real and of the reconstructed motions.
    pub real_speed_m_s: Option<f64>,
    pub reconstructed_speed_m_s: Option<f64>,
}

/// How high the waving wrist peaks above its shoulder (m, y up), real against reconstructed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WaveHeights {
    pub waves: usize,
    pub real_peak_above_shoulder_m: Option<f64>,
    pub reconstructed_peak_above_shoulder_m: Option<f64>,
    /// % of waves whose wrist peaks above the shoulder.
    pub real_above_shoulder: Option<f64>,
    pub reconstructed_above_shoulder: Option<f64>,
}

/// How far the body turns in each turn around (rad), real against reconstructed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TurnAmounts {
    pub turns: usize,
    /// Mean absolute net turn of the real motions.
    pub real_mean_rad: Option<f64>,
    /// Mean absolute difference of the reconstructed net turn from the real one.
    pub reconstructed_mean_error_rad: Option<f64>,
    /// % of reconstructions whose net turn is within a third of the real one (the robot
    /// steps' amount rule).
    pub reconstructed_within_a_third: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HumanReport {
    pub prompts: usize,
    pub samples: usize,
    pub failed: usize,
    /// % of generated motions the classifier assigns the prompt's action(s).
    pub accuracy: Option<f64>,
    /// The same on the prompts' real motions.
    pub real_accuracy: Option<f64>,
    /// The same on the real motions after a round trip through the human VQ-VAE (what the
    /// tokenizer leaves the GPT to reach), with their Diversity and FID against the real ones.
    pub round_trip_accuracy: Option<f64>,
    pub round_trip_diversity: Option<f64>,
    pub round_trip_fid: Option<f64>,
    /// `accuracy` over the prompts with only phrasings seen in training, and over those with
    /// a test-only phrasing.
    pub seen_phrasing: AccuracyGroup,
    pub novel_phrasing: AccuracyGroup,
    /// Q&A: `accuracy` over the questions about situations that training questions describe
    /// (on the test split, in a test-only question frame), and over those about a situation
    /// no training question describes (text to human: every prompt is of the first kind).
    pub seen_situation: AccuracyGroup,
    pub novel_situation: AccuracyGroup,
    pub by_action: Vec<ActionAccuracy>,
    /// Between classifier features of generated and real motions.
    pub fid: Option<f64>,
    pub diversity: Option<f64>,
    pub real_diversity: Option<f64>,
    pub mmod: Option<f64>,
    pub mmod_prompts: usize,
    pub mmod_samples: usize,
    /// What each prompt asked and how its motion was read, for `eval --out-human-samples`;
    /// not in the report itself.
    #[serde(skip)]
    pub per_prompt: Vec<HumanPromptResult>,
}

/// One text-to-human or Q&A prompt: its actions and how the classifier read the generated
/// motion, the real one and the real one through the human VQ-VAE.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HumanPromptResult {
    pub id: String,
    pub text: String,
    /// The text after the bundle's synonyms (the same as `text` when none applied).
    pub read_as: String,
    /// What makes the prompt novel: `composition:<first>><second>`, `template:<id>`.
    pub held_out: Vec<String>,
    pub actions: Vec<String>,
    /// The class the classifier scores highest on the generated motion (None: no motion).
    pub generated_top_class: Option<String>,
    pub generated_correct: bool,
    pub real_correct: bool,
    pub round_trip_correct: bool,
    pub error: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaptionReport {
    pub samples: usize,
    pub failed: usize,
    pub bleu1: Option<f64>,
    pub bleu4: Option<f64>,
    pub rouge_l: Option<f64>,
    pub mean_words: Option<f64>,
    /// The first reference caption scored against the others: how far references agree.
    pub reference_bleu1: Option<f64>,
    pub reference_bleu4: Option<f64>,
    pub reference_rouge_l: Option<f64>,
}

fn cell(value: Option<f64>, decimals: usize) -> String {
    match value {
        Some(v) if v.is_finite() => format!("{v:.decimals$}"),
        _ => "–".to_owned(),
    }
}

struct Row<'a> {
    task: &'a str,
    metric: &'a str,
    ours: Option<f64>,
    real: Option<f64>,
    paper: Option<f64>,
    decimals: usize,
}

fn row<'a>(
    task: &'a str,
    metric: &'a str,
    ours: Option<f64>,
    real: Option<f64>,
    paper: Option<f64>,
    decimals: usize,
) -> Row<'a> {
    Row {
        task,
        metric,
        ours,
        real,
        paper,
        decimals,
    }
}

impl EvalReport {
    /// The report as markdown: the settings, then one table.
    pub fn markdown(&self) -> String {
        let s = &self.settings;
        let r = &self.text_to_robot;
        let g = &self.goal;
        let (h, q) = (&self.text_to_human, &self.qa);
        let (ch, cr) = (&self.caption_human, &self.caption_robot);
        let mut out = String::new();
        out.push_str(&format!("# MotionGlot evaluation: {}\n\n", s.bundle));
        let limit = s
            .limit
            .map_or("none".to_owned(), |l| format!("{l} prompts per task"));
        let lines = [
            format!("bundle: {} ({})", s.bundle, s.bundle_dir),
            format!("split: {}; data: {}", s.split, s.data),
            format!("seed: {}; limit: {limit}; batch: {}", s.seed, s.batch),
            format!(
                "prompts: text-to-robot {}, text-to-human {}, Q&A {}, human captions {}, robot captions {}",
                r.prompts, h.prompts, q.prompts, ch.samples, cr.samples
            ),
            format!(
                "goal reaching: {} cells ({} held out) x {} samples; MMod: {} prompts x {} samples; Diversity: {} pairs",
                g.cells, g.held_out_cells, g.samples_per_cell, s.mmod_prompts, s.mmod_samples, s.diversity_pairs
            ),
            format!(
                "action classifier: {} train motions, train accuracy {} %",
                self.classifier.train_examples,
                cell(self.classifier.train_accuracy, 1)
            ),
            format!("sampling: {}", s.sampling),
            format!(
                "text prompts: {}",
                match (s.synonyms, s.known_words) {
                    (0, 0) => "as written (no synonyms)".to_owned(),
                    (n, 0) => format!("read with the bundle's {n} synonyms"),
                    (n, k) => format!(
                        "read with the bundle's {n} synonyms, words outside its {k} known \
                         words without one left out"
                    ),
                }
            ),
            format!(
                "chains of clauses (text to robot, text to human): {}",
                if s.split_clauses {
                    "answered clause by clause"
                } else {
                    "answered whole"
                }
            ),
            format!(
                "text-to-robot direction adherence by phrasing (span-aligned / free timing): \
                 seen phrasings {} prompts, {} / {} %; test-only phrasings {} prompts, {} / {} %",
                r.seen_phrasing.prompts,
                cell(r.seen_phrasing.direction_adherence, 1),
                cell(r.seen_phrasing.direction_adherence_free_timing, 1),
                r.novel_phrasing.prompts,
                cell(r.novel_phrasing.direction_adherence, 1),
                cell(r.novel_phrasing.direction_adherence_free_timing, 1),
            ),
            format!(
                "action accuracy by phrasing: text to human: seen phrasings {} prompts, {} %; \
                 test-only phrasings {} prompts, {} %; Q&A: seen {} prompts, {} %; test-only {} \
                 prompts, {} %",
                h.seen_phrasing.prompts,
                cell(h.seen_phrasing.accuracy, 1),
                h.novel_phrasing.prompts,
                cell(h.novel_phrasing.accuracy, 1),
                q.seen_phrasing.prompts,
                cell(q.seen_phrasing.accuracy, 1),
                q.novel_phrasing.prompts,
                cell(q.novel_phrasing.accuracy, 1),
            ),
            format!(
                "Q&A by situation: situations training questions describe {} prompts, {} %; \
                 situations no training question describes {} prompts, {} %",
                q.seen_situation.prompts,
                cell(q.seen_situation.accuracy, 1),
                q.novel_situation.prompts,
                cell(q.novel_situation.accuracy, 1),
            ),
            format!(
                "failed samples: robot {}, goal {}, human {}, Q&A {}, human captions {}, robot captions {}",
                r.failed, g.failed, h.failed, q.failed, ch.failed, cr.failed
            ),
            format!("time: {:.1} s", s.seconds),
        ];
        for line in lines {
            out.push_str(&format!("- {line}\n"));
        }
        out.push('\n');
        let rows = [
            row(
                "Text → robot",
                "Direction adherence % ↑",
                r.direction_adherence,
                r.real_direction_adherence,
                None,
                1,
            ),
            row(
                "Text → robot",
                "Direction adherence, free timing % ↑",
                r.direction_adherence_free_timing,
                r.real_direction_adherence_free_timing,
                None,
                1,
            ),
            row(
                "Text → robot",
                "Direction adherence of real motions through the VQ-VAE % ↑",
                r.round_trip_direction_adherence,
                None,
                None,
                1,
            ),
            row(
                "Text → robot",
                "… free timing % ↑",
                r.round_trip_direction_adherence_free_timing,
                None,
                None,
                1,
            ),
            row(
                "Text → robot",
                "Back-translation B@1 ↑",
                r.back_translation_bleu1,
                None,
                Some(64.7),
                1,
            ),
            row(
                "Text → robot",
                "Back-translation B@4 ↑",
                r.back_translation_bleu4,
                None,
                Some(36.5),
                1,
            ),
            row(
                "Text → robot",
                "Back-translation ROUGE-L ↑",
                r.back_translation_rouge_l,
                None,
                None,
                1,
            ),
            row(
                "Text → robot",
                "Diversity →",
                r.diversity,
                r.real_diversity,
                Some(3.74),
                2,
            ),
            row("Text → robot", "MMod ↑", r.mmod, None, Some(2.35), 2),
            row(
                "Sentiment → gait",
                "Gait accuracy % ↑",
                self.gait.accuracy,
                None,
                None,
                1,
            ),
            row(
                "Sentiment → gait",
                "Gallop precision % ↑",
                self.gait.gallop_precision,
                None,
                Some(100.0),
                1,
            ),
            row(
                "Sentiment → gait",
                "Gallop recall % ↑",
                self.gait.gallop_recall,
                None,
                None,
                1,
            ),
            row(
                "Goal reaching",
                "Success % ↑",
                g.success,
                None,
                Some(62.0),
                1,
            ),
            row(
                "Goal reaching",
                "Success of real paths through the VQ-VAE % ↑",
                g.round_trip_success,
                None,
                None,
                1,
            ),
            row(
                "Goal reaching",
                "End error of real paths through the VQ-VAE (m) ↓",
                g.round_trip_end_error_m,
                None,
                None,
                2,
            ),
            row(
                "Goal reaching",
                "Success, held-out cells % ↑",
                g.success_held_out_cells,
                None,
                None,
                1,
            ),
            row(
                "Goal reaching",
                "Success, seen cells % ↑",
                g.success_seen_cells,
                None,
                None,
                1,
            ),
            row(
                "Goal reaching",
                "End distance to cell centre (m) ↓",
                g.mean_end_distance_m,
                None,
                None,
                2,
            ),
            row(
                "Goal reaching",
                "Success, open loop (the model alone) % ↑",
                g.open_loop_success,
                None,
                Some(62.0),
                1,
            ),
            row(
                "Goal reaching",
                "Success, open loop, held-out cells % ↑",
                g.open_loop_success_held_out_cells,
                None,
                None,
                1,
            ),
            row(
                "Goal reaching",
                "End distance to cell centre, open loop (m) ↓",
                g.open_loop_mean_end_distance_m,
                None,
                None,
                2,
            ),
            row(
                "Goal reaching",
                "Mean motion length (s)",
                g.mean_duration_s,
                None,
                None,
                1,
            ),
            row(
                "Goal reaching",
                "Diversity →",
                g.diversity,
                g.real_diversity,
                None,
                2,
            ),
            row("Goal reaching", "MMod →", g.mmod, None, None, 2),
            row(
                "Text → human",
                "Action accuracy % ↑",
                h.accuracy,
                h.real_accuracy,
                None,
                1,
            ),
            row("Text → human", "FID ↓", h.fid, None, Some(0.162), 3),
            row(
                "Text → human",
                "Diversity →",
                h.diversity,
                h.real_diversity,
                Some(9.72),
                2,
            ),
            row("Text → human", "MMod ↑", h.mmod, None, Some(3.48), 2),
            row(
                "Text → human",
                "Action accuracy of real motions through the VQ-VAE % ↑",
                h.round_trip_accuracy,
                None,
                None,
                1,
            ),
            row(
                "Text → human",
                "FID of real motions through the VQ-VAE ↓",
                h.round_trip_fid,
                None,
                None,
                3,
            ),
            row(
                "Text → human",
                "Diversity of real motions through the VQ-VAE →",
                h.round_trip_diversity,
                h.real_diversity,
                None,
                2,
            ),
            row(
                "Q&A → human",
                "Action accuracy % ↑",
                q.accuracy,
                q.real_accuracy,
                None,
                1,
            ),
            row("Q&A → human", "FID ↓", q.fid, None, Some(0.19), 3),
            row(
                "Q&A → human",
                "Diversity →",
                q.diversity,
                q.real_diversity,
                None,
                2,
            ),
            row("Q&A → human", "MMod ↑", q.mmod, None, None, 2),
            row(
                "Q&A → human",
                "Action accuracy of real motions through the VQ-VAE % ↑",
                q.round_trip_accuracy,
                None,
                None,
                1,
            ),
            row(
                "Q&A → human",
                "FID of real motions through the VQ-VAE ↓",
                q.round_trip_fid,
                None,
                None,
                3,
            ),
            row(
                "Q&A → human",
                "Diversity of real motions through the VQ-VAE →",
                q.round_trip_diversity,
                q.real_diversity,
                None,
                2,
            ),
            row(
                "Human captioning",
                "B@1 ↑",
                ch.bleu1,
                ch.reference_bleu1,
                Some(50.1),
                1,
            ),
            row(
                "Human captioning",
                "B@4 ↑",
                ch.bleu4,
                ch.reference_bleu4,
                Some(13.5),
                1,
            ),
            row(
                "Human captioning",
                "ROUGE-L ↑",
                ch.rouge_l,
                ch.reference_rouge_l,
                Some(41.8),
                1,
            ),
            row(
                "Robot captioning",
                "B@1 ↑",
                cr.bleu1,
                cr.reference_bleu1,
                Some(64.7),
                1,
            ),
            row(
                "Robot captioning",
                "B@4 ↑",
                cr.bleu4,
                cr.reference_bleu4,
                Some(41.1),
                1,
            ),
            row(
                "Robot captioning",
                "ROUGE-L ↑",
                cr.rouge_l,
                cr.reference_rouge_l,
                Some(74.5),
                1,
            ),
        ];
        out.push_str(
            "| Task | Metric | This bundle | Real data | Paper |\n|---|---|---:|---:|---:|\n",
        );
        for r in rows {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                r.task,
                r.metric,
                cell(r.ours, r.decimals),
                cell(r.real, r.decimals),
                cell(r.paper, r.decimals),
            ));
        }
        out.push_str(
            "\nReal data: the metric on the held-out motions themselves (for captioning, the \
             first reference caption scored against the others). Paper: MotionGlot's published \
             figures on QUAD-LOCO / HumanML3D / QUES-CAP with learned evaluators; this run uses \
             synthetic data, a small action classifier and standardised robot summaries, so \
             FID, Diversity and MMod are comparable with the real-data column, not with the \
             paper's. ↑ higher is better, ↓ lower, → closer to real.\n",
        );
        out.push_str(&self.text_to_robot.steps_markdown());
        out.push_str(&actions_markdown(&self.text_to_human, &self.qa));
        out.push_str(&self.human_vqvae.markdown());
        out
    }
}

impl TextToRobotReport {
    /// A section of its own: where the span-aligned check fails, by step and program length.
    fn steps_markdown(&self) -> String {
        let mut out = String::from(
            "\n## Text → robot: steps\n\nThe span-aligned check of every step of every sample. \
             Direction: the step goes the right way, its amount aside; passed: within a third \
             of a named amount as well.\n\n\
             | Step | Steps | With an amount | Direction % | Passed % | Passed, with an amount % |\n\
             |---|---:|---:|---:|---:|---:|\n",
        );
        for s in &self.by_step {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} |\n",
                s.step,
                s.steps,
                s.with_amount,
                cell(s.direction, 1),
                cell(s.passed, 1),
                cell(s.passed_with_amount, 1)
            ));
        }
        out.push_str("\n| Program steps | Prompts | Direction adherence % |\n|---:|---:|---:|\n");
        for l in &self.by_program_length {
            out.push_str(&format!(
                "| {} | {} | {} |\n",
                l.steps,
                l.prompts,
                cell(l.direction_adherence, 1)
            ));
        }
        out
    }
}

/// A section of its own: which actions the model, and the tokenizer before it, miss.
fn actions_markdown(human: &HumanReport, qa: &HumanReport) -> String {
    let mut out = String::from(
        "\n## Human motions: actions\n\nAction accuracy by action, over the prompts that name \
         it (a composition counts for both of its actions): generated, real, and real through \
         the VQ-VAE, with the action that missed motions are most often read as.\n\n\
         | Task | Action | Prompts | Generated % | Real % | Through the VQ-VAE % | Generated, missed, read as | Through the VQ-VAE, missed, read as |\n\
         |---|---|---:|---:|---:|---:|---|---|\n",
    );
    for (task, report) in [("Text → human", human), ("Q&A → human", qa)] {
        for a in report.by_action.iter().filter(|a| a.prompts > 0) {
            out.push_str(&format!(
                "| {task} | {} | {} | {} | {} | {} | {} | {} |\n",
                a.action,
                a.prompts,
                cell(a.accuracy, 1),
                cell(a.real_accuracy, 1),
                cell(a.round_trip_accuracy, 1),
                a.generated_read_as.as_deref().unwrap_or("–"),
                a.round_trip_read_as.as_deref().unwrap_or("–"),
            ));
        }
    }
    out
}

impl HumanVqReport {
    /// A section of its own: the per-joint table does not fit the metrics table.
    fn markdown(&self) -> String {
        let w = &self.waves;
        let mut out = format!(
            "\n## Human VQ-VAE reconstruction\n\n{} motions ({} failed), {} frames; mean joint \
             position error {} mm as recovered (root drift included), {} mm relative to the \
             pelvis. Waves: {}; the waving wrist peaks {} m above the shoulder in the real \
             motions ({} % of them above it) and {} m in the reconstructions ({} %). Turns \
             around: {}; the real motions turn {} rad, the reconstructions miss that by {} rad \
             on average ({} % within a third of it).\n\n\
             | Joint | Mean error (mm) | Relative to the pelvis (mm) | Speed relative to the \
             pelvis, real (m/s) | … reconstructed (m/s) |\n|---|---:|---:|---:|---:|\n",
            self.motions,
            self.failed,
            self.frames,
            cell(self.mean_error_mm, 1),
            cell(self.root_relative_error_mm, 1),
            w.waves,
            cell(w.real_peak_above_shoulder_m, 3),
            cell(w.real_above_shoulder, 1),
            cell(w.reconstructed_peak_above_shoulder_m, 3),
            cell(w.reconstructed_above_shoulder, 1),
            self.turns.turns,
            cell(self.turns.real_mean_rad, 2),
            cell(self.turns.reconstructed_mean_error_rad, 2),
            cell(self.turns.reconstructed_within_a_third, 1),
        );
        for j in &self.per_joint {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} |\n",
                j.joint,
                cell(j.mean_error_mm, 1),
                cell(j.root_relative_error_mm, 1),
                cell(j.real_speed_m_s, 3),
                cell(j.reconstructed_speed_m_s, 3)
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_format_missing_and_present_values() {
        assert_eq!(cell(None, 2), "–");
        assert_eq!(cell(Some(f64::NAN), 2), "–");
        assert_eq!(cell(Some(1.23456), 2), "1.23");
    }
}
