//! The novelty gate over one session's keyframe sequence, as a state machine: what
//! [`NoveltyGate`] decides per keyframe plus the rules that need the sequence.
//!
//! - **Current stretch.** An experience of the uploading session that it added a keyframe to
//!   at most `own_stretch_seconds` before this one (by the keyframes' timestamps) verifies it
//!   without running the verifier and never drops it: consecutive keyframes at a place are one
//!   appearance by the session's own odometry. This is what a loop detector excludes (the
//!   recent, covisible stretch), and the only exclusion: an earlier pass of the same session
//!   is a revisit like any other session's, so a patrol that never ends its session stays
//!   bounded. Timestamps that do not increase make every own experience current.
//! - **Revisits.** An experience (another session's, or an earlier pass of this one) that
//!   verifies a keyframe and holds `keyframes_per_experience` keyframes drops it (a visit is
//!   recorded); one still short of them takes the keyframe.
//! - **Hysteresis.** Up to `max_bridged_misses` unverified keyframes right after one verified
//!   by session S's experience (S may be the uploading session's earlier pass) are treated as
//!   revisits of S's experience at their own place (bridged); one more starts a new
//!   experience. The state ([`GateLineage`]) carries over between batches, so decisions depend
//!   neither on batch size nor on a restart.
//! - **Sparse keyframes.** A keyframe with fewer than `sparse_below` keypoints is bridged
//!   without spending a miss (its miss is expected under either appearance).
//! - **Saturation.** A keyframe that would start an experience at a place holding
//!   `max_experiences_per_place` (0: no cap) is dropped.
//! - **Second chance.** Before a keyframe starts an experience, the caller may find it
//!   verified map-wide (a neighbouring place's experience of another session): a revisit.

use std::collections::HashMap;

use super::novelty::{
    Experience, ExperienceId, ExperienceVerifier, NoveltyDecision, NoveltyGate, Verification,
};
use super::place::PlaceKey;
use crate::model::{
    ExperienceSlot, GateLineage, KeyframeId, PlaceAssignment, Retirement, SessionId,
};

/// The sequence rules' parameters (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateRules {
    pub max_bridged_misses: usize,
    /// Keyframes with fewer keypoints are sparse.
    pub sparse_below: usize,
    /// 0: no cap.
    pub max_experiences_per_place: usize,
    /// How far back (keyframe timestamps, seconds) the session's current stretch reaches.
    pub own_stretch_seconds: f64,
}

impl GateRules {
    /// The current stretch: a robot crosses a 2 m place in a few seconds; an aisle's return
    /// pass faces the other way (another place), and a lap of a patrol takes minutes.
    pub const OWN_STRETCH_SECONDS: f64 = 30.0;

    /// Unverified keyframes in a row still taken as the same appearance (a verification gap at
    /// a turn or a cell edge).
    pub const MAX_BRIDGED_MISSES: usize = 2;

    /// Below `min_inliers / min_inlier_fraction` keypoints the pipeline's absolute inlier floor,
    /// not the inlier fraction, is the binding test: it asks such a keyframe for a larger share
    /// of its keypoints than any other must match, so its miss is no evidence of a change.
    /// Keypoints, not correspondences: a night keyframe has as many keypoints as a day one but
    /// few correspondences to a day experience, and *that* miss is what the gate exists to see.
    pub fn sparse_below(min_inliers: usize, min_inlier_fraction: f64) -> usize {
        if min_inlier_fraction > 0.0 {
            // `as` saturates: a tiny fraction makes every keyframe sparse, never wraps.
            (min_inliers as f64 / min_inlier_fraction).ceil() as usize
        } else {
            0
        }
    }
}

/// A stored (or batch-created) experience of a place and the session that created it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceExperience {
    pub experience: Experience,
    pub owner: SessionId,
    pub slot: ExperienceSlot,
    /// Timestamp of the owner's newest keyframe in it (`None`: unknown, never current).
    pub owner_last_seen: Option<f64>,
}

impl PlaceExperience {
    pub fn stored(
        experience: Experience,
        owner: SessionId,
        owner_last_seen: Option<f64>,
    ) -> PlaceExperience {
        let slot = ExperienceSlot::Existing(experience.id);
        PlaceExperience { experience, owner, slot, owner_last_seen }
    }

    /// Whether it is `session`'s current stretch for a keyframe stamped `timestamp`.
    pub fn is_current(&self, session: SessionId, timestamp: f64, stretch_seconds: f64) -> bool {
        self.owner_last_seen.is_some_and(|seen| {
            in_current_stretch(self.owner, seen, session, timestamp, stretch_seconds)
        })
    }

    /// Add `session`'s keyframe (placeholder) stamped `timestamp`.
    fn take(&mut self, kf: KeyframeId, session: SessionId, timestamp: f64) {
        self.experience.keyframes.push(kf);
        if self.owner == session {
            self.owner_last_seen =
                Some(self.owner_last_seen.map_or(timestamp, |t| t.max(timestamp)));
        }
    }
}

/// Whether something of session `owner` seen at `seen` is in `session`'s current stretch for a
/// keyframe stamped `timestamp` (a timestamp that does not increase counts as current).
pub fn in_current_stretch(
    owner: SessionId,
    seen: f64,
    session: SessionId,
    timestamp: f64,
    stretch_seconds: f64,
) -> bool {
    owner == session && timestamp - seen <= stretch_seconds
}

/// What the gate reads of one keyframe besides what the verifier reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateInput {
    /// `None`: unplaceable.
    pub place: Option<PlaceKey>,
    pub keypoints: usize,
    pub timestamp: f64,
}

/// What to do with one keyframe.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateStep {
    /// Store it, in this place and experience (`None`: the keyframe has no place).
    Store(Option<PlaceAssignment>),
    /// Do not store it (its client id is remembered as retired for this reason).
    Drop(Retirement),
}

/// Counters of a gated batch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GateCounts {
    /// Keyframes another session's experience verified (with inliers).
    pub verified: usize,
    /// New experiences turned into revisits by the second chance.
    pub map_wide: usize,
    /// Unverified keyframes bridged to the lineage's experience.
    pub bridged: usize,
    /// Of the bridged, the sparse ones (no miss spent).
    pub weak: usize,
}

/// What the batch's transaction writes besides the keyframes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GateOutcome {
    /// Places of the experiences the batch creates ([`ExperienceSlot::New`] indexes them).
    pub new_experiences: Vec<PlaceKey>,
    /// Stored experiences visited by a dropped revisit, one entry per visit.
    pub visits: Vec<ExperienceId>,
    /// The hysteresis state after the last keyframe.
    pub lineage: Option<GateLineage>,
    pub counts: GateCounts,
}

/// The gate over one session's keyframes, fed in upload order ([`SessionGate::step`]).
pub struct SessionGate {
    gate: NoveltyGate,
    rules: GateRules,
    session: SessionId,
    lineage: Option<GateLineage>,
    places: HashMap<PlaceKey, Vec<PlaceExperience>>,
    owners: HashMap<ExperienceId, SessionId>,
    outcome: GateOutcome,
    steps: usize,
}

/// Ids of experiences the batch creates, until its transaction stores them (never a stored id).
fn pending_id(n: usize) -> ExperienceId {
    ExperienceId(u64::MAX - n as u64)
}

fn is_pending(id: ExperienceId) -> bool {
    id.0 >= u64::MAX / 2
}

impl SessionGate {
    /// `stored`: the stored experiences of the places the batch's keyframes are at; `carried`:
    /// the session's lineage after its previous batch.
    pub fn new(
        gate: NoveltyGate,
        rules: GateRules,
        session: SessionId,
        carried: Option<GateLineage>,
        stored: HashMap<PlaceKey, Vec<PlaceExperience>>,
    ) -> SessionGate {
        let owners = stored.values().flatten().map(|e| (e.experience.id, e.owner)).collect();
        SessionGate {
            gate,
            rules,
            session,
            lineage: carried,
            places: stored,
            owners,
            outcome: GateOutcome::default(),
            steps: 0,
        }
    }

    /// The experiences known at `place` now (stored, and created or extended by this batch).
    pub fn experiences(&self, place: &PlaceKey) -> &[PlaceExperience] {
        self.places.get(place).map_or(&[], Vec::as_slice)
    }

    /// Decide for the next keyframe; `verifier` checks it against an experience outside the
    /// session's current stretch, `second_chance` is asked only when it would start an
    /// experience.
    pub fn step<K: ?Sized, V: ExperienceVerifier<K>>(
        &mut self,
        input: GateInput,
        verifier: &V,
        keyframe: &K,
        second_chance: impl FnOnce() -> Option<(ExperienceId, Verification)>,
    ) -> Result<GateStep, V::Error> {
        // Batch keyframes have no ids yet: experiences hold them as negative placeholders.
        let placeholder = KeyframeId(-(self.steps as i64) - 1);
        self.steps += 1;
        let GateInput { place, keypoints, timestamp } = input;
        let Some(place) = place else {
            self.lineage = None;
            return Ok(GateStep::Store(None));
        };
        let session = self.session;
        let stretch = self.rules.own_stretch_seconds;
        let list = self.places.entry(place).or_default();
        let current: Vec<ExperienceId> = (list.iter())
            .filter(|e| e.is_current(session, timestamp, stretch))
            .map(|e| e.experience.id)
            .collect();
        // The current stretch's experiences first: they verify without running the verifier.
        list.sort_by_key(|e| !current.contains(&e.experience.id));
        let plain: Vec<Experience> = list.iter().map(|e| e.experience.clone()).collect();
        let own = CurrentFirst { current: &current, inner: verifier };
        let mut decision = self.gate.decide(&plain, &own, keyframe)?;
        if decision.adds_experience()
            && let Some((experience, verification)) = second_chance()
        {
            self.outcome.counts.map_wide += 1;
            decision = NoveltyDecision::Revisit { experience, verification };
        }
        let previous = self.lineage.take();
        self.lineage = match &decision {
            // The same stretch goes on: neither a verification nor a miss.
            NoveltyDecision::Revisit { experience, .. }
            | NoveltyDecision::Extend { experience, .. }
                if current.contains(experience) =>
            {
                previous
            }
            NoveltyDecision::Revisit { experience, .. }
            | NoveltyDecision::Extend { experience, .. } => {
                self.owners.get(experience).map(|&owner| GateLineage { owner, misses: 0 })
            }
            _ => None,
        };
        let sparse = keypoints < self.rules.sparse_below;
        if let (NoveltyDecision::NewExperience { .. }, Some(GateLineage { owner, misses })) =
            (&decision, previous)
            && (sparse || misses < self.rules.max_bridged_misses)
            && let Some(e) =
                list.iter_mut().find(|e| e.owner == owner && !current.contains(&e.experience.id))
        {
            let misses = if sparse { misses } else { misses + 1 };
            self.lineage = Some(GateLineage { owner, misses });
            self.outcome.counts.bridged += 1;
            self.outcome.counts.weak += usize::from(sparse);
            // As a verified revisit: stored while the experience is short of keyframes,
            // dropped (a visit) once it has them — else every lap would add its misses.
            if e.experience.keyframes.len() < self.gate.policy().keyframes_per_experience {
                e.take(placeholder, session, timestamp);
                return Ok(GateStep::Store(Some(PlaceAssignment { place, experience: e.slot })));
            }
            if !is_pending(e.experience.id) {
                self.outcome.visits.push(e.experience.id);
            }
            return Ok(GateStep::Drop(Retirement::Revisit));
        }
        let slot = match decision {
            NoveltyDecision::NewExperience { .. }
                if self.rules.max_experiences_per_place > 0
                    && list.len() >= self.rules.max_experiences_per_place =>
            {
                return Ok(GateStep::Drop(Retirement::Saturated));
            }
            NoveltyDecision::NewPlace | NoveltyDecision::NewExperience { .. } => {
                let n = self.outcome.new_experiences.len();
                self.outcome.new_experiences.push(place);
                let id = pending_id(n);
                self.owners.insert(id, session);
                list.push(PlaceExperience {
                    experience: Experience { id, keyframes: vec![placeholder] },
                    owner: session,
                    slot: ExperienceSlot::New(n),
                    owner_last_seen: Some(timestamp),
                });
                ExperienceSlot::New(n)
            }
            NoveltyDecision::Extend { experience, verification } => {
                self.outcome.counts.verified += usize::from(verification.inliers > 0);
                join(list, experience, placeholder, session, timestamp)
            }
            // The current stretch never drops a session's keyframe.
            NoveltyDecision::Revisit { experience, .. } if current.contains(&experience) => {
                join(list, experience, placeholder, session, timestamp)
            }
            NoveltyDecision::Revisit { experience, verification } => {
                self.outcome.counts.verified += usize::from(verification.inliers > 0);
                if !is_pending(experience) {
                    self.outcome.visits.push(experience);
                }
                return Ok(GateStep::Drop(Retirement::Revisit));
            }
        };
        Ok(GateStep::Store(Some(PlaceAssignment { place, experience: slot })))
    }

    pub fn finish(mut self) -> GateOutcome {
        self.outcome.lineage = self.lineage;
        self.outcome
    }
}

/// Add the keyframe (placeholder) of `session`, stamped `timestamp`, to `experience` in `list`
/// and return its slot.
fn join(
    list: &mut [PlaceExperience],
    experience: ExperienceId,
    kf: KeyframeId,
    session: SessionId,
    timestamp: f64,
) -> ExperienceSlot {
    match list.iter_mut().find(|e| e.experience.id == experience) {
        Some(e) => {
            e.take(kf, session, timestamp);
            e.slot
        }
        None => ExperienceSlot::Existing(experience),
    }
}

/// The current-stretch rule in front of the caller's verifier.
struct CurrentFirst<'a, V> {
    current: &'a [ExperienceId],
    inner: &'a V,
}

impl<K: ?Sized, V: ExperienceVerifier<K>> ExperienceVerifier<K> for CurrentFirst<'_, V> {
    type Error = V::Error;

    fn verifies(&self, keyframe: &K, experience: &Experience) -> Result<Verification, V::Error> {
        if self.current.contains(&experience.id) {
            return Ok(Verification { verified: true, inliers: 0, false_accept_probability: 0.0 });
        }
        self.inner.verifies(keyframe, experience)
    }
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;
    use std::collections::HashSet;

    use super::*;
    use crate::lifelong::NoveltyPolicy;

    const ME: SessionId = SessionId(1);
    const OTHER: SessionId = SessionId(2);

    fn place(x: i32) -> PlaceKey {
        PlaceKey { cell_x: x, cell_y: 0, heading_bin: 0 }
    }

    /// The keyframe under test: which experiences would verify it.
    struct Probe(HashSet<u64>);

    fn sees(ids: &[u64]) -> Probe {
        Probe(ids.iter().copied().collect())
    }

    /// Verifies a probe against the experiences it lists; counts its calls.
    #[derive(Default)]
    struct Oracle {
        calls: Cell<usize>,
    }

    impl ExperienceVerifier<Probe> for Oracle {
        type Error = std::convert::Infallible;
        fn verifies(&self, p: &Probe, e: &Experience) -> Result<Verification, Self::Error> {
            self.calls.set(self.calls.get() + 1);
            let verified = p.0.contains(&e.id.0);
            Ok(Verification {
                verified,
                inliers: if verified { 40 } else { 3 },
                false_accept_probability: if verified { 1e-9 } else { 0.5 },
            })
        }
    }

    fn rules() -> GateRules {
        GateRules {
            max_bridged_misses: GateRules::MAX_BRIDGED_MISSES,
            sparse_below: 150,
            max_experiences_per_place: 0,
            own_stretch_seconds: GateRules::OWN_STRETCH_SECONDS,
        }
    }

    /// Session OTHER's experience `id` (with `keyframes` keyframes) at each of `xs`.
    fn others(xs: &[(i32, u64, usize)]) -> HashMap<PlaceKey, Vec<PlaceExperience>> {
        let mut out: HashMap<PlaceKey, Vec<PlaceExperience>> = HashMap::new();
        for &(x, id, keyframes) in xs {
            let kfs = (0..keyframes as i64).map(|k| KeyframeId(id as i64 * 100 + k)).collect();
            let e = Experience { id: ExperienceId(id), keyframes: kfs };
            out.entry(place(x)).or_default().push(PlaceExperience::stored(e, OTHER, None));
        }
        out
    }

    fn gate(
        rules: GateRules,
        carried: Option<GateLineage>,
        stored: HashMap<PlaceKey, Vec<PlaceExperience>>,
    ) -> SessionGate {
        SessionGate::new(NoveltyGate::default(), rules, ME, carried, stored)
    }

    /// A gate whose experiences keep `keyframes_per_experience` keyframes.
    fn gate_keeping(
        keyframes_per_experience: usize,
        stored: HashMap<PlaceKey, Vec<PlaceExperience>>,
    ) -> SessionGate {
        let policy = NoveltyPolicy { keyframes_per_experience, ..NoveltyPolicy::default() };
        let Ok(novelty) = NoveltyGate::new(policy) else { panic!("a valid policy") };
        SessionGate::new(novelty, rules(), ME, None, stored)
    }

    fn at(x: Option<i32>, keypoints: usize, timestamp: f64) -> GateInput {
        GateInput { place: x.map(place), keypoints, timestamp }
    }

    /// One keyframe at place `x`, stamped 0 (every own experience stays current).
    fn step(g: &mut SessionGate, x: i32, keypoints: usize, probe: &Probe) -> GateStep {
        step_at(g, x, keypoints, 0.0, probe)
    }

    fn step_at(g: &mut SessionGate, x: i32, keypoints: usize, t: f64, probe: &Probe) -> GateStep {
        let Ok(s) = g.step(at(Some(x), keypoints, t), &Oracle::default(), probe, || None);
        s
    }

    fn new_slot(x: i32, n: usize) -> GateStep {
        GateStep::Store(Some(PlaceAssignment {
            place: place(x),
            experience: ExperienceSlot::New(n),
        }))
    }

    fn existing(x: i32, id: u64) -> GateStep {
        GateStep::Store(Some(PlaceAssignment {
            place: place(x),
            experience: ExperienceSlot::Existing(ExperienceId(id)),
        }))
    }

    const REVISIT: GateStep = GateStep::Drop(Retirement::Revisit);

    #[test]
    fn a_new_place_starts_an_experience_and_an_unplaced_keyframe_is_stored_bare() {
        let mut g = gate(rules(), None, HashMap::new());
        assert_eq!(step(&mut g, 0, 500, &sees(&[])), new_slot(0, 0));
        let Ok(s) = g.step(at(None, 500, 0.0), &Oracle::default(), &sees(&[]), || None);
        assert_eq!(s, GateStep::Store(None));
        assert_eq!(g.finish().new_experiences, vec![place(0)]);
    }

    #[test]
    fn the_sessions_own_experience_verifies_without_the_verifier_and_never_drops() {
        let mut g = gate(rules(), None, HashMap::new());
        assert_eq!(step(&mut g, 0, 500, &sees(&[])), new_slot(0, 0));
        let oracle = Oracle::default();
        // Its experience is full (1 keyframe) but its own: the keyframe joins it.
        let Ok(s) = g.step(at(Some(0), 500, 0.0), &oracle, &sees(&[]), || None);
        assert_eq!(s, new_slot(0, 0));
        assert_eq!(oracle.calls.get(), 0, "no verification against its own experience");
        assert_eq!(g.experiences(&place(0))[0].experience.keyframes.len(), 2);
        let out = g.finish();
        assert_eq!((out.visits.len(), out.lineage), (0, None));
    }

    /// This session's experience `id` at each `x`, its last keyframe stamped `seen`.
    fn mine(xs: &[(i32, u64)], seen: f64) -> HashMap<PlaceKey, Vec<PlaceExperience>> {
        let mut out: HashMap<PlaceKey, Vec<PlaceExperience>> = HashMap::new();
        for &(x, id) in xs {
            let e = Experience { id: ExperienceId(id), keyframes: vec![KeyframeId(id as i64)] };
            out.entry(place(x)).or_default().push(PlaceExperience::stored(e, ME, Some(seen)));
        }
        out
    }

    #[test]
    fn an_earlier_pass_of_the_session_is_a_revisit_and_its_current_stretch_is_not() {
        let stretch = GateRules::OWN_STRETCH_SECONDS;
        let mut g = gate(rules(), None, mine(&[(0, 7)], 0.0));
        let oracle = Oracle::default();
        let Ok(s) = g.step(at(Some(0), 500, stretch), &oracle, &sees(&[]), || None);
        assert_eq!(s, existing(0, 7), "within the stretch: joins, unverified");
        assert_eq!(oracle.calls.get(), 0);
        // The join moved the stretch on: a lap later the pass is an earlier one.
        let lap = 2.0 * stretch + 1.0;
        assert_eq!(step_at(&mut g, 0, 500, lap, &sees(&[7])), REVISIT, "verified: dropped");
        let out = g.finish();
        assert_eq!(out.visits, vec![ExperienceId(7)]);
        assert_eq!(out.lineage, Some(GateLineage { owner: ME, misses: 0 }));

        // Unverified a lap later: a new appearance, current from then on.
        let mut h = gate(rules(), None, mine(&[(0, 7)], 0.0));
        assert_eq!(step_at(&mut h, 0, 500, 100.0, &sees(&[])), new_slot(0, 0));
        assert_eq!(step_at(&mut h, 0, 500, 101.0, &sees(&[])), new_slot(0, 0));
        assert_eq!(h.experiences(&place(0)).len(), 2);
    }

    #[test]
    fn misses_after_an_earlier_pass_are_bridged_like_another_sessions() {
        let mut g = gate(rules(), None, mine(&[(0, 10), (1, 11), (2, 12), (3, 13)], 0.0));
        assert_eq!(step_at(&mut g, 0, 500, 300.0, &sees(&[10])), REVISIT);
        assert_eq!(step_at(&mut g, 1, 500, 301.0, &sees(&[])), REVISIT, "first miss: bridged");
        assert_eq!(step_at(&mut g, 2, 500, 302.0, &sees(&[])), REVISIT, "second miss: bridged");
        assert_eq!(step_at(&mut g, 3, 500, 303.0, &sees(&[])), new_slot(3, 0), "third: new");
        let out = g.finish();
        assert_eq!(out.counts.bridged, 2);
        assert_eq!(out.visits, vec![ExperienceId(10), ExperienceId(11), ExperienceId(12)]);
    }

    #[test]
    fn timestamps_that_do_not_increase_keep_the_own_experience_current() {
        let mut g = gate(rules(), None, mine(&[(0, 7)], 500.0));
        assert_eq!(step_at(&mut g, 0, 500, 100.0, &sees(&[])), existing(0, 7));
        let mut h = gate(rules(), None, mine(&[(0, 7)], 0.0));
        assert_eq!(step_at(&mut h, 0, 500, 0.0, &sees(&[])), existing(0, 7));
    }

    #[test]
    fn another_sessions_full_experience_drops_a_revisit_and_a_short_one_takes_it() {
        let mut g = gate(rules(), None, others(&[(0, 7, 1)]));
        assert_eq!(step(&mut g, 0, 500, &sees(&[7])), REVISIT);
        let mut h = gate_keeping(2, others(&[(0, 7, 1)]));
        assert_eq!(step(&mut h, 0, 500, &sees(&[7])), existing(0, 7));
        assert_eq!(step(&mut h, 0, 500, &sees(&[7])), REVISIT, "full after one more");
        let out = g.finish();
        assert_eq!(out.visits, vec![ExperienceId(7)]);
        assert_eq!(out.lineage, Some(GateLineage { owner: OTHER, misses: 0 }));
        assert_eq!(out.counts.verified, 1);
    }

    #[test]
    fn two_misses_after_a_verified_keyframe_are_bridged_and_the_third_starts_an_experience() {
        let mut g = gate(rules(), None, others(&[(0, 7, 1), (1, 8, 1), (2, 9, 1), (3, 10, 1)]));
        assert_eq!(step(&mut g, 0, 500, &sees(&[7])), REVISIT);
        assert_eq!(step(&mut g, 1, 500, &sees(&[])), REVISIT, "first miss: bridged");
        assert_eq!(step(&mut g, 2, 500, &sees(&[])), REVISIT, "second miss: bridged");
        assert_eq!(step(&mut g, 3, 500, &sees(&[])), new_slot(3, 0), "third: a new appearance");
        let out = g.finish();
        assert_eq!(out.counts.bridged, 2);
        assert_eq!(out.visits, vec![ExperienceId(7), ExperienceId(8), ExperienceId(9)]);
        assert_eq!(out.lineage, None);
    }

    #[test]
    fn sparse_keyframes_are_bridged_without_spending_a_miss() {
        let stored = others(&(0..8).map(|x| (x, 10 + x as u64, 1)).collect::<Vec<_>>());
        let mut g = gate(rules(), None, stored);
        assert_eq!(step(&mut g, 0, 500, &sees(&[10])), REVISIT);
        for x in 1..5 {
            assert_eq!(step(&mut g, x, 40, &sees(&[])), REVISIT, "sparse miss {x}");
        }
        assert_eq!(step(&mut g, 5, 500, &sees(&[])), REVISIT);
        assert_eq!(step(&mut g, 6, 500, &sees(&[])), REVISIT);
        assert_eq!(step(&mut g, 7, 500, &sees(&[])), new_slot(7, 0));
        let counts = g.finish().counts;
        assert_eq!((counts.bridged, counts.weak), (6, 4));
    }

    #[test]
    fn a_sparse_keyframe_never_starts_a_lineage() {
        let mut g = gate(rules(), None, others(&[(0, 7, 1)]));
        assert_eq!(step(&mut g, 0, 40, &sees(&[])), new_slot(0, 0));
    }

    #[test]
    fn bridging_needs_the_lineages_experience_at_the_keyframes_own_place() {
        // Place 1 has only a third session's experience: the miss starts an experience.
        let mut stored = others(&[(0, 7, 1)]);
        let e = Experience { id: ExperienceId(8), keyframes: vec![KeyframeId(800)] };
        stored.entry(place(1)).or_default().push(PlaceExperience::stored(e, SessionId(3), None));
        let mut g = gate(rules(), None, stored);
        assert_eq!(step(&mut g, 0, 500, &sees(&[7])), REVISIT);
        assert_eq!(step(&mut g, 1, 500, &sees(&[])), new_slot(1, 0));
    }

    #[test]
    fn the_lineage_carries_over_from_the_previous_batch() {
        let carried = Some(GateLineage { owner: OTHER, misses: 1 });
        let mut g = gate(rules(), carried, others(&[(0, 7, 1), (1, 8, 1)]));
        assert_eq!(step(&mut g, 0, 500, &sees(&[])), REVISIT, "its second miss");
        assert_eq!(step(&mut g, 1, 500, &sees(&[])), new_slot(1, 0), "its third");
        // The same keyframes with no carried lineage: the first miss already starts one.
        let mut h = gate(rules(), None, others(&[(0, 7, 1)]));
        assert_eq!(step(&mut h, 0, 500, &sees(&[])), new_slot(0, 0));
    }

    #[test]
    fn a_saturated_place_drops_what_would_start_an_experience() {
        let capped = GateRules { max_experiences_per_place: 2, ..rules() };
        let mut g = gate(capped, None, others(&[(0, 7, 1), (0, 8, 1)]));
        assert_eq!(step(&mut g, 0, 500, &sees(&[])), GateStep::Drop(Retirement::Saturated));
        let mut h = gate(capped, None, others(&[(0, 7, 1)]));
        assert_eq!(step(&mut h, 0, 500, &sees(&[])), new_slot(0, 0));
    }

    #[test]
    fn the_second_chance_turns_a_new_experience_into_a_revisit() {
        let mut g = gate(rules(), None, others(&[(0, 7, 1)]));
        let asked = Cell::new(0);
        let chance = || {
            asked.set(asked.get() + 1);
            Some((
                ExperienceId(9),
                Verification { verified: true, inliers: 30, false_accept_probability: 1e-7 },
            ))
        };
        let Ok(s) = g.step(at(Some(0), 500, 0.0), &Oracle::default(), &sees(&[7]), chance);
        assert_eq!((s, asked.get()), (REVISIT, 0), "not asked when the place verifies");
        let Ok(s) = g.step(at(Some(0), 500, 0.0), &Oracle::default(), &sees(&[]), chance);
        assert_eq!((s, asked.get()), (REVISIT, 1));
        let out = g.finish();
        assert_eq!(out.counts.map_wide, 1);
        assert_eq!(out.visits, vec![ExperienceId(7), ExperienceId(9)]);
        // The answering experience's owner is unknown here: no lineage to bridge with.
        assert_eq!(out.lineage, None);
    }

    #[test]
    fn sparse_threshold_is_the_floor_over_the_fraction() {
        assert_eq!(GateRules::sparse_below(15, 0.10), 150);
        // 15 / 0.3 lands a hair above 50 in floating point: 49 keypoints are sparse either way.
        assert!(GateRules::sparse_below(15, 0.3) > 49);
        assert_eq!(GateRules::sparse_below(15, 0.0), 0, "no fraction rule: nothing is sparse");
    }
}
