//! Observation and action spaces, control modes: the vocabulary shared by every crate.
//!
//! Actions travel everywhere as `&[f32]`: a `Box` action is its `dim` components, a
//! `Discrete(n)` action is one element holding the index (`0.0 ..= n-1`). The dynamics
//! models see a Discrete action one-hot encoded ([`ActionSpace::encode_into`]).

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A problem with a space or with a value that should belong to one.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SpaceError {
    /// A Discrete space needs at least one action.
    #[error("Discrete action space needs n >= 1, got {0}")]
    EmptyDiscrete(usize),
    /// A Box needs `low` and `high` of the same non-zero length.
    #[error(
        "Box action space needs low and high of equal non-zero length (low {low}, high {high})"
    )]
    BoxShape {
        /// length of `low`
        low: usize,
        /// length of `high`
        high: usize,
    },
    /// Every bound must be finite and `low < high`.
    #[error("Box action space bound {index} is invalid: low {low}, high {high}")]
    BoxBound {
        /// component index
        index: usize,
        /// lower bound
        low: f32,
        /// upper bound
        high: f32,
    },
    /// The observation dimension must be at least one.
    #[error("observation dimension must be >= 1")]
    EmptyObservation,
    /// A vector had the wrong number of elements.
    #[error("{what} has length {got}, expected {expected}")]
    Length {
        /// what was checked
        what: &'static str,
        /// the length received
        got: usize,
        /// the length the space requires
        expected: usize,
    },
    /// A value was NaN or infinite.
    #[error("{what}[{index}] is not finite ({value})")]
    NonFinite {
        /// what was checked
        what: &'static str,
        /// element index
        index: usize,
        /// the offending value
        value: f32,
    },
    /// A discrete action index out of range or not an integer.
    #[error("discrete action {0} is not an integer in 0..{1}")]
    BadDiscrete(f32, usize),
}

/// The action space, in gymnasium's words.
///
/// Human-readable formats (TOML, JSON) write it internally tagged, `{"kind": "box", "low": …}`;
/// binary formats (postcard: the wire protocol, checkpoints), which cannot decode internal
/// tags, write it externally tagged: variant index (0 Discrete, 1 Box), then the fields.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionSpace {
    /// `Discrete(n)`: actions `0..n`.
    Discrete {
        /// number of actions
        n: usize,
    },
    /// `Box(low, high)`: a real vector with per-component bounds.
    Box {
        /// lower bounds
        low: Vec<f32>,
        /// upper bounds
        high: Vec<f32>,
    },
}

#[derive(Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum TaggedSpace {
    Discrete { n: usize },
    Box { low: Vec<f32>, high: Vec<f32> },
}

#[derive(Serialize, Deserialize)]
enum BinarySpace {
    Discrete { n: usize },
    Box { low: Vec<f32>, high: Vec<f32> },
}

impl Serialize for ActionSpace {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let (low, high) = match self {
            ActionSpace::Discrete { n } => {
                return if s.is_human_readable() {
                    TaggedSpace::Discrete { n: *n }.serialize(s)
                } else {
                    BinarySpace::Discrete { n: *n }.serialize(s)
                };
            }
            ActionSpace::Box { low, high } => (low.clone(), high.clone()),
        };
        if s.is_human_readable() {
            TaggedSpace::Box { low, high }.serialize(s)
        } else {
            BinarySpace::Box { low, high }.serialize(s)
        }
    }
}

impl<'de> Deserialize<'de> for ActionSpace {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(if d.is_human_readable() {
            match TaggedSpace::deserialize(d)? {
                TaggedSpace::Discrete { n } => ActionSpace::Discrete { n },
                TaggedSpace::Box { low, high } => ActionSpace::Box { low, high },
            }
        } else {
            match BinarySpace::deserialize(d)? {
                BinarySpace::Discrete { n } => ActionSpace::Discrete { n },
                BinarySpace::Box { low, high } => ActionSpace::Box { low, high },
            }
        })
    }
}

impl ActionSpace {
    /// A `Box` with the same bounds on every component.
    pub fn uniform_box(low: f32, high: f32, dim: usize) -> Self {
        ActionSpace::Box {
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    /// Checks that the space itself is well-formed.
    pub fn validate(&self) -> Result<(), SpaceError> {
        match self {
            ActionSpace::Discrete { n } => {
                if *n == 0 {
                    return Err(SpaceError::EmptyDiscrete(*n));
                }
            }
            ActionSpace::Box { low, high } => {
                if low.is_empty() || low.len() != high.len() {
                    return Err(SpaceError::BoxShape {
                        low: low.len(),
                        high: high.len(),
                    });
                }
                for (index, (&l, &h)) in low.iter().zip(high).enumerate() {
                    if !(l.is_finite() && h.is_finite() && l < h) {
                        return Err(SpaceError::BoxBound {
                            index,
                            low: l,
                            high: h,
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Number of `f32` in an action as it travels (Discrete: 1, Box: its dimension).
    pub fn dim(&self) -> usize {
        match self {
            ActionSpace::Discrete { .. } => 1,
            ActionSpace::Box { low, .. } => low.len(),
        }
    }

    /// Number of model inputs an action occupies (Discrete: one-hot `n`, Box: its dimension).
    pub fn encoded_dim(&self) -> usize {
        match self {
            ActionSpace::Discrete { n } => *n,
            ActionSpace::Box { low, .. } => low.len(),
        }
    }

    /// True for `Discrete`.
    pub fn is_discrete(&self) -> bool {
        matches!(self, ActionSpace::Discrete { .. })
    }

    /// Writes the model encoding of `action` into `out` (`encoded_dim` long).
    /// Discrete indices are assumed valid here (see [`ActionSpace::check`]); an index out of
    /// range is clamped so that the hot path never panics.
    #[inline]
    pub fn encode_into(&self, action: &[f32], out: &mut [f32]) {
        match self {
            ActionSpace::Discrete { n } => {
                out[..*n].fill(0.0);
                let i = (action[0].max(0.0) as usize).min(n - 1);
                out[i] = 1.0;
            }
            ActionSpace::Box { low, .. } => out[..low.len()].copy_from_slice(&action[..low.len()]),
        }
    }

    /// Validates an action received from outside: length, finiteness, integer index in range.
    /// Box actions outside the bounds are accepted (they are clipped where used).
    pub fn check(&self, action: &[f32]) -> Result<(), SpaceError> {
        check_finite("action", action, self.dim())?;
        if let ActionSpace::Discrete { n } = self {
            let a = action[0];
            if a < 0.0 || a.fract() != 0.0 || a as usize >= *n {
                return Err(SpaceError::BadDiscrete(a, *n));
            }
        }
        Ok(())
    }

    /// Clips a Box action into its bounds; rounds and clamps a Discrete one.
    pub fn clip(&self, action: &mut [f32]) {
        match self {
            ActionSpace::Discrete { n } => {
                action[0] = action[0].round().clamp(0.0, (*n - 1) as f32);
            }
            ActionSpace::Box { low, high } => {
                for ((a, &l), &h) in action.iter_mut().zip(low).zip(high) {
                    *a = a.clamp(l, h);
                }
            }
        }
    }

    /// `high - low` per component (Box), or 1 per component (Discrete).
    pub fn range(&self, i: usize) -> f32 {
        match self {
            ActionSpace::Discrete { .. } => 1.0,
            ActionSpace::Box { low, high } => high[i] - low[i],
        }
    }
}

/// Checks length and finiteness of a vector that crossed a boundary.
pub fn check_finite(what: &'static str, v: &[f32], expected: usize) -> Result<(), SpaceError> {
    if v.len() != expected {
        return Err(SpaceError::Length {
            what,
            got: v.len(),
            expected,
        });
    }
    if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(SpaceError::NonFinite { what, index, value });
    }
    Ok(())
}

/// Which layer acted on a step: the paper's "Fast Mode" (L-layer) or "Slow Mode" (H-layer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// L-layer, the cheap reactive policy.
    Fast,
    /// H-layer, the CEM planner over the ensemble.
    Slow,
}

impl Mode {
    /// 1.0 for Slow, 0.0 for Fast: the per-step activation indicator.
    pub fn indicator(self) -> f64 {
        match self {
            Mode::Fast => 0.0,
            Mode::Slow => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discrete_encoding_is_one_hot() {
        let s = ActionSpace::Discrete { n: 3 };
        let mut out = [9.0; 3];
        s.encode_into(&[2.0], &mut out);
        assert_eq!(out, [0.0, 0.0, 1.0]);
        assert_eq!(s.dim(), 1);
        assert_eq!(s.encoded_dim(), 3);
    }

    #[test]
    fn checks_reject_bad_values() {
        let s = ActionSpace::Discrete { n: 2 };
        assert!(s.check(&[1.0]).is_ok());
        assert_eq!(s.check(&[2.0]), Err(SpaceError::BadDiscrete(2.0, 2)));
        assert_eq!(s.check(&[0.5]), Err(SpaceError::BadDiscrete(0.5, 2)));
        assert!(matches!(
            s.check(&[f32::NAN]),
            Err(SpaceError::NonFinite { .. })
        ));
        let b = ActionSpace::uniform_box(-2.0, 2.0, 1);
        assert!(matches!(
            b.check(&[0.0, 1.0]),
            Err(SpaceError::Length { .. })
        ));
        assert!(
            ActionSpace::Box {
                low: vec![1.0],
                high: vec![0.0]
            }
            .validate()
            .is_err()
        );
        assert!(ActionSpace::Discrete { n: 0 }.validate().is_err());
    }

    #[test]
    fn clip_bounds() {
        let b = ActionSpace::uniform_box(-2.0, 2.0, 2);
        let mut a = [3.0, -5.0];
        b.clip(&mut a);
        assert_eq!(a, [2.0, -2.0]);
    }
}
