//! Named knobs: each one multiplies a nominal physical parameter of an environment.
//!
//! Every environment lists its knobs in a `'static` table ([`crate::Env::knobs`], or
//! [`crate::knob_names`] by id); the first entry is the one the SPEC §6 difficulty level
//! moves. A knob's value is a *multiplier*: the parameter becomes `nominal × multiplier`,
//! effective from the next step, and stays through `reset`. Multiplier 1 is the nominal
//! value itself (`x * 1.0 == x` in IEEE arithmetic), so an env whose knobs are all back at 1
//! steps bit-identically to one that was never touched.

use crate::EnvError;

/// One knob of an environment: what it is called and what it multiplies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnobInfo {
    /// The knob's name, snake_case, as [`crate::Env::set_knob`] takes it (e.g. `"force"`).
    pub name: &'static str,
    /// What it multiplies, in gymnasium's attribute (or local variable) names, e.g.
    /// `"force_mag"`; a knob that scales several parameters lists them all, comma-separated.
    pub parameter: &'static str,
    /// The nominal value of the parameter (of the first one listed in [`Self::parameter`]),
    /// i.e. its value at multiplier 1.
    pub nominal: f64,
    /// The parameter's unit (`""` for a dimensionless coefficient).
    pub unit: &'static str,
    /// One line on what the knob changes and how, for listings and error messages.
    pub description: &'static str,
}

/// The position of `name` in `knobs`, or [`EnvError::UnknownKnob`] listing the known names.
pub(crate) fn find(
    knobs: &'static [KnobInfo],
    env: &'static str,
    name: &str,
) -> Result<usize, EnvError> {
    knobs
        .iter()
        .position(|k| k.name == name)
        .ok_or_else(|| EnvError::UnknownKnob {
            env,
            name: name.to_string(),
            known: knobs.iter().map(|k| k.name).collect(),
        })
}

/// The knob's position and the multiplier, once both are known to be valid: the name must be
/// in `knobs` ([`EnvError::UnknownKnob`], checked first) and the multiplier finite and
/// positive ([`EnvError::BadKnob`]).
pub(crate) fn resolve(
    knobs: &'static [KnobInfo],
    env: &'static str,
    name: &str,
    multiplier: f64,
) -> Result<(usize, f64), EnvError> {
    let i = find(knobs, env, name)?;
    if multiplier.is_finite() && multiplier > 0.0 {
        Ok((i, multiplier))
    } else {
        Err(EnvError::BadKnob {
            env,
            name: knobs[i].name,
            multiplier,
        })
    }
}
