//! A tensor train as the session files store it (W-hat in `what.bin`, Y(t) in a snapshot),
//! and the check that brings it back.

use ergodic_engine::tt::{Core, TensorTrain, TtError};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why stored cores are not a tensor train.
#[derive(Debug, Error)]
pub enum TrainError {
    /// A core's entries do not fit its shape.
    #[error("core {index}: {error}")]
    Core {
        /// Which core, from 0.
        index: usize,
        /// The engine's check.
        error: TtError,
    },
    /// The cores are each well formed but do not make a train (no core, ranks that differ
    /// between neighbours).
    #[error("{0}")]
    Train(TtError),
}

/// A tensor train as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainData {
    /// Each core's ranks, mode size and entries.
    pub(super) cores: Vec<(u32, u32, u32, Vec<f64>)>,
}

impl TrainData {
    /// The cores of `tt`.
    pub fn of(tt: &TensorTrain) -> Self {
        Self {
            cores: tt
                .cores()
                .iter()
                .map(|c| {
                    (
                        c.r0() as u32,
                        c.n() as u32,
                        c.r1() as u32,
                        c.data().to_vec(),
                    )
                })
                .collect(),
        }
    }

    /// The train back (checked).
    pub fn train(self) -> Result<TensorTrain, TrainError> {
        let cores = self
            .cores
            .into_iter()
            .enumerate()
            .map(|(index, (a, n, b, data))| {
                Core::from_data(a as usize, n as usize, b as usize, data)
                    .map_err(|error| TrainError::Core { index, error })
            })
            .collect::<Result<Vec<_>, _>>()?;
        TensorTrain::from_cores(cores).map_err(TrainError::Train)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_train_round_trips_and_a_bad_core_is_named_by_its_index() {
        let tt = TensorTrain::zeros(&[2, 3]).unwrap();
        let back = TrainData::of(&tt).train().unwrap();
        assert_eq!(back.cores().len(), 2);
        let mut data = TrainData::of(&tt);
        data.cores[1].3.pop();
        match data.train() {
            Err(TrainError::Core { index: 1, error }) => {
                assert!(matches!(error, TtError::BadShape(_)), "{error}")
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            TrainData { cores: Vec::new() }.train(),
            Err(TrainError::Train(_))
        ));
    }
}
