//! The task front-end shared by REST and gRPC: a domain request in, a typed result (or a live
//! submission) out, with admission, waiting, cancellation and error mapping in one place. The
//! two protocols are codecs around it.

use motionglot_core::engine::batcher::{Delivery, Engine, EngineStatus, Submission};
use motionglot_core::engine::output::TaskOutput;
use motionglot_core::engine::request::{GenerationParams, TaskRequest};
use motionglot_core::engine::sampling::SamplingParams;
use motionglot_core::model::bundle::ModelBundle;

use crate::error::ApiError;

/// A finished request as both protocols answer it.
#[derive(Debug)]
pub struct Finished<T> {
    pub id: u64,
    pub task: &'static str,
    pub seed: u64,
    pub report: motionglot_core::engine::batcher::Report<T>,
}

/// Generation options as clients give them: every field optional, defaults applied here.
#[derive(Debug, Clone, Copy, Default)]
pub struct ClientOptions {
    pub n: Option<usize>,
    pub seed: Option<u64>,
    pub max_tokens: Option<usize>,
    pub min_tokens: Option<usize>,
    pub temperature: Option<f32>,
    /// 0 keeps every token.
    pub top_k: Option<usize>,
    pub top_p: Option<f32>,
    pub greedy: bool,
    pub best_of: Option<usize>,
    pub split_clauses: Option<bool>,
}

impl ClientOptions {
    /// The engine's parameters; a missing seed is drawn at random (and echoed in the answer).
    pub fn params(self) -> GenerationParams {
        let defaults = SamplingParams::default();
        GenerationParams {
            sampling: SamplingParams {
                temperature: self.temperature.unwrap_or(defaults.temperature),
                top_k: match self.top_k {
                    Some(0) => None,
                    Some(k) => Some(k),
                    None => defaults.top_k,
                },
                top_p: self.top_p.unwrap_or(defaults.top_p),
                greedy: self.greedy,
            },
            seed: self.seed.unwrap_or_else(rand::random),
            samples: self.n.unwrap_or(1),
            max_new_tokens: self.max_tokens,
            min_new_tokens: self.min_tokens,
            best_of: self.best_of.unwrap_or(1),
            split_clauses: self.split_clauses,
        }
    }
}

#[derive(Clone)]
pub struct Frontend {
    engine: Engine,
}

impl Frontend {
    pub fn new(engine: Engine) -> Self {
        Self { engine }
    }

    pub fn bundle(&self) -> &ModelBundle {
        self.engine.bundle()
    }

    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    pub fn status(&self) -> EngineStatus {
        self.engine.status()
    }

    /// Queues a request; its events (progress, then the verdict) arrive on the submission.
    /// Dropping the submission cancels the request.
    pub fn submit<T: TaskOutput>(
        &self,
        request: TaskRequest<T>,
        delivery: Delivery,
    ) -> Result<Submission<T>, ApiError> {
        Ok(self.engine.submit(request, delivery)?)
    }

    /// Runs a request and waits for its samples. Dropping the future (the client went away)
    /// cancels the request at the next decode step.
    pub async fn run<T: TaskOutput>(
        &self,
        request: TaskRequest<T>,
        delivery: Delivery,
    ) -> Result<Finished<T>, ApiError> {
        let task = request.task().name();
        let submission = self.submit(request, delivery)?;
        let (id, seed) = (submission.id, submission.seed);
        let report = submission.wait().await?;
        Ok(Finished {
            id,
            task,
            seed,
            report,
        })
    }
}
