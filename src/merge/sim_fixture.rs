//! Merge inputs from the simulator (tests and the benchmark).

use std::collections::HashMap;

use super::error::FinderError;
use super::in_memory::InMemoryClosureFinder;
use super::input::{MergeInput, SessionRole};
use crate::features::Descriptor;
use crate::geometry::Camera;
use crate::model::SessionId;
use crate::reloc::RelocConfig;
use crate::sim::SimSession;
use crate::vocab::{TrainParams, Vocabulary, train};

/// A finder over the given simulated sessions plus the matching merge input (ground truth
/// included).
pub(crate) struct SimMerge {
    pub finder: InMemoryClosureFinder,
    pub input: MergeInput,
}

/// A vocabulary trained on one session's descriptors.
pub(crate) fn train_vocabulary(
    session: &SimSession,
    params: &TrainParams,
) -> Result<Vocabulary, FinderError> {
    let docs: Vec<&[Descriptor]> =
        session.keyframes.iter().map(|k| k.descriptors.as_slice()).collect();
    Ok(train(&docs, params)?)
}

pub(crate) fn sim_merge(
    sessions: &[(&SimSession, SessionId, SessionRole)],
    vocab: Vocabulary,
    reloc: RelocConfig,
    camera: Camera,
) -> Result<SimMerge, FinderError> {
    let mut finder = InMemoryClosureFinder::new(vocab, reloc, camera)?;
    let mut input = MergeInput { sessions: Vec::new(), ground_truth: Some(HashMap::new()) };
    for (sim, id, role) in sessions {
        let session = finder.add_sim_session(*id, sim, *role)?;
        if let Some(truth) = input.ground_truth.as_mut() {
            for (k, s) in session.keyframes.iter().zip(&sim.keyframes) {
                truth.insert(k.id, s.ground_truth);
            }
        }
        input.sessions.push(session);
    }
    Ok(SimMerge { finder, input })
}
