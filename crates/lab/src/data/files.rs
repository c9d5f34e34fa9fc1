//! Reading and writing dataset splits: per set and split one JSONL file of sample records and
//! one safetensors file of their motions (layout in the module documentation of `data`).

use std::collections::HashMap;
use std::fs::{self, File};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use motionglot_core::motion::human::FEATURE_DIM;
use motionglot_core::motion::robot::{velocities_from_flat, velocities_to_flat, VELOCITY_DIM};

use super::goal::GoalSample;
use super::human_set::HumanSample;
use super::questions::QuestionSample;
use super::robot_set::RobotSample;
use super::splits::Split;
use super::DataError;

/// Tensor names inside each split's safetensors file.
pub const MOTION_TENSOR: &str = "motion";
pub const OFFSETS_TENSOR: &str = "offsets";

/// The four sets of a dataset, each in its own directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SetKind {
    Robot,
    Goal,
    Human,
    Questions,
}

impl SetKind {
    pub const ALL: [SetKind; 4] = [
        SetKind::Robot,
        SetKind::Goal,
        SetKind::Human,
        SetKind::Questions,
    ];

    pub fn dir_name(self) -> &'static str {
        match self {
            SetKind::Robot => "robot",
            SetKind::Goal => "goal",
            SetKind::Human => "human",
            SetKind::Questions => "questions",
        }
    }

    /// Numbers per motion frame: 3 body velocities or 263 HumanML3D features.
    pub fn motion_dim(self) -> usize {
        match self {
            SetKind::Robot | SetKind::Goal => VELOCITY_DIM,
            SetKind::Human | SetKind::Questions => FEATURE_DIM,
        }
    }
}

/// A sample type with a JSONL record and a motion stored beside it.
pub trait StoredSample: Serialize + DeserializeOwned {
    const KIND: SetKind;
    fn frames(&self) -> usize;
    /// Appends the motion, `frames * KIND.motion_dim()` values, row-major.
    fn append_motion(&self, out: &mut Vec<f32>);
    /// Attaches a motion read back from disk (`frames * KIND.motion_dim()` values).
    fn attach_motion(&mut self, values: &[f32]);
}

impl StoredSample for RobotSample {
    const KIND: SetKind = SetKind::Robot;
    fn frames(&self) -> usize {
        self.frames
    }
    fn append_motion(&self, out: &mut Vec<f32>) {
        out.extend(velocities_to_flat(&self.velocities));
    }
    fn attach_motion(&mut self, values: &[f32]) {
        self.velocities = velocities_from_flat(values).unwrap_or_default();
    }
}

impl StoredSample for GoalSample {
    const KIND: SetKind = SetKind::Goal;
    fn frames(&self) -> usize {
        self.frames
    }
    fn append_motion(&self, out: &mut Vec<f32>) {
        out.extend(velocities_to_flat(&self.velocities));
    }
    fn attach_motion(&mut self, values: &[f32]) {
        self.velocities = velocities_from_flat(values).unwrap_or_default();
    }
}

impl StoredSample for HumanSample {
    const KIND: SetKind = SetKind::Human;
    fn frames(&self) -> usize {
        self.frames
    }
    fn append_motion(&self, out: &mut Vec<f32>) {
        out.extend_from_slice(&self.features);
    }
    fn attach_motion(&mut self, values: &[f32]) {
        self.features = values.to_vec();
    }
}

impl StoredSample for QuestionSample {
    const KIND: SetKind = SetKind::Questions;
    fn frames(&self) -> usize {
        self.frames
    }
    fn append_motion(&self, out: &mut Vec<f32>) {
        out.extend_from_slice(&self.features);
    }
    fn attach_motion(&mut self, values: &[f32]) {
        self.features = values.to_vec();
    }
}

/// The samples of one split of one set, as read back by [`load_split`].
#[derive(Debug, Clone, PartialEq)]
pub enum LoadedSplit {
    Robot(Vec<RobotSample>),
    Goal(Vec<GoalSample>),
    Human(Vec<HumanSample>),
    Questions(Vec<QuestionSample>),
}

impl LoadedSplit {
    pub fn len(&self) -> usize {
        match self {
            LoadedSplit::Robot(s) => s.len(),
            LoadedSplit::Goal(s) => s.len(),
            LoadedSplit::Human(s) => s.len(),
            LoadedSplit::Questions(s) => s.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

pub fn split_paths(dataset: &Path, kind: SetKind, split: Split) -> (PathBuf, PathBuf) {
    let dir = dataset.join(kind.dir_name());
    (
        dir.join(format!("{split}.jsonl")),
        dir.join(format!("{split}.safetensors")),
    )
}

/// Reads one split of one set of a dataset written by [`super::build_dataset`].
pub fn load_split(dataset: &Path, kind: SetKind, split: Split) -> Result<LoadedSplit, DataError> {
    Ok(match kind {
        SetKind::Robot => LoadedSplit::Robot(load_samples(dataset, split)?),
        SetKind::Goal => LoadedSplit::Goal(load_samples(dataset, split)?),
        SetKind::Human => LoadedSplit::Human(load_samples(dataset, split)?),
        SetKind::Questions => LoadedSplit::Questions(load_samples(dataset, split)?),
    })
}

/// Typed form of [`load_split`]: `load_samples::<HumanSample>(dir, Split::Train)`.
pub fn load_samples<T: StoredSample>(dataset: &Path, split: Split) -> Result<Vec<T>, DataError> {
    let (records, motions) = split_paths(dataset, T::KIND, split);
    let mut samples: Vec<T> = read_records(&records)?;
    let (motion, offsets) = read_motions(&motions, T::KIND.motion_dim())?;
    let bad = |message: String| DataError::Format {
        path: motions.clone(),
        message,
    };
    if offsets.len() != samples.len() + 1 {
        return Err(bad(format!(
            "{} offsets for {} records in {}",
            offsets.len(),
            samples.len(),
            records.display()
        )));
    }
    let dim = T::KIND.motion_dim();
    for (index, (sample, range)) in samples.iter_mut().zip(offsets.windows(2)).enumerate() {
        let (start, end) = (range[0], range[1]);
        let rows = end.checked_sub(start).filter(|_| end * dim <= motion.len());
        if rows != Some(sample.frames()) {
            return Err(bad(format!(
                "record {index} has {} frames but offsets {start}..{end}",
                sample.frames()
            )));
        }
        sample.attach_motion(&motion[start * dim..end * dim]);
    }
    Ok(samples)
}

fn read_records<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>, DataError> {
    let file = File::open(path).map_err(|source| DataError::io(path, source))?;
    let mut records = Vec::new();
    for (number, line) in BufReader::new(file).lines().enumerate() {
        let line = line.map_err(|source| DataError::io(path, source))?;
        if line.trim().is_empty() {
            continue;
        }
        let record = serde_json::from_str(&line).map_err(|source| DataError::Json {
            path: path.to_owned(),
            line: number + 1,
            source,
        })?;
        records.push(record);
    }
    Ok(records)
}

/// The flat motion values and the row offsets (as indices) of a split.
fn read_motions(path: &Path, dim: usize) -> Result<(Vec<f32>, Vec<usize>), DataError> {
    let tensor_error = |source| DataError::Tensor {
        path: path.to_owned(),
        source,
    };
    let bad = |message: String| DataError::Format {
        path: path.to_owned(),
        message,
    };
    let tensors = candle_core::safetensors::load(path, &Device::Cpu).map_err(tensor_error)?;
    let (Some(motion), Some(offsets)) = (tensors.get(MOTION_TENSOR), tensors.get(OFFSETS_TENSOR))
    else {
        return Err(bad(format!(
            "needs tensors `{MOTION_TENSOR}` and `{OFFSETS_TENSOR}`"
        )));
    };
    match motion.dims() {
        [_, d] if *d == dim => {}
        dims => {
            return Err(bad(format!(
                "motion has shape {dims:?}, expected [rows, {dim}]"
            )))
        }
    }
    let rows = motion.dims()[0];
    let values = motion
        .to_dtype(DType::F32)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(tensor_error)?;
    let offsets = offsets
        .to_dtype(DType::I64)
        .and_then(|t| t.flatten_all())
        .and_then(|t| t.to_vec1::<i64>())
        .map_err(tensor_error)?;
    let offsets: Vec<usize> = offsets
        .into_iter()
        .map(|o| usize::try_from(o).ok().filter(|&o| o <= rows))
        .collect::<Option<_>>()
        .ok_or_else(|| bad("offsets must lie in 0..=rows".to_owned()))?;
    let ordered = offsets.first() == Some(&0)
        && offsets.last() == Some(&rows)
        && offsets.windows(2).all(|w| w[0] <= w[1]);
    if !ordered {
        return Err(bad("offsets must rise from 0 to the row count".to_owned()));
    }
    Ok((values, offsets))
}

/// Writes one split of one set; returns the two files written.
pub(crate) fn write_split<T: StoredSample>(
    dataset: &Path,
    split: Split,
    samples: &[T],
) -> Result<[PathBuf; 2], DataError> {
    let (records, motions) = split_paths(dataset, T::KIND, split);
    if let Some(dir) = records.parent() {
        fs::create_dir_all(dir).map_err(|source| DataError::io(dir, source))?;
    }
    write_records(&records, samples)?;
    write_motions(&motions, samples)?;
    Ok([records, motions])
}

/// Writes `samples` as JSON lines (one record per line), the format of a split's `.jsonl`.
pub fn write_records<T: Serialize>(path: &Path, samples: &[T]) -> Result<(), DataError> {
    let file = File::create(path).map_err(|source| DataError::io(path, source))?;
    let mut out = BufWriter::new(file);
    for (number, sample) in samples.iter().enumerate() {
        serde_json::to_writer(&mut out, sample).map_err(|source| DataError::Json {
            path: path.to_owned(),
            line: number + 1,
            source,
        })?;
        out.write_all(b"\n")
            .map_err(|source| DataError::io(path, source))?;
    }
    out.flush().map_err(|source| DataError::io(path, source))
}

fn write_motions<T: StoredSample>(path: &Path, samples: &[T]) -> Result<(), DataError> {
    let dim = T::KIND.motion_dim();
    let rows: usize = samples.iter().map(StoredSample::frames).sum();
    let mut values = Vec::with_capacity(rows * dim);
    let mut offsets = Vec::with_capacity(samples.len() + 1);
    offsets.push(0i64);
    for sample in samples {
        sample.append_motion(&mut values);
        offsets.push((values.len() / dim) as i64);
    }
    if values.len() != rows * dim {
        return Err(DataError::Format {
            path: path.to_owned(),
            message: format!(
                "motions hold {} values, frames say {}",
                values.len(),
                rows * dim
            ),
        });
    }
    let tensor_error = |source| DataError::Tensor {
        path: path.to_owned(),
        source,
    };
    let offsets_len = offsets.len();
    let tensors = HashMap::from([
        (
            MOTION_TENSOR,
            Tensor::from_vec(values, (rows, dim), &Device::Cpu).map_err(tensor_error)?,
        ),
        (
            OFFSETS_TENSOR,
            Tensor::from_vec(offsets, offsets_len, &Device::Cpu).map_err(tensor_error)?,
        ),
    ]);
    candle_core::safetensors::save(&tensors, path).map_err(tensor_error)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::human_set::generate_human_samples;
    use crate::data::robot_set::generate_robot_samples;

    #[test]
    fn splits_round_trip_through_files() {
        let dir = tempfile::tempdir().unwrap();
        let robot = generate_robot_samples(1, Split::Val, 12);
        write_split(dir.path(), Split::Val, &robot).unwrap();
        assert_eq!(
            load_split(dir.path(), SetKind::Robot, Split::Val).unwrap(),
            LoadedSplit::Robot(robot)
        );
        let human = generate_human_samples(1, Split::Test, 2).unwrap();
        write_split(dir.path(), Split::Test, &human).unwrap();
        assert_eq!(
            load_samples::<HumanSample>(dir.path(), Split::Test).unwrap(),
            human
        );
        let empty: Vec<HumanSample> = Vec::new();
        write_split(dir.path(), Split::Train, &empty).unwrap();
        assert!(load_split(dir.path(), SetKind::Human, Split::Train)
            .unwrap()
            .is_empty());
    }

    #[test]
    fn inconsistent_files_are_rejected_not_panicked_on() {
        let dir = tempfile::tempdir().unwrap();
        let robot = generate_robot_samples(1, Split::Train, 6);
        let [records, _] = write_split(dir.path(), Split::Train, &robot).unwrap();
        let text = fs::read_to_string(&records).unwrap();
        let first_line = text.lines().next().unwrap().to_owned();
        fs::write(&records, format!("{text}{first_line}\n")).unwrap();
        assert!(matches!(
            load_split(dir.path(), SetKind::Robot, Split::Train),
            Err(DataError::Format { .. })
        ));
        fs::write(&records, "{not json\n").unwrap();
        assert!(matches!(
            load_split(dir.path(), SetKind::Robot, Split::Train),
            Err(DataError::Json { line: 1, .. })
        ));
        assert!(matches!(
            load_split(dir.path(), SetKind::Goal, Split::Train),
            Err(DataError::Io { .. })
        ));
    }
}
