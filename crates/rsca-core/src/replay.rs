//! FIFO replay buffer of transitions, each tagged with the difficulty at collection
//! (paper §6.3, App. E: the buffer's lag behind the environment carries the hysteresis).
//!
//! A fixed-capacity ring over flat `f32` arrays: pushing never allocates once built, and the
//! oldest transition is overwritten first. Index 0 is always the oldest stored transition.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Problems building or filling a buffer.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ReplayError {
    /// Capacity must be at least 1.
    #[error("replay capacity must be >= 1")]
    ZeroCapacity,
    /// A pushed vector had the wrong length.
    #[error("replay push: {what} has length {got}, expected {expected}")]
    Length {
        /// which field
        what: &'static str,
        /// length received
        got: usize,
        /// length expected
        expected: usize,
    },
}

/// One stored transition, borrowed from the buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitionRef<'a> {
    /// s_t
    pub obs: &'a [f32],
    /// a_t (see `spec` for the encoding)
    pub action: &'a [f32],
    /// s_{t+1}
    pub next_obs: &'a [f32],
    /// r_t as the environment reported it
    pub reward: f32,
    /// whether s_{t+1} was terminal
    pub terminated: bool,
    /// difficulty level when collected (App. E's tag)
    pub difficulty: f64,
}

/// The ring buffer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    next: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    difficulty: Vec<f64>,
    /// Lag-Aware Replay log-weights (see [`Replay::set_last_log_weight`]); 0 = uniform.
    log_weight: Vec<f32>,
    /// slot of the next write
    head: usize,
    len: usize,
    /// transitions ever pushed
    pushed: u64,
}

impl Replay {
    /// An empty buffer for `capacity` transitions of the given dimensions (all memory up front).
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<Self, ReplayError> {
        if capacity == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        Ok(Replay {
            capacity,
            obs_dim,
            act_dim,
            obs: vec![0.0; capacity * obs_dim],
            act: vec![0.0; capacity * act_dim],
            next: vec![0.0; capacity * obs_dim],
            reward: vec![0.0; capacity],
            terminated: vec![false; capacity],
            difficulty: vec![0.0; capacity],
            log_weight: vec![0.0; capacity],
            head: 0,
            len: 0,
            pushed: 0,
        })
    }

    /// Appends a transition, overwriting the oldest when full.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        reward: f32,
        terminated: bool,
        difficulty: f64,
    ) -> Result<(), ReplayError> {
        let check = |what, got: usize, expected| {
            if got == expected {
                Ok(())
            } else {
                Err(ReplayError::Length {
                    what,
                    got,
                    expected,
                })
            }
        };
        check("obs", obs.len(), self.obs_dim)?;
        check("action", action.len(), self.act_dim)?;
        check("next_obs", next_obs.len(), self.obs_dim)?;
        let i = self.head;
        let (o, a) = (self.obs_dim, self.act_dim);
        self.obs[i * o..(i + 1) * o].copy_from_slice(obs);
        self.act[i * a..(i + 1) * a].copy_from_slice(action);
        self.next[i * o..(i + 1) * o].copy_from_slice(next_obs);
        self.reward[i] = reward;
        self.terminated[i] = terminated;
        self.difficulty[i] = difficulty;
        self.log_weight[i] = 0.0;
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        self.pushed += 1;
        Ok(())
    }

    /// Appends a transition read from another buffer (its log-weight is not carried).
    pub fn push_ref(&mut self, t: TransitionRef<'_>) -> Result<(), ReplayError> {
        self.push(
            t.obs,
            t.action,
            t.next_obs,
            t.reward,
            t.terminated,
            t.difficulty,
        )
    }

    /// Appends every transition of `other`, oldest first (as [`Replay::push_ref`] each).
    pub fn extend_from(&mut self, other: &Replay) -> Result<(), ReplayError> {
        for t in (0..other.len()).filter_map(|i| other.get(i)) {
            self.push_ref(t)?;
        }
        Ok(())
    }

    /// Number of stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Checks the invariants a decoded buffer must hold (every array sized for `capacity`,
    /// `head` and `len` in range), so a buffer read from a file can never index out of bounds.
    pub fn check(&self) -> Result<(), ReplayError> {
        let c = self.capacity;
        let sizes = [
            ("obs", self.obs.len(), c * self.obs_dim),
            ("next", self.next.len(), c * self.obs_dim),
            ("act", self.act.len(), c * self.act_dim),
            ("reward", self.reward.len(), c),
            ("terminated", self.terminated.len(), c),
            ("difficulty", self.difficulty.len(), c),
            ("log_weight", self.log_weight.len(), c),
        ];
        if c == 0 {
            return Err(ReplayError::ZeroCapacity);
        }
        for (what, got, expected) in sizes {
            if got != expected {
                return Err(ReplayError::Length {
                    what,
                    got,
                    expected,
                });
            }
        }
        if self.head >= c || self.len > c || (self.pushed as u128) < self.len as u128 {
            return Err(ReplayError::Length {
                what: "head/len",
                got: self.head.max(self.len),
                expected: c,
            });
        }
        Ok(())
    }

    /// Maximum number of stored transitions.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Transitions pushed since creation (including overwritten ones).
    pub fn total_pushed(&self) -> u64 {
        self.pushed
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action dimension (as stored: Discrete = 1).
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    fn slot(&self, i: usize) -> usize {
        (self.head + self.capacity - self.len + i) % self.capacity
    }

    /// The `i`-th stored transition, 0 = oldest. `None` past the end.
    pub fn get(&self, i: usize) -> Option<TransitionRef<'_>> {
        if i >= self.len {
            return None;
        }
        let s = self.slot(i);
        let (o, a) = (self.obs_dim, self.act_dim);
        Some(TransitionRef {
            obs: &self.obs[s * o..(s + 1) * o],
            action: &self.act[s * a..(s + 1) * a],
            next_obs: &self.next[s * o..(s + 1) * o],
            reward: self.reward[s],
            terminated: self.terminated[s],
            difficulty: self.difficulty[s],
        })
    }

    /// Chronological indices of the most recent `n` transitions (fewer if not stored yet).
    pub fn recent(&self, n: usize) -> std::ops::Range<usize> {
        self.len - n.min(self.len)..self.len
    }

    /// Mean difficulty tag over the buffer (App. E's "buffer mean gravity"); `None` if empty.
    pub fn mean_difficulty(&self) -> Option<f64> {
        if self.len == 0 {
            return None;
        }
        let s: f64 = (0..self.len).map(|i| self.difficulty[self.slot(i)]).sum();
        Some(s / self.len as f64)
    }

    /// Sets the sampling log-weight of the most recently pushed transition (Lag-Aware Replay,
    /// App. C.2). Weights only matter relative to each other.
    pub fn set_last_log_weight(&mut self, log_weight: f32) {
        if self.len > 0 {
            let s = (self.head + self.capacity - 1) % self.capacity;
            self.log_weight[s] = log_weight;
        }
    }

    /// The sampling log-weight of the `i`-th stored transition (0 = oldest).
    pub fn log_weight(&self, i: usize) -> Option<f32> {
        (i < self.len).then(|| self.log_weight[self.slot(i)])
    }

    /// A new buffer holding copies of the most recent `n` transitions (with their weights), for
    /// training on another thread.
    pub fn recent_copy(&self, n: usize) -> Replay {
        let range = self.recent(n);
        let mut r = Replay {
            capacity: range.len().max(1),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            obs: Vec::with_capacity(range.len() * self.obs_dim),
            act: Vec::with_capacity(range.len() * self.act_dim),
            next: Vec::with_capacity(range.len() * self.obs_dim),
            reward: Vec::with_capacity(range.len()),
            terminated: Vec::with_capacity(range.len()),
            difficulty: Vec::with_capacity(range.len()),
            log_weight: Vec::with_capacity(range.len()),
            head: 0,
            len: range.len(),
            pushed: range.len() as u64,
        };
        for i in range {
            let s = self.slot(i);
            let (o, a) = (self.obs_dim, self.act_dim);
            r.obs.extend_from_slice(&self.obs[s * o..(s + 1) * o]);
            r.act.extend_from_slice(&self.act[s * a..(s + 1) * a]);
            r.next.extend_from_slice(&self.next[s * o..(s + 1) * o]);
            r.reward.push(self.reward[s]);
            r.terminated.push(self.terminated[s]);
            r.difficulty.push(self.difficulty[s]);
            r.log_weight.push(self.log_weight[s]);
        }
        if r.len == 0 {
            // Keep the one-slot invariant of an empty buffer.
            r.obs.resize(r.obs_dim, 0.0);
            r.act.resize(r.act_dim, 0.0);
            r.next.resize(r.obs_dim, 0.0);
            r.reward.push(0.0);
            r.terminated.push(false);
            r.difficulty.push(0.0);
            r.log_weight.push(0.0);
        }
        r
    }

    /// Removes everything (capacity kept).
    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn fifo_overwrites_oldest() {
        let mut r = Replay::new(3, 1, 1).unwrap();
        for i in 0..5 {
            let x = i as f32;
            r.push(&[x], &[0.0], &[x + 1.0], 1.0, false, i as f64)
                .unwrap();
        }
        assert_eq!(r.len(), 3);
        let firsts: Vec<f32> = (0..3).map(|i| r.get(i).unwrap().obs[0]).collect();
        assert_eq!(firsts, vec![2.0, 3.0, 4.0]);
        assert_eq!(r.mean_difficulty(), Some(3.0));
        assert_eq!(r.recent(2), 1..3);
        assert!(r.get(3).is_none());
        assert_eq!(r.total_pushed(), 5);
    }

    #[test]
    fn extend_from_appends_oldest_first_and_checks_shapes() {
        let mut src = Replay::new(3, 1, 1).unwrap();
        for i in 0..5 {
            let x = i as f32;
            src.push(&[x], &[x], &[x + 1.0], x, i == 4, i as f64)
                .unwrap();
        }
        let mut dst = Replay::new(10, 1, 1).unwrap();
        dst.push(&[9.0], &[0.0], &[9.0], 0.0, false, 0.0).unwrap();
        dst.extend_from(&src).unwrap();
        assert_eq!(dst.len(), 4);
        for i in 0..3 {
            assert_eq!(dst.get(i + 1), src.get(i), "transition {i}");
        }
        let mut wide = Replay::new(4, 2, 1).unwrap();
        assert!(matches!(
            wide.extend_from(&src),
            Err(ReplayError::Length { what: "obs", .. })
        ));
    }

    #[test]
    fn recent_copy_keeps_order_and_weights() {
        let mut r = Replay::new(4, 1, 1).unwrap();
        for i in 0..6 {
            let x = i as f32;
            r.push(&[x], &[1.0], &[x], 0.0, false, x as f64).unwrap();
            r.set_last_log_weight(-x);
        }
        let c = r.recent_copy(3);
        assert_eq!(c.len(), 3);
        let got: Vec<(f32, f32)> = (0..3)
            .map(|i| (c.get(i).unwrap().obs[0], c.log_weight(i).unwrap()))
            .collect();
        assert_eq!(got, vec![(3.0, -3.0), (4.0, -4.0), (5.0, -5.0)]);
        assert!(r.recent_copy(0).is_empty());
    }

    #[test]
    fn rejects_bad_lengths() {
        let mut r = Replay::new(2, 4, 1).unwrap();
        assert_eq!(
            r.push(&[0.0; 3], &[0.0], &[0.0; 4], 0.0, false, 0.0),
            Err(ReplayError::Length {
                what: "obs",
                got: 3,
                expected: 4
            })
        );
        assert!(r.is_empty());
        assert_eq!(Replay::new(0, 1, 1), Err(ReplayError::ZeroCapacity));
    }

    proptest! {
        /// After any number of pushes the buffer holds exactly the last `capacity` ones, in order.
        #[test]
        fn holds_last_capacity(cap in 1usize..50, n in 0usize..200) {
            let mut r = Replay::new(cap, 2, 1).unwrap();
            for i in 0..n {
                let x = i as f32;
                r.push(&[x, -x], &[1.0], &[x, x], 0.0, i % 7 == 0, x as f64).unwrap();
            }
            prop_assert_eq!(r.len(), n.min(cap));
            for i in 0..r.len() {
                let expect = (n - r.len() + i) as f32;
                let t = r.get(i).unwrap();
                prop_assert_eq!(t.obs, &[expect, -expect][..]);
                prop_assert_eq!(t.difficulty, expect as f64);
            }
        }
    }
}
