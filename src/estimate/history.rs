//! Delayed-measurement buffer: a short history of filter snapshots and the events (input
//! samples and measurements) that produced them, so a measurement stamped in the past is
//! fused at its capture time and the later events are replayed up to now.
//!
//! Each node holds an event, its time and the filter core *after* applying it. Inserting an
//! event at time `t` restores the core of the last node at or before `t` (events with the
//! same time keep their delivery order), applies the new event, then re-applies every later
//! event in order, refreshing their snapshots. Applying the events in the same order from the
//! same snapshot performs the same arithmetic, so a delayed measurement gives exactly the
//! estimate it would have given on time.

use std::collections::VecDeque;

/// One event and the filter core after it.
#[derive(Debug, Clone)]
pub struct Node<C, E> {
    /// Time of the event, s.
    pub t_s: f64,
    /// The event (an input sample or a measurement).
    pub event: E,
    /// The filter core after applying the event.
    pub core: C,
}

/// Time-ordered event history.
#[derive(Debug, Clone)]
pub struct History<C, E> {
    nodes: VecDeque<Node<C, E>>,
}

impl<C: Clone, E> Default for History<C, E> {
    fn default() -> Self {
        Self::new()
    }
}

impl<C: Clone, E> History<C, E> {
    /// An empty history.
    pub fn new() -> Self {
        Self {
            nodes: VecDeque::new(),
        }
    }

    /// Number of events held.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// Whether no event is held.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Drops every event.
    pub fn clear(&mut self) {
        self.nodes.clear();
    }

    /// Time of the oldest snapshot (the earliest time an event can still be inserted at).
    pub(crate) fn oldest_s(&self) -> Option<f64> {
        self.nodes.front().map(|n| n.t_s)
    }

    /// Time of the newest event.
    pub(crate) fn newest_s(&self) -> Option<f64> {
        self.nodes.back().map(|n| n.t_s)
    }

    /// Number of stored events at or before `t_s`.
    pub(crate) fn count_at_or_before(&self, t_s: f64) -> usize {
        self.nodes.partition_point(|n| n.t_s <= t_s)
    }

    /// Appends an event that happened at or after every stored one.
    pub fn push(&mut self, t_s: f64, event: E, core: C) {
        debug_assert!(self.newest_s().is_none_or(|t| t <= t_s));
        self.nodes.push_back(Node { t_s, event, core });
    }

    /// Drops old nodes but keeps the newest one at or before `keep_from_s`, so an event at
    /// `keep_from_s` or later can still be inserted.
    pub(crate) fn prune(&mut self, keep_from_s: f64) {
        while self.nodes.len() >= 2 && self.nodes[1].t_s <= keep_from_s {
            self.nodes.pop_front();
        }
    }

    /// Inserts `event` at `t_s` (older than the newest event) and replays the later events.
    /// `apply(core, t, event, replay)` advances `core` to `t` and applies `event`; `replay`
    /// is false only for the inserted event. Returns the inserted event's outcome and the core
    /// after the last event, or `None` if `t_s` is older than the oldest snapshot.
    pub fn insert_and_replay<O>(
        &mut self,
        t_s: f64,
        event: E,
        mut apply: impl FnMut(&mut C, f64, &E, bool) -> O,
    ) -> Option<(O, C)> {
        let idx = self.nodes.partition_point(|n| n.t_s <= t_s);
        if idx == 0 {
            return None;
        }
        let mut core = self.nodes[idx - 1].core.clone();
        let outcome = apply(&mut core, t_s, &event, false);
        self.nodes.insert(
            idx,
            Node {
                t_s,
                event,
                core: core.clone(),
            },
        );
        for node in self.nodes.iter_mut().skip(idx + 1) {
            apply(&mut core, node.t_s, &node.event, true);
            node.core = core.clone();
        }
        Some((outcome, core))
    }
}

impl<C: Clone, E> History<C, E> {
    /// [`History::insert_and_replay`] with a lookahead: `apply(core, t, event, replay, next)`
    /// also gets the next later event for which `is_input` holds, with its time (the sample
    /// that closes the input interval an event falls in, once it is known).
    pub(crate) fn insert_and_replay_next<O>(
        &mut self,
        t_s: f64,
        event: E,
        is_input: impl Fn(&E) -> bool,
        mut apply: impl FnMut(&mut C, f64, &E, bool, Option<(&E, f64)>) -> O,
    ) -> Option<(O, C)> {
        let idx = self.nodes.partition_point(|n| n.t_s <= t_s);
        if idx == 0 {
            return None;
        }
        let core = self.nodes[idx - 1].core.clone();
        self.nodes.insert(idx, Node { t_s, event, core });
        let mut first = None;
        let core = self.replay_from(idx, is_input, |c, t, e, next| {
            let o = apply(c, t, e, first.is_some(), next);
            if first.is_none() {
                first = Some(o);
            }
        })?;
        first.map(|o| (o, core))
    }

    /// Re-applies the events from index `from` on (`from >= 1`), starting from the snapshot
    /// before it, with the lookahead of [`History::insert_and_replay_next`], and refreshes
    /// their snapshots. Returns the core after the last event.
    pub(crate) fn replay_from(
        &mut self,
        from: usize,
        is_input: impl Fn(&E) -> bool,
        mut apply: impl FnMut(&mut C, f64, &E, Option<(&E, f64)>),
    ) -> Option<C> {
        if from == 0 || from > self.nodes.len() {
            return None;
        }
        let n = self.nodes.len();
        let mut core = self.nodes[from - 1].core.clone();
        // `next`: the first input event after node `i`, found by one forward scan shared by
        // all nodes (no allocation: this runs for every sonar sample and delayed frame).
        let mut next = from;
        for i in from..n {
            if next <= i {
                next = i + 1;
                while next < n && !is_input(&self.nodes[next].event) {
                    next += 1;
                }
            }
            let ahead = self.nodes.get(next).map(|node| (&node.event, node.t_s));
            apply(&mut core, self.nodes[i].t_s, &self.nodes[i].event, ahead);
            self.nodes[i].core = core.clone();
        }
        Some(core)
    }

    /// Whether the event at index `i` satisfies `pred`.
    pub(crate) fn event_holds_at(&self, i: usize, pred: impl Fn(&E) -> bool) -> bool {
        self.nodes.get(i).is_some_and(|n| pred(&n.event))
    }

    /// Index of the newest event for which `pred` holds.
    pub(crate) fn last_index_where(&self, pred: impl Fn(&E) -> bool) -> Option<usize> {
        self.nodes.iter().rposition(|n| pred(&n.event))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A toy filter: the core is the running sum, events add their value.
    fn add(core: &mut f64, _t: f64, e: &f64, _replay: bool) -> f64 {
        *core += e;
        *core
    }

    #[test]
    fn insertion_replays_later_events() {
        let mut h: History<f64, f64> = History::new();
        let mut core = 0.0;
        for (t, e) in [(0.0, 1.0), (1.0, 2.0), (2.0, 4.0)] {
            add(&mut core, t, &e, false);
            h.push(t, e, core);
        }
        let (out, now) = h.insert_and_replay(1.5, 10.0, add).unwrap();
        assert_eq!(out, 13.0);
        assert_eq!(now, 17.0);
        assert_eq!(h.len(), 4);
        // Older than the oldest snapshot: refused.
        assert!(h.insert_and_replay(-1.0, 1.0, add).is_none());
    }

    /// The lookahead names the next later input event (here: the even values), and the
    /// replay reproduces the plain one's arithmetic.
    #[test]
    fn replay_with_lookahead_sees_the_next_input() {
        let mut h: History<f64, f64> = History::new();
        let mut core = 0.0;
        for (t, e) in [(0.0, 2.0), (1.0, 3.0), (2.0, 4.0), (3.0, 5.0)] {
            add(&mut core, t, &e, false);
            h.push(t, e, core);
        }
        let even = |e: &f64| *e % 2.0 == 0.0;
        let mut seen = Vec::new();
        let (out, now) = h
            .insert_and_replay_next(1.5, 7.0, even, |c, t, e, r, next| {
                seen.push((t, next.map(|(e, t)| (*e, t))));
                add(c, t, e, r)
            })
            .unwrap();
        assert_eq!((out, now), (12.0, 21.0));
        assert_eq!(
            seen,
            vec![(1.5, Some((4.0, 2.0))), (2.0, None), (3.0, None)]
        );
    }

    #[test]
    fn prune_keeps_a_base_snapshot() {
        let mut h: History<f64, f64> = History::new();
        for t in 0..10 {
            h.push(t as f64, 0.0, 0.0);
        }
        h.prune(4.5);
        assert_eq!(h.oldest_s(), Some(4.0));
        h.prune(100.0);
        assert_eq!(h.len(), 1);
    }
}
