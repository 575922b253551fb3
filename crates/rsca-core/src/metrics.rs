//! (temporary stub, replaced by the full metrics module)
#![allow(missing_docs)]
use crate::spec::Mode;
pub fn chatter(modes: &[Mode]) -> usize {
    modes.windows(2).filter(|w| w[0] != w[1]).count()
}
pub fn survival_margin_analytic(beta: f64, tau: f64) -> Result<u32, ()> {
    Ok((tau.ln() / beta.ln()).ceil() as u32)
}
