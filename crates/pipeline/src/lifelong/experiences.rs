//! An in-memory book of places and their experiences: the reference for the SQL adapter's
//! `places`/`experiences` tables, used by the tests and the growth harness.

use std::collections::{BTreeMap, HashMap};

use super::novelty::{Experience, ExperienceId, NoveltyDecision};
use super::place::PlaceKey;
use crate::model::KeyframeId;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExperienceBook {
    places: BTreeMap<PlaceKey, Vec<Experience>>,
    visits: HashMap<ExperienceId, u64>,
    next_id: u64,
}

impl ExperienceBook {
    pub fn new() -> ExperienceBook {
        ExperienceBook::default()
    }

    /// The stored experiences of `place`, oldest first (empty for a place never seen).
    pub fn experiences_at(&self, place: &PlaceKey) -> &[Experience] {
        self.places.get(place).map_or(&[], Vec::as_slice)
    }

    pub fn place_count(&self) -> usize {
        self.places.len()
    }

    pub fn experience_count(&self) -> usize {
        self.places.values().map(Vec::len).sum()
    }

    /// Experiences per place, in place order (input for [`super::stats::experiences_per_place`]).
    pub fn experiences_per_place(&self) -> impl Iterator<Item = u32> + '_ {
        self.places.values().map(|e| e.len() as u32)
    }

    /// Verified visits recorded for an experience (revisits and extensions).
    pub fn visits(&self, experience: ExperienceId) -> u64 {
        self.visits.get(&experience).copied().unwrap_or(0)
    }

    /// Record the gate's decision for `kf` at `place`. Returns the experience the keyframe now
    /// belongs to, or `None` for a revisit (the keyframe is not stored).
    pub fn record(
        &mut self,
        place: PlaceKey,
        kf: KeyframeId,
        decision: &NoveltyDecision,
    ) -> Option<ExperienceId> {
        match decision {
            NoveltyDecision::NewPlace | NoveltyDecision::NewExperience { .. } => {
                let id = ExperienceId(self.next_id);
                self.next_id += 1;
                self.places.entry(place).or_default().push(Experience { id, keyframes: vec![kf] });
                Some(id)
            }
            NoveltyDecision::Extend { experience, .. } => {
                *self.visits.entry(*experience).or_insert(0) += 1;
                let found = self
                    .places
                    .get_mut(&place)
                    .and_then(|es| es.iter_mut().find(|e| e.id == *experience));
                found.map(|e| {
                    e.keyframes.push(kf);
                    e.id
                })
            }
            NoveltyDecision::Revisit { experience, .. } => {
                *self.visits.entry(*experience).or_insert(0) += 1;
                None
            }
        }
    }

    /// Forget a keyframe that was culled or deleted; an experience left without keyframes is
    /// dropped, and a place left without experiences too.
    pub fn remove_keyframe(&mut self, place: &PlaceKey, kf: KeyframeId) {
        let Some(experiences) = self.places.get_mut(place) else {
            return;
        };
        for e in experiences.iter_mut() {
            e.keyframes.retain(|&k| k != kf);
        }
        experiences.retain(|e| !e.keyframes.is_empty());
        if experiences.is_empty() {
            self.places.remove(place);
        }
    }
}
