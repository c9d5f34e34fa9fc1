//! Fault injection for tests: a panic in one phase of the model thread, on the request with a
//! given seed. Compiled in only for tests and with the `fault-injection` feature (which the
//! workspace's test builds turn on); a release build has no hook.
//!
//! A server reads its plan from `MOTIONGLOT_FAULT=<phase>:<seed>` at start, e.g. `step:666`.

/// Where the model thread panics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Building the request's sequences (and encoding its motion).
    Admit,
    /// The batched decode step, and the request's own retry.
    Step,
    /// Streaming the request's tokens and motion chunks.
    Stream,
    /// Decoding and building the request's answer.
    Finish,
    /// The model thread's own bookkeeping, outside every request's guard: the engine stops.
    Loop,
}

#[cfg(any(test, feature = "fault-injection"))]
mod plan {
    use super::Phase;
    use std::sync::Mutex;

    static PLAN: Mutex<Option<(Phase, u64)>> = Mutex::new(None);

    pub fn set(plan: Option<(Phase, u64)>) {
        *PLAN.lock().unwrap_or_else(|e| e.into_inner()) = plan;
    }

    pub fn get() -> Option<(Phase, u64)> {
        *PLAN.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn parse(text: &str) -> Option<(Phase, u64)> {
        let (phase, seed) = text.split_once(':')?;
        let phase = match phase {
            "admit" => Phase::Admit,
            "step" => Phase::Step,
            "stream" => Phase::Stream,
            "finish" => Phase::Finish,
            "loop" => Phase::Loop,
            _ => return None,
        };
        Some((phase, seed.parse().ok()?))
    }
}

/// Installs a plan (None: no fault).
#[cfg(any(test, feature = "fault-injection"))]
pub fn inject(plan: Option<(Phase, u64)>) {
    plan::set(plan);
}

/// Reads `MOTIONGLOT_FAULT`, if set.
pub(crate) fn from_environment() {
    #[cfg(any(test, feature = "fault-injection"))]
    if let Some(plan) = std::env::var("MOTIONGLOT_FAULT")
        .ok()
        .and_then(|v| plan::parse(&v))
    {
        plan::set(Some(plan));
    }
}

/// Panics if the plan names `phase` and one of `seeds`.
#[cfg_attr(not(any(test, feature = "fault-injection")), allow(unused_variables))]
pub(crate) fn trip(phase: Phase, seeds: impl IntoIterator<Item = u64>) {
    #[cfg(any(test, feature = "fault-injection"))]
    if let Some((planned, seed)) = plan::get() {
        if planned == phase && seeds.into_iter().any(|s| s == seed) {
            panic!("injected fault: {phase:?} on seed {seed}");
        }
    }
}
