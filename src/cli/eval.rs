//! `motionglot eval`: measures a bundle on held-out synthetic data (see `motionglot_lab::eval`).
//!
//! Prints the settings and one markdown table (unless `--out-md` takes it), then the report
//! as one line of JSON, always last on stdout; progress goes to stderr.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use candle_core::Device;
use clap::Args;

use motionglot_core::engine::sampling::SamplingParams;
use motionglot_core::model::bundle::{ModelBundle, DEFAULT_BUNDLE};
use motionglot_core::model::synonyms::Synonyms;
use motionglot_lab::data::DatasetSize;
use motionglot_lab::eval::classifier::ClassifierConfig;
use motionglot_lab::eval::data::DEFAULT_DATA_SEED;
use motionglot_lab::eval::{evaluate, parse_split, EvalData, EvalOptions};

#[derive(Args, Debug)]
pub struct EvalArgs {
    #[arg(long, default_value = DEFAULT_BUNDLE, env = "MOTIONGLOT_BUNDLE")]
    bundle: PathBuf,
    /// How the GPT's weights are stored while evaluating (compare a fast mode with f32).
    #[arg(long, value_enum, default_value = "f32")]
    dtype: super::WeightDtype,
    /// Read text prompts as written, without the bundle's synonyms.tsv and known_words.txt:
    /// the model alone.
    #[arg(long)]
    no_synonyms: bool,
    /// How text-to-robot and text-to-human texts that chain clauses are answered: as the
    /// bundle's `split_clauses` says, clause by clause, or whole.
    #[arg(long, value_enum, default_value = "bundle")]
    clauses: Clauses,
    /// test (held-out combinations and phrasings) or val (in-distribution).
    #[arg(long, default_value = "test")]
    split: String,
    /// A dataset directory written by `motionglot dataset build`; without it the data is
    /// generated in memory (--data-size, --data-seed).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Size of the in-memory dataset whose split is evaluated: tiny, small, medium (the default
    /// model's training set) or full.
    #[arg(long, default_value = "medium")]
    data_size: DatasetSize,
    /// Seed of the in-memory dataset (the default of `dataset build`).
    #[arg(long, default_value_t = DEFAULT_DATA_SEED)]
    data_seed: u64,
    /// Seeds sampling, the goal-cell draw and the Diversity pairs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Most prompts per task (spread evenly over the split); all when absent.
    #[arg(long)]
    limit: Option<usize>,
    /// Goal cells drawn from the split's goal pairs.
    #[arg(long, default_value_t = 50)]
    goal_cells: usize,
    /// Samples per goal cell.
    #[arg(long, default_value_t = 40)]
    goal_samples: usize,
    /// Prompts per task that MMod samples repeatedly.
    #[arg(long, default_value_t = 20)]
    mmod_prompts: usize,
    /// Samples per MMod prompt (paired as 0-1, 2-3, ...; 0 skips MMod).
    #[arg(long, default_value_t = 20)]
    mmod_samples: usize,
    /// Random pairs per Diversity value.
    #[arg(long, default_value_t = 300)]
    diversity_pairs: usize,
    /// Most train motions per human set (actions, questions) for the action classifier.
    #[arg(long, default_value_t = 800)]
    classifier_samples: usize,
    /// Full-batch training epochs of the action classifier.
    #[arg(long, default_value_t = 300)]
    classifier_epochs: usize,
    /// Sampling temperature of the motions (captions are greedy).
    #[arg(long, default_value_t = SamplingParams::default().temperature)]
    temperature: f32,
    /// Top-k of the motion sampling (0: off).
    #[arg(long, default_value_t = 50)]
    top_k: usize,
    /// Top-p (nucleus) of the motion sampling.
    #[arg(long, default_value_t = SamplingParams::default().top_p)]
    top_p: f32,
    /// Candidates per text-to-robot and text-to-human sample, the one the model captions most
    /// likely back to the prompt kept (as a request's `best_of`).
    #[arg(long, default_value_t = 1)]
    best_of: usize,
    /// Sequences decoded together.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Also write the JSON report here.
    #[arg(long)]
    out_json: Option<PathBuf>,
    /// Write the markdown report here instead of stdout.
    #[arg(long)]
    out_md: Option<PathBuf>,
    /// Also write one JSON line per text-to-robot prompt here: the command, how the model read
    /// it, the program, and what its sample did at each step (to see where it fails).
    #[arg(long)]
    out_robot_samples: Option<PathBuf>,
    /// Also write one JSON line per text-to-human and Q&A prompt here: the text, how the
    /// model read it, its actions, and how the classifier read the generated motion, the real
    /// one and the real one through the human VQ-VAE.
    #[arg(long)]
    out_human_samples: Option<PathBuf>,
    /// No progress on stderr.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Clauses {
    Bundle,
    Split,
    Whole,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    execute(args, &mut stdout.lock())
}

/// [`run`] writing its standard output to `out`.
fn execute(args: EvalArgs, out: &mut impl Write) -> anyhow::Result<()> {
    let split = parse_split(&args.split)?;
    let options = EvalOptions {
        seed: args.seed,
        limit: args.limit,
        goal_cells: args.goal_cells,
        goal_samples: args.goal_samples,
        mmod_prompts: args.mmod_prompts,
        mmod_samples: args.mmod_samples,
        diversity_pairs: args.diversity_pairs,
        batch: args.batch,
        sampling: SamplingParams {
            temperature: args.temperature,
            top_k: (args.top_k > 0).then_some(args.top_k),
            top_p: args.top_p,
            greedy: false,
        },
        best_of: args.best_of,
        classifier: ClassifierConfig {
            epochs: args.classifier_epochs,
            seed: args.seed,
            ..ClassifierConfig::default()
        },
        progress: !args.quiet,
    };
    options.validate()?;
    let mut bundle =
        ModelBundle::load_with_weights(&args.bundle, &Device::Cpu, args.dtype.weights())?;
    if args.no_synonyms {
        bundle.synonyms = Synonyms::default();
    }
    match args.clauses {
        Clauses::Bundle => {}
        Clauses::Split => bundle.config.motion.split_clauses = true,
        Clauses::Whole => bundle.config.motion.split_clauses = false,
    }
    let bundle = std::sync::Arc::new(bundle);
    let data = match &args.data {
        Some(dir) => EvalData::load(dir, split, args.classifier_samples)
            .with_context(|| format!("reading the dataset at {}", dir.display()))?,
        None => EvalData::generate(
            args.data_seed,
            args.data_size,
            split,
            args.classifier_samples,
        )?,
    };
    let report = evaluate(&bundle, &data, &options)?;
    let markdown = report.markdown();
    match &args.out_md {
        Some(path) => std::fs::write(path, &markdown)
            .with_context(|| format!("writing {}", path.display()))?,
        None => writeln!(out, "{markdown}")?,
    }
    if let Some(path) = &args.out_json {
        let json = serde_json::to_string_pretty(&report)? + "\n";
        std::fs::write(path, json).with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.out_robot_samples {
        motionglot_lab::data::write_records(path, &report.text_to_robot.per_prompt)?;
    }
    if let Some(path) = &args.out_human_samples {
        let prompts = [&report.text_to_human.per_prompt, &report.qa.per_prompt];
        let records: Vec<_> = prompts.into_iter().flatten().collect();
        motionglot_lab::data::write_records(path, &records)?;
    }
    serde_json::to_writer(&mut *out, &report)?;
    writeln!(out)?;
    out.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: EvalArgs,
    }

    fn parse(args: &[&str]) -> EvalArgs {
        Cli::try_parse_from(std::iter::once("eval").chain(args.iter().copied()))
            .unwrap()
            .args
    }

    #[test]
    fn eval_runs_on_a_dataset_directory_and_writes_both_reports() {
        let dir = tempfile::tempdir().unwrap();
        let bundle = dir.path().join("bundle");
        motionglot_core::model::presets::random_bundle(
            motionglot_core::model::presets::Preset::Tiny,
            1,
        )
        .unwrap()
        .write(&bundle)
        .unwrap();
        let data = dir.path().join("data");
        let options = motionglot_lab::data::DatasetOptions {
            seed: 4,
            size: DatasetSize::Tiny,
        };
        motionglot_lab::data::build_dataset(&options, &data, false).unwrap();
        let (json, md) = (dir.path().join("r.json"), dir.path().join("r.md"));
        let robot_samples = dir.path().join("robot.jsonl");
        let human_samples = dir.path().join("human.jsonl");
        let s = |p: &std::path::Path| p.to_str().unwrap().to_owned();
        let (b, d, j, m) = (s(&bundle), s(&data), s(&json), s(&md));
        let (r, h) = (s(&robot_samples), s(&human_samples));
        let args = parse(&[
            "--bundle",
            &b,
            "--data",
            &d,
            "--split",
            "val",
            "--limit",
            "2",
            "--goal-cells",
            "1",
            "--goal-samples",
            "2",
            "--mmod-prompts",
            "1",
            "--mmod-samples",
            "2",
            "--classifier-epochs",
            "10",
            "--out-json",
            &j,
            "--out-md",
            &m,
            "--out-robot-samples",
            &r,
            "--out-human-samples",
            &h,
            "--quiet",
        ]);
        let mut stdout = Vec::new();
        execute(args, &mut stdout).unwrap();
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        // The markdown went to its file; stdout holds the JSON report on its last line.
        let stdout = String::from_utf8(stdout).unwrap();
        let last: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
        assert_eq!(last, report);
        assert_eq!(report["settings"]["split"], "val");
        assert_eq!(report["text_to_robot"]["prompts"], 2);
        for (section, field) in [
            ("text_to_robot", "direction_adherence"),
            ("text_to_robot", "back_translation_bleu4"),
            ("text_to_robot", "diversity"),
            ("text_to_robot", "real_diversity"),
            ("text_to_robot", "mmod"),
            ("gait", "accuracy"),
            ("goal", "success"),
            ("text_to_human", "accuracy"),
            ("text_to_human", "fid"),
            ("text_to_human", "mmod"),
            ("qa", "fid"),
            ("caption_human", "rouge_l"),
            ("caption_robot", "bleu1"),
        ] {
            let value = &report[section][field];
            assert!(
                value.as_f64().is_some_and(f64::is_finite),
                "{section}.{field} is {value}, not a number"
            );
        }
        let markdown = std::fs::read_to_string(&md).unwrap();
        assert!(markdown.contains("| Text → robot | Direction adherence % ↑ |"));
        // One line per prompt, each with its program and either a judged sample or an error;
        // the report's adherence counts the lines whose sample follows.
        let lines = read_lines(&robot_samples);
        assert_eq!(lines.len(), 2);
        let mut follows = 0;
        for line in &lines {
            assert!(!line["text"].as_str().unwrap().is_empty());
            let program_steps = line["program"]["steps"].as_array().unwrap().len();
            match line["sample"].as_object() {
                Some(sample) => {
                    assert_eq!(sample["steps"].as_array().unwrap().len(), program_steps);
                    follows += usize::from(sample["follows"].as_bool().unwrap());
                }
                None => assert!(line["error"].is_string()),
            }
        }
        let adherence = report["text_to_robot"]["direction_adherence"]
            .as_f64()
            .unwrap();
        assert!((adherence - 50.0 * follows as f64).abs() < 1e-9);
        // Text-to-human prompts, then questions; each task's accuracy counts its lines whose
        // generated motion was read right.
        let lines = read_lines(&human_samples);
        assert_eq!(lines.len(), 4);
        for (task, lines) in [("text_to_human", &lines[..2]), ("qa", &lines[2..])] {
            let correct = lines
                .iter()
                .filter(|l| l["generated_correct"].as_bool().unwrap())
                .count();
            for line in lines {
                assert!(!line["actions"].as_array().unwrap().is_empty());
                assert!(line["generated_top_class"].is_string() || line["error"].is_string());
            }
            let accuracy = report[task]["accuracy"].as_f64().unwrap();
            assert!((accuracy - 50.0 * correct as f64).abs() < 1e-9, "{task}");
        }
    }

    fn read_lines(path: &std::path::Path) -> Vec<serde_json::Value> {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    #[test]
    fn bad_arguments_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("none");
        let m = missing.to_str().unwrap();
        assert!(run(parse(&["--bundle", m, "--split", "train"])).is_err());
        assert!(run(parse(&["--bundle", m, "--mmod-samples", "1"])).is_err());
        assert!(run(parse(&["--bundle", m])).is_err());
        assert!(Cli::try_parse_from(["eval", "--goal-cells", "-3"]).is_err());
        assert!(run(parse(&["--bundle", m, "--temperature", "0"])).is_err());
        assert!(run(parse(&["--bundle", m, "--top-p", "1.5"])).is_err());
    }
}
