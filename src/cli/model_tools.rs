//! Commands for model developers: raw LM decoding, VQ-VAE encode/decode, motion conversion and
//! one-shot generation.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use candle_core::{DType, Device, Tensor};
use clap::{Args, Subcommand};
use serde_json::json;

use super::print_json;
use motionglot_core::engine::generate::generate as run_generation;
use motionglot_core::engine::output::TaskOutput;
use motionglot_core::engine::request::{GenerationParams, Goal, MotionInput, TaskRequest};
use motionglot_core::engine::sampling::{Sampler, SamplingParams};
use motionglot_core::model::bundle::{ModelBundle, DEFAULT_BUNDLE, GPT_FILE, MEAN_KEY, STD_KEY};
use motionglot_core::model::gpt2::{load_hf_dir, Gpt2, Outputs, SequenceStep};
use motionglot_core::model::template::{Gait, Task};
use motionglot_core::model::vqvae::{Normalizer, VqVae, VqVaeConfig};
use motionglot_core::motion::human::{self, Pose};
use motionglot_core::motion::robot;
use motionglot_server::rest::types as wire;

#[derive(Args)]
pub struct SamplingArgs {
    /// Always take the most likely token.
    #[arg(long)]
    greedy: bool,
    #[arg(long, default_value_t = 1.0)]
    temperature: f32,
    /// 0 disables top-k.
    #[arg(long, default_value_t = 50)]
    top_k: usize,
    #[arg(long, default_value_t = 1.0)]
    top_p: f32,
    /// Random when absent; always printed back.
    #[arg(long)]
    seed: Option<u64>,
}

impl SamplingArgs {
    fn params(&self) -> SamplingParams {
        SamplingParams {
            temperature: self.temperature,
            top_k: (self.top_k > 0).then_some(self.top_k),
            top_p: self.top_p,
            greedy: self.greedy,
        }
    }

    fn seed(&self) -> u64 {
        self.seed.unwrap_or_else(rand::random)
    }
}

#[derive(Args)]
pub struct LmArgs {
    /// An HF GPT-2 directory (config.json + model.safetensors) or a bundle.
    #[arg(long)]
    model: PathBuf,
    /// Prompt token ids, comma separated.
    #[arg(long, value_delimiter = ',', required = true)]
    ids: Vec<u32>,
    #[arg(long, default_value_t = 16)]
    max_new_tokens: usize,
    #[command(flatten)]
    sampling: SamplingArgs,
}

fn load_lm(dir: &Path) -> anyhow::Result<Gpt2> {
    if dir.join(GPT_FILE).is_file() {
        Ok(ModelBundle::load(dir, &Device::Cpu)?.gpt)
    } else {
        load_hf_dir(dir, &Device::Cpu)
    }
}

pub fn lm(args: LmArgs) -> anyhow::Result<()> {
    let prompt = args.ids;
    let params = args.sampling.params();
    params.validate()?;
    let model = load_lm(&args.model)?;
    let eos = model.config().eos_token_id;
    let mut sampler = Sampler::new(params, args.sampling.seed());
    let mut cache = model.new_cache();
    let mut next = prompt;
    let mut generated = Vec::new();
    while generated.len() < args.max_new_tokens {
        let mut batch = [SequenceStep {
            cache: &mut cache,
            tokens: &next,
        }];
        let hidden = model.forward(&mut batch, Outputs::LastPerSequence)?;
        let logits = model.logits(&hidden)?.squeeze(0)?.to_vec1::<f32>()?;
        let id = sampler.sample(&logits) as u32;
        generated.push(id);
        if Some(id) == eos {
            break;
        }
        next = vec![id];
    }
    print_json(&json!({ "ids": generated }))
}

#[derive(Subcommand)]
pub enum VqCommand {
    /// Codes -> features [T, D].
    Decode {
        #[command(flatten)]
        model: VqModelArgs,
        /// Codebook indices, comma separated.
        #[arg(long)]
        #[arg(long, value_delimiter = ',', required = true)]
        codes: Vec<u32>,
    },
    /// Features (.npy [T, D] float32) -> codes.
    Encode {
        #[command(flatten)]
        model: VqModelArgs,
        #[arg(long)]
        features: PathBuf,
    },
}

#[derive(Args)]
pub struct VqModelArgs {
    /// T2M-GPT checkpoint: .pth (key `net`) or .safetensors.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Architecture JSON in T2M-GPT option names.
    #[arg(long)]
    arch: PathBuf,
    /// Feature statistics: safetensors with `mean` and `std` (or `normalization.mean` /
    /// `normalization.std`), or a .npy of shape [2, D] (mean, std). Without it, features are
    /// in the normalised space, as T2M-GPT's own encode / forward_decoder see them.
    #[arg(long)]
    stats: Option<PathBuf>,
}

impl VqModelArgs {
    fn load(&self) -> anyhow::Result<(VqVae, Option<Normalizer>)> {
        let config = VqVaeConfig::from_arch_json(&self.arch)?;
        let model = VqVae::from_checkpoint(&self.checkpoint, &config, &Device::Cpu)?;
        let stats = self
            .stats
            .as_deref()
            .map(|p| read_stats(p, config.input_dim))
            .transpose()?;
        Ok((model, stats))
    }
}

fn read_stats(path: &Path, width: usize) -> anyhow::Result<Normalizer> {
    let context = || format!("reading statistics {}", path.display());
    let (mean, std) = if path.extension().and_then(|e| e.to_str()) == Some("npy") {
        let both = Tensor::read_npy(path)
            .with_context(context)?
            .to_dtype(DType::F32)?;
        if both.dims().len() != 2 || both.dim(0)? != 2 {
            bail!(
                "{}: expected shape [2, {width}], got {:?}",
                path.display(),
                both.dims()
            );
        }
        (both.get(0)?, both.get(1)?)
    } else {
        let tensors = candle_core::safetensors::load(path, &Device::Cpu).with_context(context)?;
        let find = |short: &str, long: &str| {
            tensors
                .get(short)
                .or_else(|| tensors.get(long))
                .cloned()
                .with_context(|| format!("{}: no tensor {short} or {long}", path.display()))
        };
        (find("mean", MEAN_KEY)?, find("std", STD_KEY)?)
    };
    Normalizer::new(mean, std, width).with_context(|| path.display().to_string())
}

/// Reads a float .npy of the given rank, rejecting non-finite values.
fn read_npy_f32(path: &Path, rank: usize) -> anyhow::Result<Tensor> {
    let tensor = Tensor::read_npy(path)
        .with_context(|| format!("reading {}", path.display()))?
        .to_dtype(DType::F32)?;
    if tensor.rank() != rank {
        bail!(
            "{}: expected {rank} dimensions, got shape {:?}",
            path.display(),
            tensor.dims()
        );
    }
    let values = tensor.flatten_all()?.to_vec1::<f32>()?;
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        bail!(
            "{}: value {i} is {} (NaN or infinite)",
            path.display(),
            values[i]
        );
    }
    Ok(tensor)
}

pub fn vq(command: VqCommand) -> anyhow::Result<()> {
    match command {
        VqCommand::Decode { model, codes } => {
            let (vqvae, stats) = model.load()?;
            let mut features = vqvae.decode_codes(&codes)?;
            if let Some(stats) = stats {
                features = stats.denormalize(&features)?;
            }
            print_json(&json!({ "features": features.to_vec2::<f32>()? }))
        }
        VqCommand::Encode { model, features } => {
            let x = read_npy_f32(&features, 2)?;
            let (vqvae, stats) = model.load()?;
            let x = match stats {
                Some(stats) => stats.normalize(&x)?,
                None => x,
            };
            let codes = vqvae
                .encode(&x.unsqueeze(0)?)?
                .squeeze(0)?
                .to_vec1::<u32>()?;
            print_json(&json!({ "codes": codes }))
        }
    }
}

#[derive(Subcommand)]
pub enum MotionCommand {
    /// HumanML3D features (.npy [T, 263]) -> joint positions [T][22][3].
    Joints {
        #[arg(long)]
        features: PathBuf,
        /// Also write the joints as .npy [T, 22, 3].
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

pub fn motion(command: MotionCommand) -> anyhow::Result<()> {
    match command {
        MotionCommand::Joints { features, out } => {
            let x = read_npy_f32(&features, 2)?;
            let flat = x.flatten_all()?.to_vec1::<f32>()?;
            if x.dim(1)? != human::FEATURE_DIM {
                bail!(
                    "{}: expected {} features per frame, got {}",
                    features.display(),
                    human::FEATURE_DIM,
                    x.dim(1)?
                );
            }
            let joints = human::recover_from_ric(&flat)?;
            if let Some(out) = out {
                let values: Vec<f32> = joints.iter().flatten().flatten().copied().collect();
                Tensor::from_vec(values, (joints.len(), human::JOINT_COUNT, 3), &Device::Cpu)?
                    .write_npy(&out)
                    .with_context(|| format!("writing {}", out.display()))?;
            }
            print_json(&json!({ "joints": joints }))
        }
    }
}

#[derive(Args)]
pub struct GenerateArgs {
    #[arg(long, default_value = DEFAULT_BUNDLE, env = "MOTIONGLOT_BUNDLE")]
    bundle: PathBuf,
    /// robot, human, goal, answer, caption-human or caption-robot.
    #[arg(long)]
    task: String,
    /// The command, description or question (robot, human, answer).
    #[arg(long)]
    text: Option<String>,
    /// Goal position "X,Y" in metres (x forward, y left of the start).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    goal: Option<Vec<f32>>,
    /// Goal cell id (instead of --goal).
    #[arg(long)]
    goal_cell: Option<u32>,
    /// Goal task: re-aim at the goal every this many motion tokens (0: open loop; default:
    /// the bundle's).
    #[arg(long)]
    replan_tokens: Option<usize>,
    /// Motion codes to caption, comma separated.
    #[arg(long, value_delimiter = ',')]
    codes: Option<Vec<u32>>,
    /// Motion to caption as .npy: HumanML3D features [T, 263] or robot velocities [T, 3].
    #[arg(long)]
    features: Option<PathBuf>,
    /// Human motion to caption as joint positions .npy [T, 22, 3].
    #[arg(long)]
    joints: Option<PathBuf>,
    /// Force the gait of a text-to-robot answer (trot or gallop).
    #[arg(long)]
    gait: Option<String>,
    /// Number of samples, decoded in one batch.
    #[arg(long, short = 'n', default_value_t = 1)]
    samples: usize,
    /// Text to robot or human motion: candidates per sample, the one the model captions most
    /// likely back to the text kept.
    #[arg(long, default_value_t = 1)]
    best_of: usize,
    #[arg(long)]
    max_new_tokens: Option<usize>,
    /// Content tokens before the answer may end (motions: 0.2 s each).
    #[arg(long)]
    min_new_tokens: Option<usize>,
    /// Include the raw 263-d features of human motions.
    #[arg(long)]
    include_features: bool,
    /// Read the text as written, without the bundle's synonyms.tsv and known_words.txt (the
    /// model alone).
    #[arg(long)]
    no_synonyms: bool,
    /// Text to robot or human motion: answer a text that chains clauses ("walk forward, then
    /// turn left") clause by clause (true) or whole (false); default: the bundle's choice.
    #[arg(long)]
    split_clauses: Option<bool>,
    #[command(flatten)]
    sampling: SamplingArgs,
}

pub fn generate(args: GenerateArgs) -> anyhow::Result<()> {
    let task: Task = args.task.parse()?;
    let gait = args.gait.as_deref().map(str::parse::<Gait>).transpose()?;
    let mut bundle = ModelBundle::load(&args.bundle, &Device::Cpu)?;
    if args.no_synonyms {
        bundle.synonyms = Default::default();
    }
    let seed = args.sampling.seed();
    let params = GenerationParams {
        sampling: args.sampling.params(),
        seed,
        samples: args.samples,
        max_new_tokens: args.max_new_tokens,
        min_new_tokens: args.min_new_tokens,
        best_of: args.best_of,
        split_clauses: args.split_clauses,
    };
    let need = |what: &str| anyhow::anyhow!("task {task} needs {what}");
    let text = || args.text.clone().ok_or_else(|| need("--text"));
    let (samples, read) = match task {
        Task::Robot => {
            run::<_, wire::RobotSample>(&bundle, TaskRequest::robot(text()?, gait, params), &args)?
        }
        Task::Goal => {
            let request =
                TaskRequest::goal(goal(&args)?, params).replanning_every(args.replan_tokens);
            run::<_, wire::RobotSample>(&bundle, request, &args)?
        }
        Task::Human => {
            run::<_, wire::HumanSample>(&bundle, TaskRequest::human(text()?, params), &args)?
        }
        Task::Answer => {
            run::<_, wire::HumanSample>(&bundle, TaskRequest::answer(text()?, params), &args)?
        }
        Task::CaptionHuman | Task::CaptionRobot => {
            let motion = motion_input(task, &args)?;
            run::<_, wire::CaptionSample>(&bundle, TaskRequest::caption(motion, params), &args)?
        }
    };
    print_json(&json!({
        "task": task,
        "seed": seed,
        "replaced_words": read.replaced_words,
        "clauses": read.clauses,
        "best_of": read.best_of,
        "samples": samples,
    }))
}

/// How a request's input was read: words read as synonyms, the clauses a text was answered
/// as, the candidates drawn per sample (best_of as held).
struct ReadAs {
    replaced_words: Vec<wire::ReplacedWord>,
    clauses: Vec<String>,
    best_of: usize,
}

/// Runs a request and converts its samples to the API's JSON form; also gives how its input
/// was read.
fn run<T: TaskOutput, W: From<T> + serde::Serialize>(
    bundle: &ModelBundle,
    request: TaskRequest<T>,
    args: &GenerateArgs,
) -> anyhow::Result<(serde_json::Value, ReadAs)> {
    let report = run_generation(bundle, request, args.include_features)?;
    let stats = report.stats;
    let read = ReadAs {
        replaced_words: stats
            .replaced_words
            .iter()
            .map(wire::ReplacedWord::from)
            .collect(),
        clauses: stats.clauses,
        best_of: stats.best_of,
    };
    let samples: Vec<W> = report.samples.into_iter().map(W::from).collect();
    Ok((serde_json::to_value(samples)?, read))
}

fn goal(args: &GenerateArgs) -> anyhow::Result<Goal> {
    Ok(match (&args.goal, args.goal_cell) {
        (Some(xy), None) => {
            let [x, y] = xy[..] else {
                bail!("--goal takes X,Y")
            };
            Goal::Point { x, y }
        }
        (None, Some(cell)) => Goal::Cell(cell),
        _ => bail!("task goal needs exactly one of --goal X,Y or --goal-cell"),
    })
}

fn motion_input(task: Task, args: &GenerateArgs) -> anyhow::Result<MotionInput> {
    let need = |what: &str| anyhow::anyhow!("task {task} needs {what}");
    let human = task == Task::CaptionHuman;
    let motion = match (&args.codes, &args.features, &args.joints) {
        (Some(codes), None, None) => {
            let codes = codes.clone();
            if human {
                MotionInput::HumanCodes(codes)
            } else {
                MotionInput::RobotCodes(codes)
            }
        }
        (None, Some(path), None) => {
            let flat = read_npy_f32(path, 2)?.flatten_all()?.to_vec1::<f32>()?;
            if human {
                MotionInput::HumanFeatures(flat)
            } else {
                MotionInput::RobotVelocities(robot::velocities_from_flat(&flat)?)
            }
        }
        (None, None, Some(path)) if human => {
            let x = read_npy_f32(path, 3)?;
            if x.dims()[1..] != [human::JOINT_COUNT, 3] {
                bail!(
                    "{}: expected shape [T, 22, 3], got {:?}",
                    path.display(),
                    x.dims()
                );
            }
            let poses: Vec<Pose> = x
                .to_vec3::<f32>()?
                .into_iter()
                .map(|frame| std::array::from_fn(|j| [frame[j][0], frame[j][1], frame[j][2]]))
                .collect();
            MotionInput::HumanJoints(poses)
        }
        _ => {
            return Err(need(if human {
                "exactly one of --codes, --features or --joints"
            } else {
                "exactly one of --codes or --features (velocities)"
            }))
        }
    };
    Ok(motion)
}
